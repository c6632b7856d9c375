"""What the change test costs where animals walk: reuse on against off, alternating passes.

    python benchmarks/reuse_cost.py [--json benchmarks/results/reuse_cost_flies.json]

The shipped demo clip (both flies walk; 100 frames) with 1, 2 and 4 targets (4: the clip
beside itself, as fps.py does), tracked with ``TrackerConfig.reuse`` on and off in one
process: a warm-up pass each, then 5 passes each, alternating which goes first, so a shared
machine's load hits both alike. Reported: the median FPS of each, their ratio on / off (wall
and per CPU-second) and the share of target-frames reused. ``benchmarks/reuse.py`` measures
what reuse saves (a still clip) and its accuracy cost; this measures its price on walking
animals, where it saves nothing.
"""

from __future__ import annotations

import os

import numpy as np
import steptrack
from _common import machine, parser, write_json
from fps import on_off_passes, on_off_speed, sections_frames, track_pass, video_frames
from steptrack.io.boxes import load_boxes_file
from steptrack.model.session import load_runner


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    data = os.path.join(os.path.dirname(steptrack.__file__), "data")
    frames, _ = video_frames(os.path.join(data, "demo_flies.mp4"), 100, 0)
    boxes = np.stack([s.box for s in load_boxes_file(os.path.join(data, "demo_flies_boxes.json"))])
    bundle = steptrack.load("flies")
    runner = load_runner(bundle, threads=a.threads)
    out: dict = {"machine": machine(), "load_before": os.getloadavg(), "targets": {}}
    for n, (fr, bx, _) in sections_frames(frames, boxes.astype(float), [1, 2, 4], True).items():
        runs = on_off_passes(
            lambda reuse, fr=fr, bx=bx: track_pass(runner, bundle.spec, fr, bx, False, reuse),
            a.repeats,
            warm_up=lambda reuse, fr=fr, bx=bx: track_pass(
                runner, bundle.spec, fr[:10], bx, False, reuse
            ),
        )
        speed = on_off_speed(runs)
        row = {
            "fps_on": speed["fps_on"],
            "fps_off": speed["fps_off"],
            "ratio_on_off": speed["ratio"],
            "cpu_ratio_on_off": speed["cpu_ratio"],
            "reused_fraction": runs[True][0]["reused"],
            "load_average": os.getloadavg()[0],
        }
        out["targets"][str(n)] = row
        print(
            f"{n} target(s): reuse on {row['fps_on']:.1f} FPS, off {row['fps_off']:.1f} FPS, "
            f"on/off {row['ratio_on_off']:.3f} (CPU {row['cpu_ratio_on_off']:.3f}); reused "
            f"{100 * row['reused_fraction']:.1f}% of target-frames; load {row['load_average']:.2f}",
            flush=True,
        )
    out["load_after"] = os.getloadavg()
    if a.json:
        write_json(a.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
