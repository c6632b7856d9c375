"""A tracked target never slides onto a held animal (steptrack.tracking.drift): the halved-gap rule as a
pure function, and the Tracker over a scripted runner whose decodings slide or move together."""

from __future__ import annotations

import numpy as np
import pytest
from steptrack.tracking.drift import slid_onto
from steptrack.tracking.step import TrackerConfig
from steptrack.tracking.tracker import Tracker

from .scripted import CONFIDENT, Look, ScriptedRunner

FRAME = np.zeros((240, 320, 3), np.uint8)
# Two 20 px targets side by side: centres (50, 50) and (72, 50). Target 0's crop is 40 px
# wide (scale 2), its cells' centres at image x 34, 42, 50, 58, 66.
BESIDE = np.array([[40.0, 40.0, 20.0, 20.0], [62.0, 40.0, 20.0, 20.0]])  # xywh
SLID = Look(cell=(4, 2), half=(10.0, 10.0))  # target 0 decodes at x 66, 6 px from target 1
PREV = np.array([[50.0, 50.0], [72.0, 50.0]])


def _tracker(config: TrackerConfig | None = None) -> tuple[Tracker, ScriptedRunner]:
    r = ScriptedRunner()
    tr = Tracker(runner=r, config=config)
    tr.init(FRAME, BESIDE)
    return tr, r


def _center(box: np.ndarray) -> np.ndarray:
    return (box[:2] + box[2:]) / 2


@pytest.mark.parametrize("scale", [1.0, 0.37, 4.0])
def test_slid_onto_names_the_neighbour_when_the_gap_halves_at_any_scale(scale):
    both = [True, True]

    def onto(new, holders=both):
        return slid_onto(np.array(new) * scale, PREV * scale, holders)

    # target 0 jumped to 6 px from target 1 (the gap was 22): it slid onto 1's animal
    assert onto([[66.0, 50.0], [72.0, 50.0]]) == [1, -1]
    # the other way round: target 1 moved
    assert onto([[50.0, 50.0], [55.0, 50.0]]) == [-1, 0]
    # the gap shrank, but not by half (12 of 22): each is still on its own animal
    assert onto([[60.0, 50.0], [72.0, 50.0]]) == [-1, -1]
    # positions exchanged (gap 18) or both moving fast side by side (gap kept): nothing
    assert onto([[70.0, 50.0], [52.0, 50.0]]) == [-1, -1]
    assert onto([[66.0, 50.0], [88.0, 50.0]]) == [-1, -1]
    # the neighbour holds nothing (lost): not checked against, nor is a lost target checked
    assert onto([[66.0, 50.0], [72.0, 50.0]], [True, False]) == [-1, -1]
    assert onto([[66.0, 50.0], [72.0, 50.0]], [False, True]) == [-1, -1]


def test_slid_onto_names_the_nearest_of_several_holders():
    prev = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0]])
    new = np.array([[9.0, 1.5], [10.0, 0.0], [10.0, 4.0]])  # within half of both gaps
    assert slid_onto(new, prev, [True] * 3) == [1, -1, -1]
    new[0] = [9.0, 2.5]  # now nearer target 2
    assert slid_onto(new, prev, [True] * 3) == [2, -1, -1]


def test_a_target_sliding_onto_its_neighbour_takes_its_own_side_and_is_contested():
    tr, r = _tracker()
    r.show(Look(cell=(4, 2), half=(10.0, 10.0), second=(1, 2, 0.7)), CONFIDENT)
    res = tr.step(FRAME)
    assert [t.contested for t in res] == [True, False]
    np.testing.assert_allclose(_center(res[0].box_xyxy), [42, 50], atol=0.5)  # its own side
    assert res[0].box_score == pytest.approx(0.7)
    assert not res[0].memory_updated and res[1].memory_updated
    np.testing.assert_allclose(tr.states[0].center, [42, 50], atol=0.5)
    np.testing.assert_allclose(tr.states[1].center, [72, 50], atol=0.5)
    assert tr.stats.contested == 1


def test_with_nothing_on_its_own_side_it_holds_still_not_lost_without_keypoints():
    tr, r = _tracker()
    r.show(SLID, CONFIDENT)
    res = tr.step(FRAME)
    assert res[0].contested and not res[0].lost and not res[0].memory_updated
    np.testing.assert_allclose(_center(res[0].box_xyxy), [50, 50], atol=0.5)
    assert np.isnan(res[0].keypoints[:, :2]).all() and (res[0].keypoints[:, 2] == 0).all()
    np.testing.assert_allclose(tr.states[0].center, [50, 50], atol=0.5)
    assert not tr.states[0].lost and tr.states[0].search is None
    # next frame it is back on its own animal and tracks as before
    r.show(CONFIDENT, CONFIDENT)
    res = tr.step(FRAME)
    assert [t.contested for t in res] == [False, False]
    assert [t.memory_updated for t in res] == [True, True]


def test_without_the_rule_the_target_follows_the_neighbours_animal():
    tr, r = _tracker(TrackerConfig(refuse_drift=False))
    r.show(SLID, CONFIDENT)
    res = tr.step(FRAME)
    assert [t.contested for t in res] == [False, False]
    np.testing.assert_allclose(tr.states[0].center, [66, 50], atol=0.5)  # on target 1's side


def test_a_pair_moving_together_is_left_alone():
    tr, r = _tracker()
    r.show(SLID, Look(cell=(4, 2)))  # both 16 px to the right: the gap is kept
    res = tr.step(FRAME)
    assert [t.contested for t in res] == [False, False]
    np.testing.assert_allclose(tr.states[0].center, [66, 50], atol=0.5)
    np.testing.assert_allclose(tr.states[1].center, [88, 50], atol=0.5)
