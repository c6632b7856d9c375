"""The tracking loop: update rule, overlap blocking, box validation, and a Tracker driven by
the PyTorch reference runner over a tiny random network on synthetic frames (the scripted
runner in tests/test_step.py covers the branches that need known scores)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from steptrack.encoding import box_ltrb_map, gaussian_map
from steptrack.errors import InputError, ParameterError
from steptrack.geometry import search_crop, warp_crop, xywh_to_xyxy
from steptrack.model.spec import CropGeometry, ModelSpec
from steptrack.results import FrameResult
from steptrack.tracking.tracker import (
    Tracker,
    TrackerConfig,
    overlap_blocked,
    should_update_memory,
    validate_boxes,
)

# ------------------------------------------------------------------ pure rules


def every_frame(**settings) -> TrackerConfig:
    """A config whose tau (-1, below the range a TrackerConfig allows) lets every frame
    qualify for a memory update: the random network's box scores are exactly 0."""
    cfg = TrackerConfig(**settings)
    object.__setattr__(cfg, "tau", -1.0)
    return cfg


@pytest.mark.parametrize(
    "box_score,kps,since,interval,blocked,expected",
    [
        (0.7, [0.7, 0.7, 0.1, 0.1], 1, 1, False, True),  # exactly 50% of keypoints pass
        (0.6, [0.9, 0.9, 0.9, 0.9], 1, 1, False, False),  # box score must be strictly > tau
        (0.61, [0.9, 0.9, 0.9, 0.9], 1, 1, False, True),
        (0.9, [0.6, 0.6, 0.7, 0.1], 1, 1, False, False),  # 0.6 is not > 0.6: 1/4 pass
        (0.9, [0.7, 0.1, 0.1], 1, 1, False, False),  # 1/3 < 50%
        (0.9, [0.7, 0.7, 0.1], 1, 1, False, True),  # 2/3
        (0.9, [0.9, 0.9], 1, 2, False, False),  # min interval not reached
        (0.9, [0.9, 0.9], 2, 2, False, True),
        (0.9, [0.9, 0.9], 5, 2, False, True),
        (0.9, [0.9, 0.9], 5, 1, True, False),  # blocked by an overlapping target
        (0.9, [], 5, 1, False, False),  # no keypoints: never
    ],
)
def test_should_update_memory(box_score, kps, since, interval, blocked, expected):
    assert should_update_memory(box_score, np.array(kps), 0.6, since, interval, blocked) is expected


def test_overlap_blocked():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], float)
    # IoU(0, 1) = 90 / 110 = 0.818
    assert overlap_blocked(boxes, 0, 0.5)
    assert overlap_blocked(boxes, 1, 0.5)
    assert not overlap_blocked(boxes, 2, 0.5)
    assert not overlap_blocked(boxes, 0, 0.82)  # strict: 0.818 is not > 0.82
    assert overlap_blocked(boxes, 0, 0.81)
    assert not overlap_blocked(boxes[:1], 0, 0.0)  # a single target never blocks itself
    # a target does not block itself even with threshold 0
    assert not overlap_blocked(boxes[[0, 2]], 0, 0.0)


def test_validate_boxes_ok():
    b = validate_boxes([10, 20, 30, 40], 100, 100)
    assert b.shape == (1, 4) and b.dtype == np.float64
    b = validate_boxes(np.array([[10, 20, 30, 40], [-5, -5, 10, 10]]), 100, 100)
    assert b.shape == (2, 4)


@pytest.mark.parametrize(
    "box,words",
    [
        ([10, 10, 0, 5], ["10,10,0,5", "positive"]),
        ([10, 10, 5, -3], ["10,10,5,-3", "positive"]),
        ([np.nan, 10, 5, 5], ["nan,10,5,5"]),
        ([10, np.inf, 5, 5], ["10,inf,5,5"]),
        ([100, 10, 5, 5], ["100,10,5,5", "outside", "100x80"]),
        ([10, 80, 5, 5], ["10,80,5,5", "outside"]),
        ([-20, 10, 20, 5], ["-20,10,20,5", "outside"]),
    ],
)
def test_validate_boxes_errors_name_the_value(box, words):
    with pytest.raises(InputError) as e:
        validate_boxes(box, 100, 80)
    for w in words:
        assert w in str(e.value)


def test_validate_boxes_bad_shape():
    with pytest.raises(InputError, match="shape"):
        validate_boxes(np.zeros((2, 3)), 100, 100)
    with pytest.raises(InputError, match="shape"):
        validate_boxes(np.zeros((0, 4)), 100, 100)


# ------------------------------------------------------------- tracker + runner

