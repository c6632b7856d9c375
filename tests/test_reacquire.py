"""Re-acquisition of lost targets (steptrack.tracking.reacquire) and close-contact claims
(steptrack.tracking.contact.contact_claims): the search schedule, candidate scoring and assignment as
pure functions, and the Tracker driven by the scripted runner (no network)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from steptrack.geometry import Crop, xyxy_center_size
from steptrack.tracking.contact import contact_claims, resolve_claims
from steptrack.tracking.reacquire import (
    SearchPlan,
    assign,
    free_blobs,
    group_animals,
    plan_search,
    settle,
    sweep_centers,
    sweep_frames,
    tile_side,
)
from steptrack.tracking.step import (
    Candidate,
    Claim,
    Search,
    TargetState,
    TrackerConfig,
    decode_target,
)
from steptrack.tracking.tracker import Tracker

from .scripted import CONFIDENT, GEOMETRY, LOST, UNSURE_BOX, UNSURE_KPS, Look, ScriptedRunner

FRAME = np.zeros((240, 320, 3), np.uint8)
WH = (320, 240)
CFG = TrackerConfig(search_stride=1.0)  # 40 px tiles 40 px apart: an 8 x 6 sweep
BOXES = np.array([[40.0, 40.0, 20.0, 20.0], [200.0, 150.0, 20.0, 20.0]])  # xywh


def _lost(center=(50.0, 50.0), size=(20.0, 20.0), search=None) -> TargetState:
    c, s = np.array(center), np.array(size)
    return TargetState("a", c, s, c.copy(), s.copy(), (), lost=True, search=search or Search())


def _center(crop: Crop) -> np.ndarray:
    return np.array(crop.origin) + crop.size / crop.scale / 2


# ------------------------------------------------------------------ the schedule


def test_sweep_covers_the_frame_nearest_first_at_the_last_confident_scale():
    assert tile_side(np.array([20.0, 20.0]), GEOMETRY) == pytest.approx(40.0)
    c = sweep_centers(np.array([50.0, 50.0]), np.array([20.0, 20.0]), WH, GEOMETRY, CFG)
    assert c.shape == (48, 2)  # ceil(320 / 40) x ceil(240 / 40)
    assert sorted(set(c[:, 0])) == [20.0 + 40 * k for k in range(8)]
    assert sorted(set(c[:, 1])) == [20.0 + 40 * k for k in range(6)]
    d = np.linalg.norm(c - [50, 50], axis=1)
    assert np.all(np.diff(d) >= 0)  # widening: nearest first
    np.testing.assert_array_equal(c[0], [60, 60])  # the four at 14.1 px: grid order
    # the default spacing (0.6 crop sides: 24 px) gives a finer grid; a small frame one tile
    assert (
        len(sweep_centers(np.zeros(2), np.array([20.0, 20.0]), WH, GEOMETRY, TrackerConfig()))
        == 14 * 10
    )
    np.testing.assert_array_equal(
        sweep_centers(np.zeros(2), np.array([20.0, 20.0]), (30, 30), GEOMETRY, CFG), [[15, 15]]
    )
    assert sweep_frames(np.array([20.0, 20.0]), WH, GEOMETRY, CFG) == 6  # 48 tiles / 8
    assert sweep_frames(np.array([20.0, 20.0]), WH, GEOMETRY, CFG, lost_targets=2) == 12


def test_plan_search_spreads_the_budget_and_wraps_the_sweep():
    a = _lost()
    b = dataclasses.replace(_lost((250.0, 180.0)), target_id="b", search=Search(cursor=46))
    plan = plan_search([a, b], [0, 1], WH, GEOMETRY, CFG)
    assert len(plan.crops) == 8 and plan.owners == (0, 0, 0, 0, 1, 1, 1, 1)
    tiles_a = sweep_centers(a.last_good_center, a.last_good_size, WH, GEOMETRY, CFG)
    for crop, want in zip(plan.crops[:4], tiles_a[:4]):
        np.testing.assert_allclose(_center(crop), want)
        assert crop.size / crop.scale == pytest.approx(40.0, rel=0.01)
    assert (plan.searches[0].cursor, plan.searches[0].sweeps) == (4, 0)
    assert (plan.searches[1].cursor, plan.searches[1].sweeps) == (2, 1)  # 46, 47, 0, 1
    # the odd crop of an odd budget goes to each target in turn
    odd = dataclasses.replace(CFG, search_budget=3)
    assert plan_search([a, b], [0, 1], WH, GEOMETRY, odd, turn=0).owners == (0, 0, 1)
    assert plan_search([a, b], [0, 1], WH, GEOMETRY, odd, turn=1).owners == (0, 1, 1)
    assert a.search.cursor == 0  # inputs unchanged


def test_plan_search_checks_others_candidates_then_free_blobs_first():
    cand = Candidate(np.array([150.0, 100.0, 170.0, 120.0]), 0.9, 1)
    a = _lost()
    b = dataclasses.replace(_lost((250.0, 180.0)), search=Search(candidate=cand))
    blobs = np.array(
        [
            [90.0, 90.0, 110.0, 110.0],  # free, 57 px from a
            [280.0, 20.0, 300.0, 40.0],  # free, far
            [10.0, 200.0, 30.0, 220.0],
        ]
    )  # held by another target
    held = np.array([[0.0, 190.0, 40.0, 230.0]])
    plan = plan_search([a, b], [0, 1], WH, GEOMETRY, CFG, blobs, held)
    assert plan.owners == (0, 1, 0, 0, 0, 1, 1, 1)  # 2 checks, then 3 crops each
    for crop in plan.crops[:2]:  # b's candidate, scored by a's model and by b's
        np.testing.assert_allclose(_center(crop), [160, 110])
    np.testing.assert_allclose(_center(plan.crops[2]), [100, 100])  # then the nearest blob
    np.testing.assert_allclose(_center(plan.crops[3]), [290, 30])
    np.testing.assert_allclose(_center(plan.crops[5]), [290, 30])  # nearest b
    np.testing.assert_allclose(free_blobs(blobs, held), [[100, 100], [290, 30]])
    assert free_blobs(None, held).shape == (0, 2)


# ------------------------------------------------------------------ scoring and assignment


def test_assign_maximises_the_summed_own_scores():
    # greedy would give A the 0.9 and leave B the 0.3; together they score more swapped
    assert assign(np.array([[0.9, 0.8], [0.85, 0.3]])) == [1, 0]
    assert assign(np.array([[0.9, 0.0], [0.95, 0.0]])) == [-1, 0]  # one animal, two targets
    assert assign(np.zeros((2, 0))) == [-1, -1]
    assert assign(np.array([[0.0, 0.0]])) == [-1]  # no sighting: nothing
    many = np.eye(8) * 0.5 + 0.01
    assert assign(many) == list(range(8))  # greedy beyond 6 targets


def test_group_animals_by_overlap_in_rank_order():
    boxes = [np.array([0.0, 0, 10, 10]), np.array([1.0, 0, 11, 10]), np.array([50.0, 50, 60, 60])]
    assert group_animals(boxes, [0, 1, 2]) == [0, 0, 1]
    assert group_animals(boxes, [2, 1, 0]) == [1, 1, 0]


def _outs(*looks: Look) -> dict[str, np.ndarray]:
    r = ScriptedRunner()
    r.show(*looks)
    return r.frame(np.zeros((len(looks), 80, 80, 3), np.float32), {})


def test_settle_assigns_an_animal_by_the_targets_own_scores():
    a, b = _lost(), dataclasses.replace(_lost((250.0, 180.0)), target_id="b")
    main = [Crop((0.0, 0.0), 2.0, 80), Crop((200.0, 150.0), 2.0, 80)]
    x = Crop((100.0, 100.0), 2.0, 80)  # one animal at (120, 120), seen by both
    y = Crop((20.0, 160.0), 2.0, 80)  # another at (40, 180), seen by a only
    out = _outs(LOST, LOST, Look(box_score=0.9), Look(box_score=0.95), Look(box_score=0.8))
    mains = [decode_target(out, i, c, GEOMETRY) for i, c in enumerate(main)]
    plan = SearchPlan((x, x, y), (0, 1, 0), {0: Search(cursor=2), 1: Search(cursor=1)})
    oc = settle([a, b], [0, 1], mains, main, plan, out, np.zeros((0, 4)), GEOMETRY, CFG)

    def cand(i):
        return xyxy_center_size(oc[i].search.candidate.box_xyxy)[0]

    np.testing.assert_allclose(cand(1), [120, 120])
    np.testing.assert_allclose(cand(0), [40, 180])
    assert not oc[0].found and not oc[1].found  # one confident frame is not enough
    assert oc[1].search.candidate.hits == 1
    assert oc[1].row == 1 and oc[1].estimate is mains[1]  # still lost: reports its main crop
    assert (oc[0].search.cursor, oc[0].search.frames) == (2, 1)
    # a held animal is never taken: its box masks the crop, and nothing else is there
    held = np.array([[100.0, 100.0, 140.0, 140.0]])
    oc = settle([a, b], [0, 1], mains, main, plan, out, held, GEOMETRY, CFG)
    assert oc[1].search.candidate is None
    np.testing.assert_allclose(cand(0), [40, 180])


def test_contact_claims_split_touching_holders_and_deny_held_boxes_to_the_lost():
    boxes = np.array(
        [[0.0, 0, 20, 20], [10.0, 0, 30, 20], [100.0, 100, 120, 120], [1.0, 0, 21, 20]]
    )
    cl = contact_claims(boxes[:3], [True, True, True], [False, False, False], CFG)
    assert [len(c) for c in cl] == [1, 1, 0]  # only the touching pair (IoU 1/3)
    np.testing.assert_allclose(cl[0][0].center, [20, 10])
    # 1 is lost (its box: its last confident one): denied 2's whole box, and the part of
    # 0's it touches that is nearer 0; it holds nothing itself
    cl = contact_claims(boxes[:3], [True, False, True], [False, True, False], CFG)
    assert len(cl[1]) == 2 and cl[1][1].center is None
    np.testing.assert_allclose(cl[1][0].center, [10, 10])
    assert cl[0] == [] and cl[2] == []
    cl = contact_claims(boxes[[0, 3]], [True, True], [False, False], CFG)
    assert cl == [[], []]  # IoU 0.9: a collapse, settled by resolve_collisions instead
    assert contact_claims(
        boxes[:2], [True, True], [False, False], dataclasses.replace(CFG, claims=False)
    ) == [[], []]


def test_resolve_claims_moves_a_keypoint_off_the_neighbour():
    # target 0 sits at crop cell (1, 2); its keypoints peak on its neighbour at (3, 2) and
    # again, lower, on itself
    crop = Crop((0.0, 0.0), 1.0, 80)
    look = Look(cell=(1, 2), kp_cell=(3, 2), second=(1, 2, 0.5))
    out = _outs(look)
    first = decode_target(out, 0, crop, GEOMETRY)
    np.testing.assert_allclose(first.keypoints[0, :2], [56, 40])  # on the neighbour
    neighbour = Claim(np.array([40.0, 20.0, 72.0, 60.0]), np.array([56.0, 40.0]))
    res = resolve_claims([first], [[neighbour]], out, [crop], GEOMETRY)
    np.testing.assert_allclose(res[0].keypoints[0, :2], [24, 40])  # back on itself
    np.testing.assert_allclose(res[0].box_xyxy, first.box_xyxy)  # its box was its own
    assert resolve_claims([first], [[]], out, [crop], GEOMETRY)[0] is first


# ------------------------------------------------------- the Tracker over the scripted runner


def _tracker(config=CFG, proposer=None) -> tuple[Tracker, ScriptedRunner]:
    r = ScriptedRunner()
    tr = Tracker(runner=r, config=config, proposer=proposer)
    tr.init(FRAME, BOXES)
    return tr, r


def _batch(r: ScriptedRunner) -> int:
    return len(r.frame_caches[-1]["weights"])


def test_nobody_lost_costs_no_extra_crop():
    calls = []
    tr, r = _tracker(proposer=lambda f: calls.append(1) or np.zeros((0, 4)))
    for _ in range(5):
        tr.step(FRAME)
        assert _batch(r) == 2
    assert calls == [] and tr.stats.search_frames == 0 and tr.stats.search_crops == 0


def _lose_target_1(tr, r):
    r.show(CONFIDENT, LOST)
    res = tr.step(FRAME)
    assert res[1].lost and _batch(r) == 2
    assert (tr.states[1].search is not None) == tr.config.reacquire


def _sighting_on_tile(tr, k: int, look: Look) -> tuple[list[Look], np.ndarray]:
    """Looks for the next call: target 1 lost everywhere but on sweep tile k."""
    st = tr.states[1]
    tiles = sweep_centers(st.last_good_center, st.last_good_size, WH, GEOMETRY, tr.config)
    looks = [CONFIDENT, LOST] + [LOST] * tr.config.search_budget
    looks[2 + k - st.search.cursor] = look
    return looks, tiles[k]


def test_a_lost_target_is_reacquired_after_two_confident_frames():
    tr, r = _tracker()
    _lose_target_1(tr, r)
    memory = tr.states[1].memory
    looks, where = _sighting_on_tile(tr, 5, CONFIDENT)
    r.show(*looks)
    res = tr.step(FRAME)
    assert _batch(r) == 2 + 8  # target 1's row repeated for its 8 sweep crops
    np.testing.assert_array_equal(
        r.frame_caches[-1]["weights"][2:], np.repeat(tr.cache["weights"][1:2], 8, axis=0)
    )
    assert res[1].lost and not res[1].reacquired and not res[1].memory_updated
    np.testing.assert_allclose(xyxy_center_size(res[1].box_xyxy)[0], [210, 160], atol=0.5)
    cand = tr.states[1].search.candidate
    np.testing.assert_allclose(xyxy_center_size(cand.box_xyxy)[0], where, atol=0.5)
    assert cand.hits == 1 and tr.states[1].memory is memory
    # the next frame checks the candidate with the first search crop: confident -> taken
    r.show(CONFIDENT, LOST, CONFIDENT, *[LOST] * 7)
    res = tr.step(FRAME)
    np.testing.assert_allclose(xyxy_center_size(res[1].box_xyxy)[0], where, atol=0.5)
    assert not res[1].lost and res[1].reacquired and res.reacquired == ("1",)
    assert res[1].memory_updated  # the recent slot is refreshed, s0 stays
    st = tr.states[1]
    assert st.search is None and st.memory[0] is memory[0] and st.memory[1] is not memory[1]
    np.testing.assert_allclose(st.last_good_center, where, atol=0.5)
    assert tr.stats.reacquired == 1 and tr.stats.search_frames == 2
    assert tr.stats.search_crops == 16  # the sweep went on while the candidate was followed
    assert not tr.step(FRAME)[1].reacquired  # a flag of one frame


def test_an_unsure_look_resets_the_count():
    tr, r = _tracker()
    _lose_target_1(tr, r)
    looks, _ = _sighting_on_tile(tr, 0, CONFIDENT)
    r.show(*looks)
    tr.step(FRAME)
    for look, hits in ((UNSURE_KPS, 0), (CONFIDENT, 1)):  # followed, not confident: reset
        r.show(CONFIDENT, LOST, look, *[LOST] * 7)
        res = tr.step(FRAME)
        assert res[1].lost and tr.states[1].search.candidate.hits == hits
    r.show(CONFIDENT, LOST, CONFIDENT, *[LOST] * 7)
    assert tr.step(FRAME)[1].reacquired


def test_an_animal_out_of_view_stays_lost_while_the_sweep_goes_round():
    tr, r = _tracker()
    _lose_target_1(tr, r)
    for _ in range(14):  # 48 tiles, 8 a frame: two sweeps and a bit
        r.show(CONFIDENT, LOST, *[LOST] * 8)
        res = tr.step(FRAME)
        assert res[1].lost and not res[1].reacquired and not res[1].memory_updated
    s = tr.states[1].search
    assert (s.frames, s.cursor, s.sweeps, s.candidate) == (14, 16, 2, None)
    assert tr.stats.search_crops == 14 * 8
    assert tr.stats.memory_target_updates == 15  # target 0 alone, on every step


def test_the_other_targets_animal_is_never_taken():
    tr, r = _tracker()
    _lose_target_1(tr, r)
    # the sweep crop nearest target 0 sees a confident animal under target 0's box (the
    # cell at image (52, 52)): masked, so it is not taken
    st = tr.states[1]
    st0 = tr.states[0]
    tiles = sweep_centers(st.last_good_center, st.last_good_size, WH, GEOMETRY, tr.config)
    near0 = np.linalg.norm(tiles - st0.center, axis=1).argmin()
    tr.states[1] = dataclasses.replace(st, search=dataclasses.replace(st.search, cursor=int(near0)))
    np.testing.assert_array_equal(tiles[near0], [60, 60])
    r.show(CONFIDENT, LOST, Look(cell=(1, 1)), *[LOST] * 7)
    res = tr.step(FRAME)
    assert res[1].lost and tr.states[1].search.candidate is None
    assert res[1].box_score < 0.25
    # the same look on an animal nobody holds is a candidate
    tr.states[1] = dataclasses.replace(st, search=dataclasses.replace(st.search, cursor=int(near0)))
    r.show(CONFIDENT, LOST, Look(cell=(3, 3)), *[LOST] * 7)
    res = tr.step(FRAME)
    assert tr.states[1].search.candidate is not None


def test_found_where_it_was_lost_is_not_a_reacquisition():
    tr, r = _tracker()
    _lose_target_1(tr, r)
    r.show(CONFIDENT, UNSURE_BOX)  # 0.5 on its main crop at its last confident position
    res = tr.step(FRAME)
    assert not res[1].lost and not res[1].reacquired and not res[1].memory_updated
    assert tr.stats.reacquired == 0 and tr.states[1].search is None


def test_static_camera_proposals_are_scored_first():
    seen = []

    def proposer(frame):
        seen.append(frame.shape)
        return np.array([[140.0, 40.0, 160.0, 60.0], [40.0, 40.0, 60.0, 60.0]])  # 2nd: held

    tr, r = _tracker(proposer=proposer)
    _lose_target_1(tr, r)
    assert seen == []
    r.show(CONFIDENT, LOST, CONFIDENT, *[LOST] * 7)
    tr.step(FRAME)
    assert seen == [FRAME.shape]
    cand = tr.states[1].search.candidate
    np.testing.assert_allclose(xyxy_center_size(cand.box_xyxy)[0], [150, 50], atol=0.5)
    r.show(CONFIDENT, LOST, CONFIDENT, *[LOST] * 7)
    res = tr.step(FRAME)
    assert res[1].reacquired
    np.testing.assert_allclose(xyxy_center_size(res[1].box_xyxy)[0], [150, 50], atol=0.5)


def test_top_down_and_switched_off_never_search():
    tr, r = _tracker(config=dataclasses.replace(CFG, reacquire=False))
    _lose_target_1(tr, r)
    assert tr.states[1].search is None
    tr.step(FRAME)
    assert _batch(r) == 2
    tr, r = _tracker()
    _lose_target_1(tr, r)
    tr.step(FRAME, boxes_xywh=BOXES)
    assert _batch(r) == 2


def test_a_target_found_again_beside_its_neighbour_claims_at_once():
    # touching boxes (IoU 0.18); target 1 is lost, then found where it was lost on the next
    # frame, on which target 0's keypoints peak on target 1's body (image x 66) and, lower,
    # on its own (x 42): target 1 holds again, so target 0 keeps its own
    r = ScriptedRunner()
    tr = Tracker(runner=r, config=CFG)
    tr.init(FRAME, np.array([[40.0, 40.0, 20.0, 20.0], [54.0, 40.0, 20.0, 20.0]]))
    r.show(CONFIDENT, LOST)
    assert tr.step(FRAME)[1].lost
    r.show(Look(cell=(2, 2), kp_cell=(4, 2), second=(1, 2, 0.5)), UNSURE_BOX, *[LOST] * 8)
    res = tr.step(FRAME)
    assert not res[1].lost and not res[1].reacquired
    np.testing.assert_allclose(xyxy_center_size(res[0].box_xyxy)[0], [50, 50], atol=0.1)
    np.testing.assert_allclose(res[0].keypoints[:, :2], np.tile([42, 50], (4, 1)), atol=0.1)
    # without claims the neighbour's keypoints are taken
    r = ScriptedRunner()
    tr = Tracker(runner=r, config=dataclasses.replace(CFG, claims=False))
    tr.init(FRAME, np.array([[40.0, 40.0, 20.0, 20.0], [54.0, 40.0, 20.0, 20.0]]))
    r.show(CONFIDENT, LOST)
    tr.step(FRAME)
    r.show(Look(cell=(2, 2), kp_cell=(4, 2), second=(1, 2, 0.5)), UNSURE_BOX, *[LOST] * 8)
    np.testing.assert_allclose(
        tr.step(FRAME)[0].keypoints[:, :2], np.tile([66, 50], (4, 1)), atol=0.1
    )
