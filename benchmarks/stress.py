"""Re-acquisition under stress: jumps, occlusions and exits made from the shared fly data.

    python benchmarks/stress.py [--model NAME|DIR] [--work DIR] [--kinds jump occlusion exit]
                                [--off] [--static-camera] [--threads N] [--json OUT]

Builds the clips (``stress_clips.py``: recipes and a fly-free background in ``--work``,
default ``.cache/stress``, never in the repository), tracks both flies through each from the
label boxes on its first frame, and scores every event on the fly it happens to:

- ``back``: frames from the event frame (first frame after the cut, after the paint, or
  back in view) until the target is on its own fly, i.e. the first of 5 frames running
  not lost and with IoU >= 0.5 against that fly's label box (``-`` never; pass: <= 10);
- ``on_other``: frames after the event starts with the target on the other fly (not lost,
  IoU >= 0.5 with the other's label box; pass: <= 5), and ``swap`` the same for the other
  target on the event fly;
- ``hidden_tracked`` (occlusion, exit): frames the fly is out of view on which its target
  still claims an animal (not lost), after a grace of 2 frames; ``hidden_reacq``: frames it
  was re-acquired on while out of view (pass: both 0).

``--off`` tracks with re-acquisition and close-contact claims off (the tracker as it was);
``--static-camera`` adds blob proposals from the background model of each clip.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import steptrack
from steptrack.geometry import box_iou, xyxy_to_xywh
from steptrack.tracking.tracker import Tracker, TrackerConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import FLY_VIDEO, parser, write_json  # noqa: E402
from stress_clips import (  # noqa: E402
    DEFAULT_WORK,
    Clip,
    build,
    load_keypoints,
    render,
)

RUN = 5  # frames running on the own fly that count as back on it
GRACE = 2  # frames after a fly disappears before its target must be lost
LIMITS = {"back": 10, "on_other": 5, "hidden_tracked": 0, "hidden_reacq": 0}


class FrameProposer:
    """Blob proposals on a rendered clip: a scene learned from the clip's own frames."""

    def __init__(self, frames: list[np.ndarray]) -> None:
        from steptrack.autoinit import background
        from steptrack.autoinit import targets as autoinit
        from steptrack.autoinit.proposals import BlobProposer

        idx = np.linspace(0, len(frames) - 1, min(60, len(frames))).round().astype(int)
        stack = np.stack([background.to_gray(frames[i]) for i in idx])
        ss = np.sort(stack, axis=0)
        polarity = background.estimate_polarity(stack, sorted_stack=ss)
        scene = autoinit.Scene(
            background.estimate_background(stack, polarity, ss), polarity, 1.0, stack
        )
        self.inner = BlobProposer(scene)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        return self.inner(frame)


def config(bundle, off: bool) -> TrackerConfig:
    cfg = TrackerConfig.from_spec(bundle.spec)
    if off:
        cfg = TrackerConfig.from_spec(bundle.spec, reacquire=False, claims=False)
    return cfg


def track_clip(
    bundle,
    frames: list[np.ndarray],
    boxes0: np.ndarray,
    cfg: TrackerConfig,
    threads: int,
    proposer=None,
) -> dict:
    """Boxes, lost and reacquired flags of both targets on every frame of a clip."""
    tr = Tracker(bundle, threads=threads, config=cfg, proposer=proposer)
    res = [tr.init(frames[0], xyxy_to_xywh(boxes0), ids=["0", "1"])]
    t0 = time.perf_counter()
    res += [tr.step(f) for f in frames[1:]]
    dt = time.perf_counter() - t0
    return {
        "boxes": np.stack([[t.box_xyxy for t in r] for r in res]),
        "lost": np.array([[t.lost for t in r] for r in res]),
        "reacquired": np.array([[getattr(t, "reacquired", False) for t in r] for r in res]),
        "seconds": dt,
        "frames": len(frames) - 1,
        "search_frames": getattr(tr.stats, "search_frames", 0),
        "search_seconds": getattr(tr.stats, "search_seconds", 0.0),
    }


