"""What a lost target reports (steptrack.tracking.reacquire.lost_report), against hand-made boxes."""

import numpy as np
import pytest
from steptrack.geometry import xywh_to_xyxy
from steptrack.tracking.reacquire import lost_report
from steptrack.tracking.step import TrackerConfig
from steptrack.tracking.tracker import Tracker

from .scripted import CONFIDENT, Look, ScriptedRunner

KPS = np.array([[10.0, 12.0, 0.2], [14.0, 16.0, 0.1]])
LAST_GOOD = np.array([0.0, 0.0, 20.0, 20.0])


def test_no_holders_keeps_the_decoding():
    box = np.array([50.0, 50.0, 70.0, 70.0])
    b, k = lost_report(box, KPS, LAST_GOOD, np.zeros((0, 4)))
    assert b is box and k is KPS


def test_near_own_last_box_keeps_the_decoding():
    box = np.array([2.0, 0.0, 22.0, 20.0])  # IoU 18/22 with its own last box
    holder = np.array([[15.0, 0.0, 35.0, 20.0]])  # IoU 7/33 with the neighbour
    b, k = lost_report(box, KPS, LAST_GOOD, holder)
    np.testing.assert_array_equal(b, box)
    np.testing.assert_array_equal(k, KPS)


def test_on_a_holder_reports_last_confident_box_and_no_keypoints():
    box = np.array([30.0, 0.0, 50.0, 20.0])  # 0 with its own last box
    holder = np.array([[35.0, 0.0, 55.0, 20.0], [100.0, 100.0, 120.0, 120.0]])
    b, k = lost_report(box, KPS, LAST_GOOD, holder)
    np.testing.assert_array_equal(b, LAST_GOOD)
    assert b is not LAST_GOOD
    assert np.isnan(k[:, :2]).all() and (k[:, 2] == 0).all()
    assert not np.isnan(KPS).any()  # the input is not modified


def test_equal_overlap_keeps_the_decoding():
    box = np.array([10.0, 0.0, 30.0, 20.0])  # 1/3 with both
    holder = np.array([[20.0, 0.0, 40.0, 20.0]])
    b, _ = lost_report(box, KPS, LAST_GOOD, holder)
    np.testing.assert_array_equal(b, box)


def test_tracker_never_reports_a_lost_target_on_its_neighbour():
    frame = np.zeros((240, 320, 3), np.uint8)
    boxes = np.array([[40.0, 40.0, 20.0, 20.0], [62.0, 40.0, 20.0, 20.0]])  # xywh, apart
    r = ScriptedRunner()
    tr = Tracker(runner=r, config=TrackerConfig(reacquire=False, hold_on_overlap=False))
    tr.init(frame, boxes)
    # target 1 is lost and its weak peak lies on target 0 (cell 0: image x 56)
    r.show(CONFIDENT, Look(box_score=0.1, kp_scores=0.1, cell=(0, 2)))
    res = tr.step(frame)
    assert not res[0].lost and res[1].lost
    np.testing.assert_allclose(res[1].box_xyxy, xywh_to_xyxy(boxes[1]), atol=1e-6)
    assert np.isnan(res[1].keypoints[:, :2]).all() and (res[1].keypoints[:, 2] == 0).all()
    assert res[1].box_score == pytest.approx(0.1)  # the score stays what the network said
    # lost but near its own last box: its decoding is reported as it is
    r.show(CONFIDENT, Look(box_score=0.1, kp_scores=0.1, cell=(2, 2)))
    res = tr.step(frame)
    assert res[1].lost and np.isfinite(res[1].keypoints[:, :2]).all()