K = 3
W, H = 160, 120
BOXES = np.array([[30.0, 40.0, 20.0, 20.0], [110.0, 60.0, 20.0, 20.0]])  # xywh, far apart


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """Tiny tensors: one torch thread is faster on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def runner():
    from steptrack.export.network import NetConfig, StepNet
    from steptrack.export.reference import TorchRunner

    cfg = NetConfig(
        num_keypoints=K,
        crop_size=64,
        stride=16,
        d_model=32,
        num_heads=4,
        num_layers=2,
        num_decoder_layers=1,
        ffn_dim=64,
        tower_width=16,
        omra_map_width=8,
        gmsp_width=16,
        gmsp_upsample=2,
        num_memory=2,
    )
    torch.manual_seed(0)
    net = StepNet(cfg, pretrained=False)
    spec = ModelSpec(
        name="tiny",
        keypoints=tuple(f"kp{i}" for i in range(K)),
        num_memory=2,
        d_model=32,
        geometry=CropGeometry(crop_size=64, stride=16, search_area_factor=2.0, sigma_cells=0.9),
        tau=0.6,
    )
    return TorchRunner(net, spec)


def _frames(n: int = 11) -> list[np.ndarray]:
    """Noisy background with two bright blobs moving right/down by 2 px per frame."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    out = []
    for t in range(n):
        f = rng.normal(40, 5, (H, W))
        for x, y, w, h in BOXES:
            cx, cy = x + w / 2 + 2 * t, y + h / 2 + t
            f += 200 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 5.0**2))
        g = np.clip(f, 0, 255).astype(np.uint8)
        out.append(np.stack([g, (g * 0.8).astype(np.uint8), g], axis=-1))
    return out


def _check_result(res: FrameResult, index: int, ids=("0", "1")):
    assert isinstance(res, FrameResult)
    assert res.frame_index == index
    assert len(res) == len(ids)
    assert [t.target_id for t in res] == list(ids)
    for t in res:
        assert t.box_xyxy.shape == (4,)
        assert np.all(np.isfinite(t.box_xyxy))
        assert t.box_xyxy[2] > t.box_xyxy[0] and t.box_xyxy[3] > t.box_xyxy[1]
        assert t.keypoints.shape == (K, 3)
        assert np.all(np.isfinite(t.keypoints))
        assert np.all((t.keypoints[:, 2] >= 0) & (t.keypoints[:, 2] <= 1))
        assert 0.0 <= t.box_score <= 1.0
        assert isinstance(t.memory_updated, bool) and isinstance(t.lost, bool)


def _run(runner, config: TrackerConfig, frames):
    tr = Tracker(runner=runner, config=config)
    results = [tr.init(frames[0], BOXES)]
    results += [tr.step(f) for f in frames[1:]]
    return tr, results


def test_tracker_runs_and_counts_updates(runner):
    frames = _frames()
    # tau < 0: every frame qualifies, so the interval alone decides (frames 3, 6, 9); the
    # random network scores below the lost threshold, and a lost target under re-acquisition
    # would wait for a sighting instead of updating
    cfg = every_frame(min_update_interval=3, reacquire=False)
    tr, results = _run(runner, cfg, frames)
    _check_result(results[0], 0)
    # init: the given boxes come back and memory is built for every target
    np.testing.assert_allclose(results[0][0].box_xyxy, xywh_to_xyxy(BOXES[0]))
    assert all(t.memory_updated for t in results[0])
    for i, r in enumerate(results[1:], start=1):
        _check_result(r, i)
    flags = np.array([[t.memory_updated for t in r] for r in results[1:]])
    assert flags.shape == (10, 2)
    expected = np.zeros((10, 2), bool)
    expected[[2, 5, 8]] = True  # steps 3, 6, 9
    np.testing.assert_array_equal(flags, expected)
    st = tr.stats
    assert st.frames == 10 and st.target_frames == 20
    assert st.memory_target_runs == 2 + int(flags.sum())
    assert st.memory_target_updates == int(flags.sum())
    assert st.memory_runs == 1 + int(flags.any(axis=1).sum())
    assert [s.updates for s in tr.states] == [3, 3]
    for stage in ("crop", "frame_graph", "memory_graph", "postprocess"):
        assert st.times[stage] > 0, stage
    # after updates the memory is {s0, a later frame}, no longer {s0, s0}
    assert all(s.memory[0] is not s.memory[1] for s in tr.states)


