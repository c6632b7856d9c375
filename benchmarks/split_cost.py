"""Several targets as slices at once (``OrtRunner(split=True)``) against one call for all.

    python benchmarks/split_cost.py [--targets 2 3 4 8] [--repeats 5] [--threads 2]
                                    [--json benchmarks/results/split_cost_flies.json]
    python benchmarks/split_cost.py --graph-only [--calls 25]
                                    [--json benchmarks/results/split_cost_graph_flies.json]

The shipped demo clip (both flies walk; 100 frames) with 2, 3, 4 and 8 targets (3-8: the
clip beside itself, twice for 8, as fps.py does), tracked by two runners of the shipped
bundle in one process: ``split`` on (up to ``--threads`` slices of the batch at once, each
on its own one-thread session; runtime/model/session.py SplitGraph) and off (one call with
``--threads`` intra-op threads). A warm-up pass each, then ``--repeats`` passes each,
alternating which goes first, so a shared machine's load hits both alike. Reported: the
median FPS of each, their ratio split / whole (wall and per CPU-second), and whether the
two gave the same boxes and keypoints (they must: no target's rows depend on another's).
``--graph-only``: the frame graph alone on random inputs of each batch size, split against
one call, ``--calls`` calls each, alternating call by call; median ms per call.
"""

from __future__ import annotations

import os
import statistics
import sys
import time

import numpy as np
import steptrack
from _common import machine, parser, write_json
from fps import on_off_passes, on_off_speed, side_by_side, track_pass, video_frames
from steptrack.io.boxes import load_boxes_file
from steptrack.model.session import load_runner
from steptrack.tracking.tracker import Tracker, TrackerConfig


def outputs(runner, spec, frames, boxes) -> np.ndarray:
    """Every frame's boxes and keypoints of one pass, stacked (for the equality check)."""
    tr = Tracker(runner, TrackerConfig.from_spec(spec))
    rows = [tr.init(frames[0], boxes)]
    rows += [tr.step(f) for f in frames[1:]]
    return np.array([[np.concatenate([t.box_xyxy, t.keypoints.ravel()]) for t in r] for r in rows])


def clip(frames: list, boxes: np.ndarray, n: int) -> tuple[list, np.ndarray]:
    """The clip with ``n`` targets: copies side by side until there are enough boxes."""
    while len(boxes) < n:
        frames, boxes = side_by_side(frames, boxes)
    return frames, boxes[:n]


def graph_only(runners: dict, targets: list[int], calls: int) -> dict:
    """Median ms per frame-graph call, split and one call, on random inputs (module doc)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from graph_profile import feeds_for

    out = {}
    for n in targets:
        feeds = feeds_for(runners[False].frame_graph.sess, n)
        graphs = {split: runners[split]._frame for split in (True, False)}
        same = all(
            np.array_equal(a, b)
            for a, b in zip(graphs[True](feeds).values(), graphs[False](feeds).values())
        )
        for g in graphs.values():
            g(feeds)
        ms: dict[bool, list[float]] = {True: [], False: []}
        for k in range(calls):
            for split in (True, False) if k % 2 == 0 else (False, True):
                t = time.perf_counter()
                graphs[split](feeds)
                ms[split].append(1000 * (time.perf_counter() - t))
        row = {
            "ms_split": statistics.median(ms[True]),
            "ms_whole": statistics.median(ms[False]),
            "same_outputs": bool(same),
        }
        row["whole_over_split"] = row["ms_whole"] / row["ms_split"]
        out[str(n)] = row
        print(
            f"{n} crops: split {row['ms_split']:.2f} ms, one call {row['ms_whole']:.2f} ms, "
            f"one call / split {row['whole_over_split']:.3f}; same outputs: {same}",
            flush=True,
        )
    return out


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--targets", type=int, nargs="+", default=[2, 3, 4, 8])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--graph-only", action="store_true", help="the frame graph alone")
    p.add_argument("--calls", type=int, default=25, help="calls per variant (--graph-only)")
    a = p.parse_args()
    data = os.path.join(os.path.dirname(steptrack.__file__), "data")
    frames, _ = video_frames(os.path.join(data, "demo_flies.mp4"), a.frames, 0)
    boxes = np.stack([s.box for s in load_boxes_file(os.path.join(data, "demo_flies_boxes.json"))])
    bundle = steptrack.load("flies")
    runners = {
        split: load_runner(bundle, threads=a.threads, split=split) for split in (True, False)
    }
    if a.graph_only:
        load0 = os.getloadavg()
        res = graph_only(runners, a.targets, a.calls)
        write_json(
            a.json,
            {"machine": machine(), "threads": a.threads, "calls": a.calls,
             "load_before": load0, "load_after": os.getloadavg(), "crops": res},
        )  # fmt: skip
        return 0
    out: dict = {
        "machine": machine(),
        "threads": a.threads,
        "frames": len(frames),
        "load_before": os.getloadavg(),
        "targets": {},
    }
    for n in a.targets:
        fr, bx = clip(frames, boxes.astype(float), n)
        same = np.array_equal(
            outputs(runners[True], bundle.spec, fr[:20], bx),
            outputs(runners[False], bundle.spec, fr[:20], bx),
            equal_nan=True,
        )
        runs = on_off_passes(
            lambda split, fr=fr, bx=bx: track_pass(runners[split], bundle.spec, fr, bx, False),
            a.repeats,
            warm_up=lambda split, fr=fr, bx=bx: track_pass(
                runners[split], bundle.spec, fr[:10], bx, False
            ),
        )
        speed = on_off_speed(runs)
        row = {
            "fps_split": speed["fps_on"],
            "fps_whole": speed["fps_off"],
            "ratio_split_whole": speed["ratio"],
            "cpu_ratio_split_whole": speed["cpu_ratio"],
            "ratios_per_pair": speed["ratios_per_pair"],
            "same_outputs": bool(same),
            "load_average": os.getloadavg()[0],
        }
        out["targets"][str(n)] = row
        print(
            f"{n} targets: split {row['fps_split']:.1f} FPS, whole {row['fps_whole']:.1f} FPS, "
            f"split/whole {row['ratio_split_whole']:.3f} (CPU "
            f"{row['cpu_ratio_split_whole']:.3f}); same outputs: {same}; "
            f"load {row['load_average']:.2f}",
            flush=True,
        )
    out["load_after"] = os.getloadavg()
    if a.json:
        write_json(a.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
