"""Two bundles, one process: cached tracking FPS of each on the same frames, alternating runs.

    python benchmarks/compare_bundles.py OLD NEW [--video V] [--box x,y,w,h ...]
           [--frames 200] [--repeats 5] [--threads 2] [--json OUT]

Frames are decoded once up front, so only tracking is timed (init excluded). Runs alternate
OLD, NEW, OLD, NEW, ... so load on this shared machine hits both alike; the medians and
their ratio NEW/OLD are reported per target count. Beside wall-clock FPS each run records
frames per CPU-second of this process (``time.process_time``, all its threads): on a
machine loaded by other work, wall time also counts the waits for a core, CPU time not.
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import steptrack
from _common import FLY_VIDEO, machine, parse_boxes, parser, write_json

BOXES = ["658,188,129,84", "541,776,92,140"]


def _frames(video: Path, n: int) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(video))
    out = []
    while len(out) < n + 1:
        ok, f = cap.read()
        if not ok:
            break
        out.append(f)
    cap.release()
    if len(out) < 2:
        raise SystemExit(f"cannot read frames from {video}")
    return out


def _fps(bundle, frames, boxes, threads: int) -> tuple[float, float]:
    """(wall-clock FPS, frames per CPU-second of this process) of one tracking pass."""
    with steptrack.Tracker(bundle, threads=threads) as tr:
        tr.init(frames[0], boxes)
        t0, c0 = time.perf_counter(), time.process_time()
        for f in frames[1:]:
            tr.step(f)
        n = len(frames) - 1
        return n / (time.perf_counter() - t0), n / max(time.process_time() - c0, 1e-9)


def main(argv: list[str] | None = None) -> int:
    p = parser(__doc__)
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--video", default=str(FLY_VIDEO))
    p.add_argument("--box", action="append", default=None)
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    boxes = parse_boxes(a.box or BOXES)
    frames = _frames(Path(a.video), a.frames)
    bundles = {"old": steptrack.load(a.old), "new": steptrack.load(a.new)}
    result: dict = {
        "old": a.old,
        "new": a.new,
        "frames": len(frames) - 1,
        "threads": a.threads,
        "repeats": a.repeats,
        **machine(),
        "loadavg_start": os.getloadavg(),
        "targets": {},
    }
    for n in range(1, len(boxes) + 1):
        runs: dict[str, list[float]] = {"old": [], "new": []}
        cpu: dict[str, list[float]] = {"old": [], "new": []}
        for name in runs:  # warm-up
            _fps(bundles[name], frames[:11], boxes[:n], a.threads)
        for _ in range(a.repeats):
            for name in runs:
                wall, per_cpu = _fps(bundles[name], frames, boxes[:n], a.threads)
                runs[name].append(wall)
                cpu[name].append(per_cpu)
        med = {k: statistics.median(v) for k, v in runs.items()}
        mc = {k: statistics.median(v) for k, v in cpu.items()}
        result["targets"][n] = {
            "fps_old": med["old"],
            "fps_new": med["new"],
            "ratio_new_over_old": med["new"] / med["old"],
            "runs": runs,
            "cpu_fps_old": mc["old"],
            "cpu_fps_new": mc["new"],
            "cpu_ratio_new_over_old": mc["new"] / mc["old"],
            "cpu_runs": cpu,
        }
        print(
            f"{n} target(s): old {med['old']:.1f} FPS, new {med['new']:.1f} FPS, "
            f"new/old {med['new'] / med['old']:.3f} (median of {a.repeats}); per CPU-second: "
            f"old {mc['old']:.1f}, new {mc['new']:.1f} frames, new/old "
            f"{mc['new'] / mc['old']:.3f}",
            flush=True,
        )
    result["loadavg_end"] = os.getloadavg()
    write_json(a.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
