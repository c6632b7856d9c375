"""The snapshot round trip: a tracker put back from ``state.npz`` steps exactly like the one
that wrote it (same memory, cache rebuilt by the memory graph, same ids and boxes)."""

from __future__ import annotations

import numpy as np
import pytest
import steptrack
from steptrack.errors import InputError
from steptrack.io.boxes import load_boxes_file
from steptrack.live.snapshot import ResumedTracker, load_state, save_state

from .live_support import BOXES, CLIP
from .support import read_frames


def test_a_restored_tracker_steps_like_the_original(tmp_path):
    frames = read_frames(CLIP, 0, 12)
    boxes = np.stack([s.box for s in load_boxes_file(BOXES)])
    bundle = steptrack.load("flies")
    tr = steptrack.Tracker(bundle)
    tr.init(frames[0], boxes, ids=["fly0", "fly1"])
    for f in frames[1:8]:
        tr.step(f)
    save_state(tmp_path / "state.npz", tr, 7, 0.0)
    meta, states = load_state(tmp_path / "state.npz")
    assert meta["frame"] == 7 and [s.target_id for s in states] == ["fly0", "fly1"]
    assert all(not s.lost for s in tr.states), "the clip's first frames keep both flies"
    resumed = ResumedTracker(steptrack.Tracker(bundle), meta, states)
    for f in frames[8:12]:  # the first call restores and steps, the rest step
        a = tr.step(f)
        b = resumed.init(f, boxes) if f is frames[8] else resumed.step(f)
        assert a.frame_index == b.frame_index
        for ta, tb in zip(a.targets, b.targets):
            assert ta.target_id == tb.target_id and ta.lost == tb.lost
            np.testing.assert_allclose(tb.box_xyxy, ta.box_xyxy, atol=1e-4)
            np.testing.assert_allclose(tb.keypoints, ta.keypoints, atol=1e-4)


def test_a_snapshot_of_other_frames_or_files_is_refused(tmp_path):
    frames = read_frames(CLIP, 0, 2)
    tr = steptrack.Tracker(steptrack.load("flies"))
    tr.init(frames[0], np.stack([s.box for s in load_boxes_file(BOXES)]))
    save_state(tmp_path / "state.npz", tr, 0, 0.0)
    meta, states = load_state(tmp_path / "state.npz")
    resumed = ResumedTracker(steptrack.Tracker(steptrack.load("flies")), meta, states)
    with pytest.raises(InputError, match="another camera"):
        resumed.init(np.zeros((100, 100, 3), np.uint8), None)
    (tmp_path / "bad.npz").write_bytes(b"not a snapshot")
    with pytest.raises(InputError, match="not a steptrack live snapshot"):
        load_state(tmp_path / "bad.npz")
    with pytest.raises(InputError, match="no snapshot"):
        load_state(tmp_path / "none.npz")