def test_tracker_default_rule_flags_match_stats(runner):
    frames = _frames()
    tr, results = _run(runner, TrackerConfig(), frames)
    flags = np.array([[t.memory_updated for t in r] for r in results[1:]])
    assert tr.stats.memory_target_runs == 2 + int(flags.sum())
    assert tr.stats.memory_runs == 1 + int(flags.any(axis=1).sum())
    # the flags are the paper's rule applied to the reported scores, frame by frame
    for r in results[1:]:
        for t in r:
            rule = should_update_memory(t.box_score, t.keypoints[:, 2], 0.6, 1, 1)
            assert t.memory_updated == rule
    # The random network scores every box 0: no update may happen and every target is lost.
    # (Confident frames, where the rule passes, are scripted in tests/test_step.py.)
    assert not flags.any() and tr.stats.memory_target_updates == 0
    assert all(t.lost for r in results[1:] for t in r)


def test_full_recompute_matches_cached(runner):
    frames = _frames()
    for make in (lambda **kw: every_frame(min_update_interval=3, **kw), TrackerConfig):
        _, cached = _run(runner, make(), frames)
        tr_full, full = _run(runner, make(full_recompute=True), frames)
        assert tr_full.stats.memory_runs >= 10
        for a, b in zip(cached, full):
            for ta, tb in zip(a, b):
                np.testing.assert_allclose(ta.box_xyxy, tb.box_xyxy, atol=1e-5)
                np.testing.assert_allclose(ta.keypoints, tb.keypoints, atol=1e-5)
                assert ta.box_score == pytest.approx(tb.box_score, abs=1e-5)
                assert ta.memory_updated == tb.memory_updated
                assert ta.lost == tb.lost


@pytest.mark.parametrize(
    "make",
    [lambda: every_frame(min_update_interval=3, reacquire=False), TrackerConfig],
    ids=["updating", "lost-searching"],
)
def test_snapshot_restored_on_a_fresh_tracker_steps_exactly_like_the_original(runner, make):
    frames = _frames()
    tr, _ = _run(runner, make(), frames[:6])
    state = tr.snapshot()
    assert (state.model, state.frame_index, state.frame_size) == ("tiny", 5, (H, W))
    assert [t.target_id for t in state.targets] == ["0", "1"] and len(state.border) == 3
    fresh = Tracker(runner=runner, config=make())
    fresh.restore(state)
    assert fresh.frame_index == 5 and fresh.states == list(state.targets)
    for f in frames[6:]:
        a, b = tr.step(f), fresh.step(f)
        assert a.frame_index == b.frame_index
        for ta, tb in zip(a, b):
            assert (ta.target_id, ta.lost, ta.memory_updated, ta.reacquired) == (
                tb.target_id,
                tb.lost,
                tb.memory_updated,
                tb.reacquired,
            )
            np.testing.assert_array_equal(ta.box_xyxy, tb.box_xyxy)
            np.testing.assert_array_equal(ta.keypoints, tb.keypoints)
            assert ta.box_score == tb.box_score
    if make is TrackerConfig:  # the random network loses both: the search state came back
        assert all(st.search is not None for st in fresh.states)


def test_snapshot_before_init_and_restore_of_another_model_are_refused(runner):
    with pytest.raises(InputError, match="before init"):
        Tracker(runner=runner).snapshot()
    tr, _ = _run(runner, TrackerConfig(), _frames(2))
    other = dataclasses.replace(tr.snapshot(), model="flies")
    with pytest.raises(InputError, match="model 'flies', not 'tiny'"):
        Tracker(runner=runner).restore(other)


class _Recorder:
    """Wraps a runner and keeps the crops the frame graph saw."""

    def __init__(self, inner) -> None:
        self.inner, self.spec, self.crops = inner, inner.spec, []

    def memory(self, *a):
        return self.inner.memory(*a)

    def frame(self, crops, cache):
        self.crops.append(crops.copy())
        return self.inner.frame(crops, cache)

    def zero_cache(self, n):
        return self.inner.zero_cache(n)


def test_top_down_crops_from_given_boxes(runner):
    from steptrack.tracking.tracker import snap_region

    frames = _frames(4)
    rec = _Recorder(runner)
    tr = Tracker(runner=rec, config=every_frame())
    tr.init(frames[0], BOXES, ids=["a", "b"])
    given = BOXES + np.array([[6.0, 3.0, 4.0, 0.0], [-4.0, 2.0, 0.0, 6.0]])
    res = tr.step(frames[1], boxes_xywh=given)
    _check_result(res, 1, ids=("a", "b"))
    spec = runner.spec
    for i, b in enumerate(xywh_to_xyxy(given)):
        c, s = snap_region((b[:2] + b[2:]) / 2, b[2:] - b[:2])  # the tracker snaps crops
        crop = search_crop(c, s, spec.search_area_factor, spec.crop_size)
        np.testing.assert_array_equal(rec.crops[-1][i], warp_crop(frames[1], crop, tr._border))
    # the memory update (tau < 0: always) encodes the given box, not the decoded one
    assert all(t.memory_updated for t in res)
    for st, b in zip(tr.states, xywh_to_xyxy(given)):
        c, s = snap_region((b[:2] + b[2:]) / 2, b[2:] - b[:2])  # the tracker snaps crops
        crop = search_crop(c, s, spec.search_area_factor, spec.crop_size)
        cb = crop.box_to_crop(b)
        bom = box_ltrb_map(cb, spec.feature_size, spec.stride, spec.crop_size)
        bgm = gaussian_map(
            ((cb[:2] + cb[2:]) / 2)[None], spec.feature_size, spec.stride, spec.sigma_cells
        )
        np.testing.assert_allclose(st.memory[-1].bom, bom, atol=1e-6)
        np.testing.assert_allclose(st.memory[-1].bgm, bgm, atol=1e-6)
    assert tr.step(frames[2]).frame_index == 2  # back to tracking
    with pytest.raises(InputError, match="2 boxes"):
        tr.step(frames[3], boxes_xywh=given[:1])


