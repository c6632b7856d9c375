"""Several targets run as slices at once (runtime/model/session.py SplitGraph) give the same
bits as one call for all, on real fly frames, through memory updates."""

from __future__ import annotations

import numpy as np
import pytest
import steptrack
from steptrack.model.session import SplitGraph, load_runner, slice_count
from steptrack.tracking.tracker import Tracker

from .support import FLY_VIDEO, fly_boxes_xywh, read_frames

START, FRAMES = 2400, 12  # init + 11 steps: two memory updates (interval 5)


@pytest.fixture(scope="module")
def bundle():
    return steptrack.load("flies")


@pytest.fixture(scope="module")
def four_targets(shared_data, fly_labels):
    """The clip beside itself with its four flies: two slices of two on 2 threads."""
    frames = read_frames(FLY_VIDEO, START, FRAMES)
    boxes = fly_boxes_xywh(fly_labels, START)
    w = frames[0].shape[1]
    wide = [np.hstack([f, f]) for f in frames]
    return wide, np.concatenate([boxes, boxes + [w, 0, 0, 0]])


def track(runner, frames, boxes) -> np.ndarray:
    tr = Tracker(runner)
    rows = [tr.init(frames[0], boxes)] + [tr.step(f) for f in frames[1:]]
    assert tr.stats.memory_target_runs >= len(boxes)  # the memory graph ran on several
    return np.array([[np.concatenate([t.box_xyxy, t.keypoints.ravel()]) for t in r] for r in rows])


def test_split_tracks_the_same_bits_as_one_call(bundle, four_targets):
    split = load_runner(bundle, threads=2, split=True)
    whole = load_runner(bundle, threads=2, split=False)
    assert isinstance(split._frame, SplitGraph) and not isinstance(whole._frame, SplitGraph)
    a, b = track(split, *four_targets), track(whole, *four_targets)
    assert np.isfinite(a[..., :4]).all()
    np.testing.assert_array_equal(a, b)
    # the slices ran on the one-thread session (2 slices of 2 targets, 1 thread each)
    assert set(split._frame._graphs) == {1, 2}


def test_slices_are_equal_or_none():
    assert [slice_count(n, 2) for n in range(1, 9)] == [1, 2, 1, 2, 1, 2, 1, 2]
    assert [slice_count(n, 4) for n in (2, 3, 4, 6, 8, 9)] == [2, 3, 4, 3, 4, 3]
    assert slice_count(5, 1) == 1


def test_slices_follow_threads_and_targets(bundle):
    runner = load_runner(bundle, threads=4, split=True)
    crops = np.zeros((2, *runner.frame_graph.inputs["crop"].shape[1:]), np.float32)
    one = runner.frame(crops[:1], runner.zero_cache(1))
    two = runner.frame(crops, runner.zero_cache(2))
    # one target: whole, on the 4-thread session; two: two slices of 2 threads each
    assert set(runner._frame._graphs) == {2, 4}
    for name, v in one.items():
        np.testing.assert_array_equal(two[name][:1], v)
        np.testing.assert_array_equal(two[name][1:], v)


def test_one_thread_never_splits(bundle):
    runner = load_runner(bundle, threads=1, split=True)
    assert not runner.split and not isinstance(runner._frame, SplitGraph)
