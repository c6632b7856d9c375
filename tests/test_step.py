"""The step chain (steptrack.tracking.step) as pure functions, and the Tracker driven by a scripted
runner whose maps the tests construct: confident, unsure, lost and colliding frames."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from steptrack.errors import ParameterError
from steptrack.geometry import Crop, search_crop, xywh_to_xyxy
from steptrack.model.spec import CropGeometry
from steptrack.tracking.crops import crowded, plan_crop, snap_region
from steptrack.tracking.step import (
    Candidate,
    Estimate,
    MemorySlot,
    Search,
    TargetState,
    TrackerConfig,
    advance,
    decode_target,
    decode_targets,
    mask_box_cells,
    resolve_collisions,
    should_update_memory,
    update_due,
)
from steptrack.tracking.tracker import Tracker

from .scripted import (
    CONFIDENT,
    GEOMETRY,
    LOST,
    SPEC,
    UNSURE_BOX,
    UNSURE_KPS,
    K,
    Look,
    ScriptedRunner,
)

CFG = TrackerConfig()  # tau 0.6, lost below 0.25, size smoothing 0.5


def _slot(tag: float) -> MemorySlot:
    return MemorySlot(np.full((1, 5, 5), tag), np.zeros((4, 5, 5)), np.zeros((5, 5)))


def _state(center=(100.0, 100.0), size=(20.0, 20.0), num_memory=2, **kw) -> TargetState:
    c, s = np.array(center), np.array(size)
    return TargetState("a", c, s, c.copy(), s.copy(), (_slot(0),) * num_memory, **kw)


def _est(box, score=0.9, kp=0.9, anchor=None, **kw) -> Estimate:
    kps = np.column_stack([np.zeros((K, 2)), np.broadcast_to(kp, (K,))])
    box = np.asarray(box, dtype=float)
    return Estimate(box, score, kps, box if anchor is None else np.asarray(anchor, float), **kw)


# ------------------------------------------------------------------ advance


def test_advance_with_an_update_moves_smooths_and_rolls_memory():
    st = _state()
    new_slot = _slot(7)
    new = advance(st, _est([102, 104, 126, 124]), new_slot, CFG)  # centre (114, 114), 24 x 20
    np.testing.assert_array_equal(new.center, [114, 114])
    np.testing.assert_array_equal(new.size, [22, 20])  # 0.5 * (24, 20) + 0.5 * (20, 20)
    np.testing.assert_array_equal(new.last_good_center, [114, 114])
    np.testing.assert_array_equal(new.last_good_size, [22, 20])
    assert new.memory[0] is st.memory[0] and new.memory[1] is new_slot
    assert (new.frames_since_update, new.updates, new.lost) == (0, 1, False)
    # the input state is not changed
    np.testing.assert_array_equal(st.center, [100, 100])
    assert st.memory[1] is not new_slot and st.updates == 0


def test_advance_without_update_counts_frames_and_keeps_memory():
    st = _state(frames_since_update=2, updates=3)
    new = advance(st, _est([102, 104, 126, 124], score=0.9), None, CFG)
    assert new.memory is st.memory
    assert (new.frames_since_update, new.updates) == (3, 3)
    np.testing.assert_array_equal(new.last_good_center, [114, 114])  # score > tau


def test_advance_unsure_moves_but_keeps_last_confident_position():
    new = advance(_state(), _est([102, 104, 126, 124], score=0.5), None, CFG)
    np.testing.assert_array_equal(new.center, [114, 114])
    np.testing.assert_array_equal(new.last_good_center, [100, 100])
    np.testing.assert_array_equal(new.last_good_size, [20, 20])
    assert not new.lost
    # a frame taken into memory is a confident position whatever the score said
    taken = advance(_state(), _est([102, 104, 126, 124], score=0.5), _slot(1), CFG)
    np.testing.assert_array_equal(taken.last_good_center, [114, 114])


def test_advance_enters_and_leaves_the_lost_state():
    st = _state()
    lost = advance(st, _est([0, 0, 50, 50], score=0.2), None, CFG)
    assert lost.lost
    np.testing.assert_array_equal(lost.center, st.center)  # not moved to the bad box
    np.testing.assert_array_equal(lost.size, st.size)
    np.testing.assert_array_equal(lost.last_good_center, st.last_good_center)
    assert lost.frames_since_update == 1
    at_threshold = advance(lost, _est([102, 104, 126, 124], score=0.25), None, CFG)
    assert not at_threshold.lost  # lost means strictly below 0.25
    np.testing.assert_array_equal(at_threshold.center, [114, 114])


def test_advance_hold_and_anchor():
    held = advance(_state(), _est([102, 104, 126, 124], hold=True), None, CFG)
    np.testing.assert_array_equal(held.center, [100, 100])
    np.testing.assert_array_equal(held.last_good_center, [100, 100])
    # top-down: the state follows the anchor (the given box), not the decoded box
    top = advance(_state(), _est([102, 104, 126, 124], anchor=[40, 50, 60, 70]), None, CFG)
    np.testing.assert_array_equal(top.center, [50, 60])
    # a degenerate anchor counts as a tenth of the search size (min_size_ratio), at any scale
    flat = advance(_state(), _est([0, 0, 1, 1], anchor=[40, 50, 40, 70]), None, CFG)
    np.testing.assert_array_equal(flat.size, [0.5 * 0.1 * 20 + 0.5 * 20, 20])
    tiny = advance(
        _state(size=(0.2, 0.2)), _est([0, 0, 1, 1], anchor=[40, 50, 40, 50.2]), None, CFG
    )
    np.testing.assert_allclose(tiny.size, flat.size / 100)


def test_advance_keeps_the_first_slot_and_drops_the_oldest_recent_one():
    st = dataclasses.replace(_state(num_memory=3), memory=(_slot(0), _slot(1), _slot(2)))
    new = advance(st, _est([90, 90, 110, 110]), _slot(3), CFG)
    assert [float(m.feat[0, 0, 0]) for m in new.memory] == [0, 2, 3]


def test_update_due_counts_this_frame_and_honours_blocking():
    cfg = TrackerConfig(min_update_interval=2)
    good = _est([90, 90, 110, 110])
    assert not update_due(_state(frames_since_update=0), good, cfg)  # this frame is the 1st
    assert update_due(_state(frames_since_update=1), good, cfg)  # ... the 2nd
    assert not update_due(
        _state(frames_since_update=1), _est([90, 90, 110, 110], blocked=True), cfg
    )
    assert not update_due(_state(frames_since_update=5), _est([90, 90, 110, 110], score=0.6), cfg)


# ------------------------------------------------------------------ crops


def _crop_center_side(crop: Crop) -> tuple[np.ndarray, float]:
    side = crop.size / crop.scale
    return np.array(crop.origin) + side / 2, side


def test_plan_crop_tracked_lost_and_given():
    st = _state(center=(100.4, 99.6), size=(20.0, 20.0))
    c, side = _crop_center_side(plan_crop(st, None, GEOMETRY, CFG))
    np.testing.assert_allclose(c, [100, 100])  # snapped to whole pixels
    assert side == pytest.approx(2.0 * 20, rel=0.005)
    lost = dataclasses.replace(
        st,
        lost=True,
        last_good_center=np.array([50.0, 60.0]),
        last_good_size=np.array([10.0, 10.0]),
    )
    c, side = _crop_center_side(plan_crop(lost, None, GEOMETRY, CFG))
    np.testing.assert_allclose(c, [50, 60])
    assert side == pytest.approx(1.25 * 2.0 * 10, rel=0.005)  # the wider lost search
    c, side = _crop_center_side(plan_crop(lost, None, GEOMETRY, CFG, crowded=True))
    np.testing.assert_allclose(c, [50, 60])
    assert side == pytest.approx(2.0 * 10, rel=0.005)  # beside a neighbour: its own scale
    off = dataclasses.replace(CFG, reacquire=False)
    c, side = _crop_center_side(plan_crop(lost, None, GEOMETRY, off, crowded=True))
    assert side == pytest.approx(1.25 * 2.0 * 10, rel=0.005)  # as it was without the search
    cand = dataclasses.replace(
        lost, search=Search(candidate=Candidate(np.array([100.0, 100.0, 130.0, 120.0]), 0.9, 1))
    )
    c, side = _crop_center_side(plan_crop(cand, None, GEOMETRY, CFG))
    np.testing.assert_allclose(c, [50, 60])  # a candidate is checked by a search crop
    c, side = _crop_center_side(plan_crop(lost, np.array([10.0, 20.0, 30.0, 60.0]), GEOMETRY, CFG))
    np.testing.assert_allclose(c, [20, 40])  # top-down: the given box, never widened
    assert side == pytest.approx(2.0 * np.sqrt(20 * 40), rel=0.005)
    exact = plan_crop(st, None, GEOMETRY, dataclasses.replace(CFG, snap_crops=False))
    assert exact == search_crop(st.center, st.size, 2.0, 80)


# ------------------------------------------------------------------ decoding


def test_mask_box_cells_uses_each_maps_own_grid():
    crop = Crop((0.0, 0.0), 1.0, 224)
    box = np.array([0.0, 0.0, 40.0, 40.0])
    bgm = np.ones((14, 14), np.float32)  # stride 16: centres 8, 24, 40 inside
    kgm = np.ones((3, 28, 28), np.float32)  # stride 8: centres 4 ... 36 inside
    mb, mk = mask_box_cells(bgm, crop, box, 224), mask_box_cells(kgm, crop, box, 224)
    want_b = np.zeros((14, 14), bool)
    want_b[:3, :3] = True
    want_k = np.zeros((28, 28), bool)
    want_k[:5, :5] = True
    np.testing.assert_array_equal(np.isneginf(mb), want_b)
    np.testing.assert_array_equal(np.isneginf(mk), np.broadcast_to(want_k, (3, 28, 28)))
    assert mb.dtype == np.float32 and mk.dtype == np.float32
    assert np.all(mb[~want_b] == 1)
    everything = np.array([-10.0, -10.0, 300.0, 300.0])
    assert mask_box_cells(bgm, crop, everything, 224) is bgm  # nothing would be left


FINE = CropGeometry(crop_size=80, stride=16, kp_stride=8, search_area_factor=2.0)


def _fine_out(look: Look) -> dict[str, np.ndarray]:
    r = ScriptedRunner(spec=dataclasses.replace(SPEC, geometry=FINE))
    r.show(look)
    return r.frame(np.zeros((1, 80, 80, 3), np.float32), {})


def test_decode_target_on_a_finer_keypoint_grid_with_exclusion():
    crop = Crop((0.0, 0.0), 1.0, 80)  # crop space = image space
    out = _fine_out(Look(cell=(1, 2), second=(3, 2, 0.5)))
    assert out["kgm"].shape[-1] == 10 and out["bgm"].shape[-1] == 5
    e = decode_target(out, 0, crop, FINE)
    np.testing.assert_allclose((e.box_xyxy[:2] + e.box_xyxy[2:]) / 2, [24, 40])
    np.testing.assert_allclose(e.keypoints[:, :2], np.tile([28, 44], (K, 1)))  # kp cell (3, 5)
    assert e.box_score == pytest.approx(0.9) and e.anchor_xyxy is e.box_xyxy
    # masking a box around both first peaks: box and keypoints move to the second peak
    e = decode_target(out, 0, crop, FINE, exclude=np.array([16.0, 32.0, 34.0, 50.0]))
    np.testing.assert_allclose((e.box_xyxy[:2] + e.box_xyxy[2:]) / 2, [56, 40])
    np.testing.assert_allclose(e.keypoints[:, :2], np.tile([60, 44], (K, 1)))
    assert e.box_score == pytest.approx(0.5)
    # a box holding the box peak's cell centre (24, 40) but not the keypoint cell's (28, 44):
    # each grid is masked on its own, so only the box moves
    e = decode_target(out, 0, crop, FINE, exclude=np.array([16.0, 32.0, 26.0, 46.0]))
    np.testing.assert_allclose((e.box_xyxy[:2] + e.box_xyxy[2:]) / 2, [56, 40])
    np.testing.assert_allclose(e.keypoints[:, :2], np.tile([28, 44], (K, 1)))


def _two_row_out(*looks: Look) -> dict[str, np.ndarray]:
    r = ScriptedRunner()
    for lk in looks:
        r.show(lk)
    rows = [r.frame(np.zeros((1, 80, 80, 3), np.float32), {}) for _ in looks]
    return {k: np.concatenate([o[k] for o in rows]) for k in rows[0]}


def test_resolve_collisions_redecodes_the_target_that_jumped():
    crops = [Crop((0.0, 0.0), 1.0, 80)] * 2
    out = _two_row_out(CONFIDENT, Look(second=(0, 0, 0.7)))
    first = [decode_target(out, i, crops[i], GEOMETRY) for i in range(2)]
    np.testing.assert_allclose(first[0].box_xyxy, first[1].box_xyxy)  # both on one animal
    prev = np.array([[40.0, 40.0], [70.0, 40.0]])  # target 1 came from 30 px away
    res = resolve_collisions(first, prev, out, crops, GEOMETRY, CFG)
    assert [e.hold for e in res] == [False, True]
    assert [e.blocked for e in res] == [True, True]  # judged on the boxes as first decoded
    assert res[0].box_xyxy is first[0].box_xyxy
    np.testing.assert_allclose((res[1].box_xyxy[:2] + res[1].box_xyxy[2:]) / 2, [8, 8])
    assert res[1].box_score == pytest.approx(0.7)
    assert res[1].anchor_xyxy is res[1].box_xyxy
    for cfg, top_down in ((CFG, True), (dataclasses.replace(CFG, hold_on_overlap=False), False)):
        res = resolve_collisions(first, prev, out, crops, GEOMETRY, cfg, top_down=top_down)
        assert [e.hold for e in res] == [False, False]
        assert [e.blocked for e in res] == [True, True]
    apart = [first[0], dataclasses.replace(first[1], box_xyxy=first[1].box_xyxy + 50)]
    res = resolve_collisions(apart, prev, out, crops, GEOMETRY, CFG)
    assert [(e.hold, e.blocked) for e in res] == [(False, False), (False, False)]


# ------------------------------------------------------- tracker over the scripted runner

FRAME = np.zeros((240, 320, 3), np.uint8)
FAR = np.array([[40.0, 40.0, 20.0, 20.0], [200.0, 150.0, 20.0, 20.0]])  # xywh


def _tracker(boxes=FAR, **kw) -> tuple[Tracker, ScriptedRunner]:
    r = ScriptedRunner()
    tr = Tracker(runner=r, **kw)
    tr.init(FRAME, boxes)
    return tr, r


def test_init_builds_memory_from_the_first_frame_and_times_it():
    tr, r = _tracker()
    assert r.frame_calls == 2  # the memory pass, then the keypoint pass with real memory
    feat, bom, bgm = r.memory_inputs[0]
    assert feat.shape == (2, 2, 3, 5, 5) and bom.shape == (2, 2, 4, 5, 5)
    np.testing.assert_allclose(feat[:, :, 0, 0, 0], [[1.0, 1.0], [1.1, 1.1]])  # {s0, s0}
    assert r.frame_caches[1]["weights"][:, 0].tolist() == [1.0, 1.0]  # 2nd pass: real memory
    assert tr.states[0].memory[0] is tr.states[0].memory[1]
    st = tr.stats
    assert (st.memory_runs, st.memory_target_runs, st.frames) == (1, 2, 0)
    assert st.times["crop"] > 0 and st.times["frame_graph"] > 0 and st.times["memory_graph"] > 0


def test_confident_frames_update_memory_with_the_recent_frame():
    tr, r = _tracker()
    for step in range(1, 4):
        res = tr.step(FRAME)
        assert [t.memory_updated for t in res] == [True, True]
        assert [t.lost for t in res] == [False, False]
        call = 2 + step  # frame-graph call of this step
        feat = r.memory_inputs[-1][0][:, :, 0, 0, 0]
        np.testing.assert_allclose(feat, [[1.0, call], [1.1, call + 0.1]])  # {s0, recent}
        np.testing.assert_allclose(
            tr.cache["weights"], [[1 + step, 1.0, call], [1 + step, 1.1, call + 0.1]], rtol=1e-6
        )
    np.testing.assert_allclose(res[0].box_xyxy, xywh_to_xyxy(FAR[0]), atol=0.05)
    assert res[0].box_score == pytest.approx(0.9)
    st = tr.stats
    assert (st.frames, st.target_frames, st.memory_runs, st.memory_target_runs) == (3, 6, 4, 8)
    assert st.memory_target_updates == 6 and [s.updates for s in tr.states] == [3, 3]
    assert all(v > 0 for v in st.times.values()), st.times


def test_min_update_interval_spaces_the_updates():
    tr, r = _tracker(min_update_interval=3)
    flags = [[t.memory_updated for t in tr.step(FRAME)] for _ in range(10)]
    assert [f[0] for f in flags] == [s % 3 == 0 for s in range(1, 11)]  # steps 3, 6, 9
    assert tr.stats.memory_runs == 1 + 3 and len(r.memory_inputs) == 4


def test_unconfident_frames_do_not_update():
    # the scripted network answers differently on the same still frame: no change test
    # (which would reuse the last outputs there: tests/test_change.py)
    tr, r = _tracker(reuse=False)
    for look, lost in ((UNSURE_BOX, False), (UNSURE_KPS, False), (LOST, True)):
        r.show(look, look)
        res = tr.step(FRAME)
        assert [t.memory_updated for t in res] == [False, False]
        assert [t.lost for t in res] == [lost, lost]
    assert tr.stats.memory_runs == 1 and tr.stats.memory_target_updates == 0
    assert [s.frames_since_update for s in tr.states] == [3, 3]
    assert [t.memory_updated for t in tr.step(FRAME)] == [True, True]  # confident again


def test_update_flags_follow_the_rule_on_the_reported_scores():
    tr, r = _tracker(min_update_interval=2, reuse=False)  # a still frame, changing answers
    looks = [
        CONFIDENT,
        UNSURE_BOX,
        CONFIDENT,
        CONFIDENT,
        UNSURE_KPS,
        CONFIDENT,
        CONFIDENT,
        LOST,
        Look(box_score=0.61, kp_scores=(0.7, 0.7, 0.1, 0.1)),
    ]
    since, flags, expected = 0, [], []
    for look in looks:
        r.show(look, look)
        t = tr.step(FRAME)[0]
        since += 1
        want = should_update_memory(t.box_score, t.keypoints[:, 2], 0.6, since, 2)
        since = 0 if want else since
        flags.append(t.memory_updated)
        expected.append(want)
    assert flags == expected
    assert flags == [False, False, True, False, False, True, False, False, True]


def test_overlapping_targets_do_not_update_memory():
    close = np.array([[40.0, 40.0, 20.0, 20.0], [43.0, 40.0, 20.0, 20.0]])  # IoU 0.74
    tr, r = _tracker(close, config=TrackerConfig(hold_on_overlap=False))
    res = tr.step(FRAME)
    assert [t.memory_updated for t in res] == [False, False]
    assert [t.box_score for t in res] == pytest.approx([0.9, 0.9])  # confident, yet refused
    assert tr.stats.memory_runs == 1
    # the same confident frame with the targets apart updates both
    tr, r = _tracker(FAR, config=TrackerConfig(hold_on_overlap=False))
    assert [t.memory_updated for t in tr.step(FRAME)] == [True, True]


def test_a_target_jumping_onto_another_holds_and_looks_elsewhere():
    boxes = np.array([[40.0, 40.0, 20.0, 20.0], [62.0, 40.0, 20.0, 20.0]])  # apart
    tr, r = _tracker(boxes)
    # target 1's best peak is on target 0 (cell 0: image x 56); its second peak at x 80
    r.show(CONFIDENT, Look(cell=(0, 2), second=(3, 2, 0.7)))
    res = tr.step(FRAME)
    assert [t.memory_updated for t in res] == [False, False]
    np.testing.assert_allclose((res[1].box_xyxy[:2] + res[1].box_xyxy[2:]) / 2, [80, 50], atol=0.1)
    assert res[1].box_score == pytest.approx(0.7)
    np.testing.assert_allclose(tr.states[1].center, [72, 50])  # held where it was
    np.testing.assert_allclose(tr.states[0].center, [50, 50], atol=1e-9)


def test_lost_target_searches_wider_around_its_last_confident_position():
    tr, r = _tracker(config=TrackerConfig(reacquire=False))  # the local search alone
    tr.step(FRAME)
    good = tr.states[0].last_good_center.copy()
    r.show(LOST, CONFIDENT)
    res = tr.step(FRAME)
    assert res[0].lost and not res[1].lost
    st = tr.states[0]
    assert st.lost
    np.testing.assert_array_equal(st.last_good_center, good)
    c, side = _crop_center_side(plan_crop(st, None, GEOMETRY, tr.config))
    np.testing.assert_allclose(c, np.round(good))
    assert side == pytest.approx(1.25 * 2.0 * 20, rel=0.01)
    r.show(UNSURE_BOX, CONFIDENT)  # 0.5: no longer lost, not confident enough to update
    res = tr.step(FRAME)
    assert not res[0].lost and not res[0].memory_updated
    assert tr.step(FRAME)[0].memory_updated


def test_reinit_resets_memory_and_is_timed():
    tr, r = _tracker()
    tr.step(FRAME)
    r.show(CONFIDENT, LOST)
    tr.step(FRAME)
    assert tr.states[1].lost
    before = tr.stats.times.copy()
    runs, rows, frames = tr.stats.memory_runs, tr.stats.memory_target_runs, tr.stats.frames
    row0 = tr.cache["weights"][0].copy()
    row1 = tr.cache["weights"][1].copy()
    tr.reinit(FRAME, {"1": [150.0, 100.0, 30.0, 24.0]})
    call = r.frame_calls
    np.testing.assert_array_equal(r.frame_caches[-1]["weights"], row1[None])  # its row only
    st = tr.states[1]
    assert st.memory[0] is st.memory[1] and float(st.memory[0].feat[0, 0, 0]) == call
    assert (st.lost, st.frames_since_update, st.updates) == (False, 0, 1)
    np.testing.assert_allclose(st.center, [165, 112])
    np.testing.assert_allclose(st.last_good_size, [30, 24])
    np.testing.assert_array_equal(tr.cache["weights"][0], row0)
    np.testing.assert_allclose(tr.cache["weights"][1], [runs + 1, call, call], rtol=1e-6)
    s = tr.stats
    assert (s.memory_runs, s.memory_target_runs, s.reinit_targets, s.frames) == (
        runs + 1,
        rows + 1,
        1,
        frames,
    )
    for key in ("crop", "frame_graph", "memory_graph"):
        assert s.times[key] > before[key], key
    res = tr.step(FRAME)
    np.testing.assert_allclose(
        (res[1].box_xyxy[:2] + res[1].box_xyxy[2:]) / 2, [165, 112], atol=0.1
    )


def test_config_from_spec_and_overrides():
    spec = dataclasses.replace(SPEC, tau=0.7, min_update_interval=4)
    cfg = TrackerConfig.from_spec(spec)
    assert (cfg.tau, cfg.min_update_interval) == (0.7, 4)
    cfg = TrackerConfig.from_spec(spec, tau=None, min_update_interval=2, full_recompute=True)
    assert (cfg.tau, cfg.min_update_interval, cfg.full_recompute) == (0.7, 2, True)
    r = ScriptedRunner(spec=spec)
    assert Tracker(runner=r).config == TrackerConfig.from_spec(spec)
    tr = Tracker(runner=r, tau=0.5, config=TrackerConfig(min_update_interval=3))
    assert (tr.config.tau, tr.config.min_update_interval) == (0.5, 3)  # given config + tau
    with pytest.raises(ParameterError, match="min_update_interval must be >= 1"):
        TrackerConfig.from_spec(spec, min_update_interval=0)


def test_crowded_means_lost_beside_a_tracked_target():
    a = _state(center=(100.0, 100.0), size=(20.0, 20.0))
    b = _state(center=(115.0, 100.0), size=(20.0, 20.0))  # touching a
    far = _state(center=(300.0, 100.0), size=(20.0, 20.0))
    lost_a = dataclasses.replace(a, lost=True)
    assert crowded([lost_a, b]) == [True, False]
    assert crowded([lost_a, far]) == [False, False]
    assert crowded([lost_a, dataclasses.replace(b, lost=True)]) == [False, False]
    assert crowded([a, b]) == [False, False]  # nobody lost: nothing to do


def test_snap_region_is_reexported_and_pure():
    c = np.array([10.4, 20.6])
    out, _ = snap_region(c, np.array([5.0, 5.0]))
    np.testing.assert_array_equal(c, [10.4, 20.6])
    np.testing.assert_array_equal(out, [10, 21])


def test_decode_targets_is_decode_target_per_row():
    """The batched first decoding gives decode_target's estimates exactly (extra search rows
    after the targets' are left alone; a given anchor is kept)."""
    rng = np.random.default_rng(5)
    g = CropGeometry(crop_size=192, stride=16, kp_stride=8, kp_decoder="vote")
    n, k = 3, 4
    out = {
        "bgm": rng.random((n + 2, 12, 12)).astype(np.float32),
        "ltrb": rng.random((n + 2, 4, 12, 12)).astype(np.float32) * 0.3,
        "kgm": rng.random((n + 2, k, 24, 24)).astype(np.float32),
        "kom": rng.normal(size=(n + 2, 2 * k, 24, 24)).astype(np.float32) * 0.05,
    }
    crops = [
        search_crop(np.array([100.0 + 50 * i, 80.0]), np.array([40.0, 30.0]), 2.0, 192)
        for i in range(n)
    ]
    anchors = [None, np.array([1.0, 2.0, 3.0, 4.0]), None]
    got = decode_targets(out, crops, g, anchors)
    for i, (c, a) in enumerate(zip(crops, anchors)):
        want = decode_target(out, i, c, g, anchor=a)
        assert np.array_equal(got[i].box_xyxy, want.box_xyxy)
        assert got[i].box_score == want.box_score
        assert np.array_equal(got[i].keypoints, want.keypoints)
        assert np.array_equal(got[i].anchor_xyxy, want.anchor_xyxy)