def score(clip: Clip, gt: np.ndarray, tracked: dict) -> dict:
    """The event's figures (module doc) from the label boxes ``gt`` (F, 2, 4)."""
    f, o = clip.fly, 1 - clip.fly
    boxes, lost, reacq = tracked["boxes"], tracked["lost"], tracked["reacquired"]
    own = (box_iou(boxes[:, f], gt[:, f]) >= 0.5) & ~lost[:, f]
    on_other = (box_iou(boxes[:, f], gt[:, o]) >= 0.5) & ~lost[:, f]
    swap = (box_iou(boxes[:, o], gt[:, f]) >= 0.5) & ~lost[:, o]
    start = clip.hidden[0] if clip.hidden else clip.event
    back = None
    for k in range(clip.event, len(own) - RUN + 1):
        if own[k : k + RUN].all():
            back = k - clip.event
            break
    hidden = np.array(clip.hidden[GRACE:], dtype=int)
    return {
        "event": clip.name,
        "kind": clip.kind,
        "fly": f,
        "source_frames": f"{clip.frames[0]}-{clip.frames[-1]}",
        "back": back,
        "on_other": int(on_other[start:].sum()),
        "swap": int(swap[start:].sum()),
        "hidden_tracked": int((~lost[hidden, f]).sum()) if len(hidden) else 0,
        "hidden_reacq": int(reacq[np.array(clip.hidden, dtype=int), f].sum()) if clip.hidden else 0,
        "lost_frames": int(lost[:, f].sum()),
    }


def passes(row: dict) -> bool:
    back_ok = row["back"] is not None and row["back"] <= LIMITS["back"]
    return back_ok and all(row[k] <= v for k, v in LIMITS.items() if k != "back")


def table(rows: list[dict]) -> str:
    head = [
        "event",
        "source_frames",
        "back",
        "on_other",
        "swap",
        "hidden_tracked",
        "hidden_reacq",
        "lost_frames",
        "pass",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [
            str(r[h]) if h != "back" else ("-" if r["back"] is None else str(r["back"]))
            for h in head[:-1]
        ]
        lines.append("| " + " | ".join(cells + ["yes" if passes(r) else "NO"]) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    import cv2

    p = parser(__doc__)
    p.add_argument("--model", default=steptrack.DEFAULT_MODEL)
    p.add_argument("--work", default=str(DEFAULT_WORK))
    p.add_argument(
        "--kinds",
        nargs="+",
        default=["jump", "occlusion", "exit"],
        choices=["jump", "occlusion", "exit"],
    )
    p.add_argument("--only", nargs="+", default=None, help="event names to run")
    p.add_argument("--off", action="store_true", help="re-acquisition and claims off")
    p.add_argument("--static-camera", action="store_true", help="blob proposals")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    bundle = steptrack.load(a.model)
    work = Path(a.work)
    clips = [c for c in build(work, kinds=tuple(a.kinds)) if not a.only or c.name in a.only]
    kp = load_keypoints()
    background = cv2.imread(str(work / "background.png"))
    cfg = config(bundle, a.off)
    rows, lost_ms = [], []
    for clip in clips:
        frames = render(clip, kp, background, FLY_VIDEO)
        gt = clip.boxes(kp, bundle.spec.box_rule.pad_frac, bundle.spec.box_rule.min_pad_px)
        proposer = FrameProposer(frames) if a.static_camera else None
        tracked = track_clip(bundle, frames, gt[0], cfg, a.threads, proposer)
        row = score(clip, gt, tracked)
        if tracked["search_frames"]:
            lost_ms.append(1000 * tracked["search_seconds"] / tracked["search_frames"])
        rows.append(row)
        print(
            f"{row['event']}: back {row['back']}, on_other {row['on_other']}, swap "
            f"{row['swap']}, hidden_tracked {row['hidden_tracked']}, hidden_reacq "
            f"{row['hidden_reacq']} ({'pass' if passes(row) else 'FAIL'})",
            flush=True,
        )
    print(table(rows))
    n_pass = sum(passes(r) for r in rows)
    print(
        f"{n_pass}/{len(rows)} events pass; model {bundle.path}; "
        f"{'off' if a.off else 'on'}{', static camera' if a.static_camera else ''}"
    )
    if lost_ms:
        print(f"ms per lost frame (median over clips): {float(np.median(lost_ms)):.1f}")
    write_json(
        a.json,
        {
            "model": str(bundle.path),
            "off": a.off,
            "static_camera": a.static_camera,
            "events": rows,
            "passed": n_pass,
        },
        indent=1,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
