"""Tracking needs no torch: the CLI and the Python API run where torch cannot be imported.

A subprocess installs a ``sys.meta_path`` finder that refuses ``torch`` and ``torch.*``, then
runs ``steptrack.cli.main(["track", ...])`` on 20 frames of the real fly video with two
boxes and ``steptrack.load`` + ``Tracker.init`` + 5 steps, and reports (one marked JSON
line) whether torch was ever loaded.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import textwrap

from .support import FLY_VIDEO, fly_boxes_xywh

MARKER = "NO_TORCH_RESULT "
FRAMES = 20
STEPS = 5

BLOCKER = textwrap.dedent(
    """
    import sys

    class _NoTorch:
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError(f"torch is blocked in this process ({name})", name=name)
            return None

    sys.meta_path.insert(0, _NoTorch())
    for _m in [m for m in sys.modules if m == "torch" or m.startswith("torch.")]:
        del sys.modules[_m]
    """
)

SCRIPT = textwrap.dedent(
    """
    import json

    try:
        import torch  # noqa: F401
        blocked = False
    except ImportError:
        blocked = True

    args = json.loads(sys.argv[1])
    boxes = args["boxes"]

    from steptrack import cli

    rc = cli.main(
        ["track", args["video"], "--box", ",".join(map(str, boxes[0])),
         "--box", ",".join(map(str, boxes[1])), "--max-frames", str(args["frames"]),
         "--out", args["out"], "--threads", "1", "--quiet"]
    )

    import cv2
    import numpy as np
    import steptrack

    bundle = steptrack.load("flies")
    tracker = steptrack.Tracker(bundle, threads=1)
    cap = cv2.VideoCapture(args["video"])
    ok, frame = cap.read()
    assert ok
    res = tracker.init(frame, boxes, ids=["a", "b"])
    results = [res]
    for _ in range(args["steps"]):
        ok, frame = cap.read()
        assert ok
        results.append(tracker.step(frame))
    cap.release()
    k = len(bundle.spec.keypoints)
    api = [
        [t.target_id, bool(np.isfinite(t.box_xyxy).all()), list(t.keypoints.shape)]
        for r in results for t in r
    ]
    print(args["marker"] + json.dumps({
        "blocked": blocked,
        "rc": rc,
        "api": api,
        "k": k,
        "torch_modules": sorted(m for m in sys.modules if m == "torch" or m.startswith("torch.")),
    }))
    """
)


def test_track_and_api_without_torch(fly_labels, tmp_path):
    boxes = [[round(float(v), 3) for v in b] for b in fly_boxes_xywh(fly_labels, 0)]
    out = tmp_path / "tracks.csv"
    args = {
        "video": str(FLY_VIDEO.resolve()),
        "boxes": boxes,
        "frames": FRAMES,
        "steps": STEPS,
        "out": str(out),
        "marker": MARKER,
    }
    r = subprocess.run(
        [sys.executable, "-c", BLOCKER + SCRIPT, json.dumps(args)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    lines = [line for line in r.stdout.splitlines() if line.startswith(MARKER)]
    assert len(lines) == 1, r.stdout + r.stderr
    got = json.loads(lines[0][len(MARKER) :])

    assert got["blocked"], "the finder did not block torch"
    assert got["torch_modules"] == [], got["torch_modules"]
    assert got["rc"] == 0, r.stderr

    with open(out, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == FRAMES * 2
    assert [int(row["frame"]) for row in rows] == [f for f in range(FRAMES) for _ in range(2)]
    assert [row["target"] for row in rows] == ["0", "1"] * FRAMES

    assert len(got["api"]) == (STEPS + 1) * 2
    assert [a[0] for a in got["api"]] == ["a", "b"] * (STEPS + 1)
    assert all(finite for _, finite, _ in got["api"])
    assert all(shape == [got["k"], 3] for _, _, shape in got["api"])
