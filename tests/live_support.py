"""Helpers of the live tests: read segment rows, map frames to the clip, check identities."""

from __future__ import annotations

import csv
import hashlib
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import steptrack
from steptrack.io.boxes import load_boxes_file

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(steptrack.__file__).parent / "data"
CLIP, BOXES = DATA / "demo_flies.mp4", DATA / "demo_flies_boxes.json"
XYXY = ("x1", "y1", "x2", "y2")


def read_rows(paths: Iterable[Path]) -> list[dict[str, str]]:
    """The rows of these segments, in order."""
    rows: list[dict[str, str]] = []
    for p in paths:
        with open(p, newline="") as f:
            rows += list(csv.DictReader(f))
    return rows


def clip_index(source: list[np.ndarray], hashes: Iterable[tuple[int, str]]) -> dict[int, int]:
    """{live frame: clip frame} found by the frame's pixels (the streams are lossless)."""
    by_hash = {hashlib.md5(f.tobytes()).hexdigest(): i for i, f in enumerate(source)}
    which = {n: by_hash.get(md5) for n, md5 in hashes}
    assert None not in which.values(), "every received frame is a frame of the clip"
    return which  # type: ignore[return-value]


def box_center(values: Iterable[float]) -> np.ndarray:
    b = np.asarray(list(values), float)
    return (b[:2] + b[2:]) / 2


def assert_identities(
    rows: list[dict[str, str]],
    which: Mapping[int, int],
    source: list[np.ndarray],
    after: int,
    n: int = 3,
) -> None:
    """On the last ``n`` frames after frame ``after`` on which neither fly is lost, each
    fly's live box lies on its own animal (an offline run of every clip frame from the
    first-frame boxes is the truth), not on the other fly."""
    live = {(int(r["frame"]), r["target"]): r for r in rows}
    held = [
        f
        for f in sorted(which)
        if f > after and all(live[(f, t)]["lost"] == "0" for t in ("fly0", "fly1"))
    ]
    assert len(held) >= n, f"both flies held on only {len(held)} frame(s) after {after}"
    frames = held[-n:]
    specs = load_boxes_file(BOXES)
    tr = steptrack.Tracker(steptrack.load("flies"))
    truth = [tr.init(source[0], np.stack([s.box for s in specs]), ids=["fly0", "fly1"])]
    truth += [tr.step(source[i]) for i in range(1, max(which[f] for f in frames) + 1)]
    for f in frames:
        t = truth[which[f]]
        for tid, other in (("fly0", "fly1"), ("fly1", "fly0")):
            c = box_center(float(live[(f, tid)][k]) for k in XYXY)
            own = np.linalg.norm(c - box_center(t.by_id(tid).box_xyxy))
            alien = np.linalg.norm(c - box_center(t.by_id(other).box_xyxy))
            assert own < 30 and own < alien, (f, tid, own, alien)
