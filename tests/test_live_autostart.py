"""``--init auto`` live: after watching the paced clip a few seconds, both flies are boxed
and tracked from the next frame (checked against an offline run of the clip: each target is
on a different fly). The clip is paced on a fake clock (:mod:`tests.live_clock`) with
``--drop none``: the seconds watched and tracked are the clip's, however loaded the machine."""

from __future__ import annotations

import numpy as np
import steptrack
from steptrack.geometry import box_iou
from steptrack.io.boxes import load_boxes_file
from steptrack.live import CaptureConfig, LiveOptions, run_live

from .live_clock import FakeClock
from .live_processors import Hasher
from .live_support import BOXES, CLIP, clip_index, read_rows
from .support import read_frames


def test_auto_init_boxes_both_flies(tmp_path):
    Hasher.instances.clear()
    opts = LiveOptions(
        source=str(CLIP), out_dir=tmp_path / "run", auto_targets=2, auto_seconds=3.0,
        capture=CaptureConfig(realtime=True, loop=True, duration_s=5.0, drop="none"),
        processors=("tests.live_processors:Hasher",), quiet=True, clock=FakeClock(),
    )  # fmt: skip
    run_live(opts)
    rows = read_rows(sorted((tmp_path / "run").glob("*.tracks.csv")))
    assert {r["target"] for r in rows} == {"0", "1"}
    source = read_frames(CLIP, 0, 150)
    (h,) = Hasher.instances
    which = clip_index(source, h.calls)
    first = min(which)
    assert first > 25, "the frames watched come before the run"
    tr = steptrack.Tracker(steptrack.load("flies"))
    truth = [tr.init(source[0], np.stack([s.box for s in load_boxes_file(BOXES)]))]
    truth += [tr.step(f) for f in source[1 : which[first] + 1]]
    flies = np.stack([t.box_xyxy for t in truth[which[first]].targets])
    got = [
        [float(r[k]) for k in ("x1", "y1", "x2", "y2")] for r in rows if int(r["frame"]) == first
    ]
    iou = np.array([[box_iou(np.array(g), f) for f in flies] for g in got])
    assert iou.max(axis=1).min() > 0.3, iou  # each target on a fly
    assert iou.argmax(axis=1).tolist() in ([0, 1], [1, 0]), iou  # not both on one
