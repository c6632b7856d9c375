"""End to end on a real stress clip (benchmarks/stress_clips.py): frames 91-150 of the shared
fly recording are cut, so fly 1 jumps about 150 px from one frame to the next (training
split). The shipped bundle loses it; the wide search takes it back within 10 frames, on its
own fly, never on the other, and the tracks CSV carries the ``reacquired`` flag."""

from __future__ import annotations

import sys

import numpy as np
from steptrack.geometry import box_iou, xyxy_to_xywh
from steptrack.io.tracks import TracksWriter
from steptrack.io.tracks_read import read_tracks

from .support import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))


def test_a_fly_that_jumps_is_taken_back_on_its_own_animal(shared_data, tmp_path):
    import steptrack
    from steptrack.tracking.tracker import Tracker
    from stress_clips import FLY_SLP, FLY_VIDEO, Clip, load_keypoints, render

    kp = load_keypoints(FLY_SLP)
    frames = list(range(70, 91)) + list(range(151, 181))
    clip = Clip("jump_f1_90", "jump", 1, frames, event=21)
    moved = np.linalg.norm(kp[151, 1, 1] - kp[90, 1, 1])
    assert moved > 120  # the cut makes the jump
    images = render(clip, kp, np.zeros((1, 1, 3), np.uint8), FLY_VIDEO)
    bundle = steptrack.load("flies")
    gt = clip.boxes(kp, bundle.spec.box_rule.pad_frac, bundle.spec.box_rule.min_pad_px)
    tr = Tracker(bundle, threads=2)
    ids = ["fly0", "fly1"]
    out = tmp_path / "jump.tracks.csv"
    with TracksWriter(out, bundle.spec.keypoints) as w:
        w.write(frames[0], tr.init(images[0], xyxy_to_xywh(gt[0]), ids=ids), ids)
        for f, img in zip(frames[1:], images[1:]):
            w.write(f, tr.step(img), ids)
    t = read_tracks(out)
    own = (box_iou(t.boxes[:, 1], gt[:, 1]) >= 0.5) & ~t.lost[:, 1]
    other = (box_iou(t.boxes[:, 1], gt[:, 0]) >= 0.5) & ~t.lost[:, 1]
    after = slice(clip.event, None)
    assert t.lost[after, 1].any()  # it was lost after the cut ...
    back = next(k for k in range(clip.event, len(own) - 4) if own[k : k + 5].all())
    assert back - clip.event <= 10  # ... and back on its own fly within 10 frames
    assert t.reacquired[:, 1].sum() == 1 and not t.reacquired[:, 0].any()
    k = int(np.flatnonzero(t.reacquired[:, 1])[0])
    assert t.lost[k - 1, 1] and not t.lost[k, 1] and own[k]  # the frame it left lost
    assert not other.any() and not t.lost[:, 0].any()  # never on fly 0, which stays tracked
    assert tr.stats.reacquired == 1 and tr.stats.search_crops > 0