def test_reinit_restarts_memory(runner):
    frames = _frames()
    tr, _ = _run(runner, every_frame(), frames[:6])
    before = {k: v.copy() for k, v in tr.cache.items()}
    runs, upd = tr.stats.memory_runs, tr.stats.memory_target_runs
    new_box = np.array([100.0, 50.0, 24.0, 22.0])
    frame_time = tr.stats.times["frame_graph"]
    tr.reinit(frames[6], {"1": new_box})
    assert tr.stats.memory_runs == runs + 1 and tr.stats.memory_target_runs == upd + 1
    assert tr.stats.times["frame_graph"] > frame_time and tr.stats.reinit_targets == 1
    st = tr.states[1]
    assert st.frames_since_update == 0 and not st.lost
    assert st.memory[0] is st.memory[1]  # {s0, s0} again
    np.testing.assert_allclose(st.center, new_box[:2] + new_box[2:] / 2)
    # target 0 is untouched, target 1's cache equals a fresh init with that box
    for k in before:
        np.testing.assert_array_equal(tr.cache[k][0], before[k][0])
    fresh = Tracker(runner=runner, config=every_frame())
    fresh.init(frames[6], new_box[None])
    for k in before:
        np.testing.assert_allclose(tr.cache[k][1], fresh.cache[k][0], atol=1e-5)
        assert not np.allclose(tr.cache[k][1], before[k][1], atol=1e-4)
    _check_result(tr.step(frames[7]), 6)  # frame_index counts steps, not frames seen
    with pytest.raises(InputError, match="unknown"):
        tr.reinit(frames[7], {"zz": new_box})


def test_tracker_input_errors(runner):
    tr = Tracker(runner=runner)
    f = _frames(1)[0]
    with pytest.raises(InputError, match="before init"):
        tr.step(f)
    with pytest.raises(InputError, match="uint8"):
        tr.init(f.astype(np.float32), BOXES)
    with pytest.raises(InputError, match="unique"):
        tr.init(f, BOXES, ids=["x", "x"])
    with pytest.raises(InputError, match="outside"):
        tr.init(f, [[500, 10, 10, 10]])
    with pytest.raises(ParameterError, match="min_update_interval must be >= 1, got 0"):
        Tracker(runner=runner, min_update_interval=0)
    # grayscale frames are accepted
    res = tr.init(f[:, :, 0], BOXES)
    _check_result(res, 0)


def test_overlap_movers_holds_the_target_that_jumped():
    from steptrack.tracking.tracker import overlap_movers

    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], dtype=float)
    prev = np.array([[5, 5], [30, 5], [55, 55]], dtype=float)  # target 1 came from far away
    np.testing.assert_array_equal(overlap_movers(boxes, prev, 0.5), [False, True, False])
    # Apart (IoU below the threshold), nobody holds.
    boxes[1] = [6, 0, 16, 10]
    np.testing.assert_array_equal(overlap_movers(boxes, prev, 0.5), [False, False, False])
    assert not overlap_movers(boxes[:1], prev[:1], 0.5).any()


def test_snap_region_rounds_centre_and_log_size():
    from steptrack.tracking.tracker import snap_region

    c, s = snap_region(np.array([10.4, 20.6]), np.array([100.0, 100.0]))
    np.testing.assert_array_equal(c, [10.0, 21.0])
    np.testing.assert_allclose(s, [100.0, 100.0], rtol=0.005)  # within half a 1% step
    # Tiny perturbations land on the same grid point; the aspect ratio is kept.
    c2, s2 = snap_region(np.array([10.4001, 20.5999]), np.array([100.001, 50.0]))
    np.testing.assert_array_equal(c2, c)
    assert abs(s2[0] / s2[1] - 100.001 / 50.0) < 1e-9
