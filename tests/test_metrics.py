"""Hand-computed checks of steptrack.analysis.metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from steptrack.analysis import metrics as M

NAN = np.nan


def test_mse_excludes_invisible_and_missing_predictions():
    gt = np.array([[0.0, 0.0], [10.0, 0.0], [NAN, NAN], [5.0, 5.0]])
    pred = np.array([[3.0, 4.0], [10.0, 1.0], [1.0, 1.0], [NAN, NAN]])
    # scored: kp0 (d^2 = 25), kp1 (d^2 = 1); kp2 invisible, kp3 missing prediction
    assert M.mse(pred, gt) == pytest.approx(13.0)
    assert M.missing_predictions(pred, gt) == 1
    assert math.isnan(M.mse(np.full((2, 2), NAN), gt[:2]))


def test_mse_pools_over_leading_axes():
    gt = np.zeros((2, 3, 1, 2))
    pred = np.zeros((2, 3, 1, 2))
    pred[0, 0, 0] = [2.0, 0.0]  # d^2 = 4 over 6 points
    assert M.mse(pred, gt) == pytest.approx(4.0 / 6.0)


def test_oks_coco_formula():
    gt = np.array([[0.0, 0.0], [0.0, 0.0], [NAN, NAN]])
    pred = np.array([[3.0, 4.0], [0.0, 0.0], [9.0, 9.0]])
    area, sig = 100.0, np.array([0.1, 0.1, 0.1])
    # k = 0.2, 2 s^2 k^2 = 2 * 100 * 0.04 = 8 -> exp(-25/8) and exp(0) over 2 visible points
    expect = (math.exp(-25.0 / 8.0) + 1.0) / 2.0
    assert M.oks(pred, gt, area, sig) == pytest.approx(expect)


def test_oks_missing_prediction_counts_zero_and_batches():
    gt = np.zeros((2, 2, 2))
    pred = np.zeros((2, 2, 2))
    pred[1, 1] = NAN
    out = M.oks(pred, gt, np.array([50.0, 50.0]), 0.05)
    np.testing.assert_allclose(out, [1.0, 0.5])
    # no visible keypoint / bad area -> NaN
    assert np.isnan(M.oks(pred[0], np.full((2, 2), NAN), 10.0))
    assert np.isnan(M.oks(pred[0], gt[0], 0.0))


def test_oks_default_sigma():
    gt = np.zeros((1, 2))
    pred = np.array([[1.0, 0.0]])
    k2 = (2 * M.DEFAULT_OKS_SIGMA) ** 2
    assert M.oks(pred, gt, 4.0) == pytest.approx(math.exp(-1.0 / (2 * 4.0 * k2)))


def test_pdj_threshold_on_box_diagonal():
    box = np.array([0.0, 0.0, 30.0, 40.0])  # diagonal 50 -> 0.05 * 50 = 2.5 px
    gt = np.array([[10.0, 10.0], [20.0, 20.0], [5.0, 5.0], [NAN, NAN]])
    pred = np.array([[12.0, 10.0], [20.0, 23.0], [NAN, NAN], [0.0, 0.0]])
    # kp0 at 2 px: hit; kp1 at 3 px: miss; kp2 missing prediction: miss; kp3 invisible
    assert M.pdj(pred, gt, box, 0.05) == pytest.approx(1.0 / 3.0)
    assert M.pdj(pred, gt, box, 0.08) == pytest.approx(2.0 / 3.0)  # 4 px
    assert M.pdj_hits(pred, gt, box, 0.08) == (2, 3)
    assert math.isnan(M.pdj(pred, np.full((4, 2), NAN), box, 0.05))


def test_iou_and_op_curve_auc():
    a = np.array([[0.0, 0.0, 10.0, 10.0]] * 4)
    b = np.array(
        [
            [0.0, 0.0, 10.0, 10.0],  # 1.0
            [0.0, 0.0, 10.0, 5.0],  # 0.5
            [20.0, 20.0, 30.0, 30.0],  # 0.0
            [NAN, NAN, NAN, NAN],  # lost -> 0
        ]
    )
    ious = M.iou(a, b)
    np.testing.assert_allclose(ious, [1.0, 0.5, 0.0, 0.0])
    t, op = M.op_curve(ious, [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(op, [0.5, 0.5, 0.25, 0.25, 0.0])  # strictly greater
    assert M.auc(op) == pytest.approx(0.3)
    # default grid: AUC of a constant IoU v is ~v
    _, op = M.op_curve(np.full(10, 0.62))
    assert M.auc(op) == pytest.approx(0.61)  # thresholds 0.01..0.61 below 0.62
    _, op = M.op_curve(np.array([NAN]))
    assert np.all(np.isnan(op)) and math.isnan(M.auc(op))


def test_identity_swaps_by_iou_ties_not_swaps():
    gt = np.array(
        [
            [[0, 0, 10, 10], [20, 0, 30, 10]],
            [[0, 0, 10, 10], [20, 0, 30, 10]],
            [[0, 0, 10, 10], [20, 0, 30, 10]],
            [[0, 0, 10, 10], [NAN, NAN, NAN, NAN]],
        ],
        dtype=float,
    )
    pred = np.array(
        [
            [[0, 0, 10, 10], [20, 0, 30, 10]],  # both on their own
            [[20, 0, 30, 10], [20, 0, 30, 10]],  # track 0 sits on gt 1: swap
            [[50, 50, 60, 60], [NAN, NAN, NAN, NAN]],  # 0 vs 0 tie, lost: no swaps
            [[0, 0, 10, 10], [0, 0, 10, 10]],  # track 1's own gt unlabelled: no swap
        ],
        dtype=float,
    )
    sw = M.identity_swaps(pred, gt, [0, 1])
    np.testing.assert_array_equal(sw, [[0, 0], [1, 0], [0, 0], [0, 0]])
    # assignment reversed: every overlapping frame is a swap
    sw = M.identity_swaps(pred, gt, [1, 0])
    np.testing.assert_array_equal(sw, [[1, 1], [0, 1], [0, 0], [0, 0]])
    assert not M.identity_swaps(pred, gt, [-1, -1]).any()


def test_per_keypoint_errors():
    gt = np.zeros((3, 2, 2))
    pred = np.zeros((3, 2, 2))
    pred[:, 0, 0] = [1.0, 2.0, 6.0]
    pred[2, 1] = NAN
    gt[0, 1] = NAN
    e = M.per_keypoint_errors(pred, gt)
    np.testing.assert_allclose(e["mean"], [3.0, 0.0])
    np.testing.assert_allclose(e["median"], [2.0, 0.0])
    np.testing.assert_array_equal(e["count"], [3, 1])
    np.testing.assert_array_equal(e["missing"], [0, 1])


def test_assign_targets_maximises_total_iou():
    m = np.array([[0.6, 0.5], [0.55, 0.0]])  # greedy would give 0.6; best total 1.05
    assert M.assign_targets(m) == [1, 0]
    assert M.assign_targets(np.array([[0.0, 0.9], [0.0, 0.8], [0.7, 0.0]])) == [1, -1, 0]
    assert M.assign_targets(np.zeros((2, 2))) == [-1, -1]
    big = np.eye(10) * 0.9
    assert M.assign_targets(big) == list(range(10))
