"""What a keypoint score says (``steptrack eval``'s score table): the bins and the AUROC on
hand-computed cases, the AUROC against a brute-force count of pairs, and the table of a
tracks CSV scored against its labels."""

from __future__ import annotations

import math

import numpy as np
from steptrack.analysis import metrics as M
from steptrack.analysis.evaluation import evaluate_arrays, score_reliability
from steptrack.analysis.report import format_table


def test_score_bins_by_hand():
    scores = np.array([0.05, 0.15, 0.15, 1.0, 0.95, np.nan])
    hits = np.array([True, False, True, True, False, True])
    bins = M.score_bins(scores, hits)
    assert [b["count"] for b in bins] == [1, 2, 0, 0, 0, 0, 0, 0, 0, 2]
    assert bins[0]["hit_share"] == 1.0 and bins[1]["hit_share"] == 0.5
    assert bins[9] == {"lo": 0.9, "hi": 1.0, "count": 2, "hit_share": 0.5}  # 1.0 is in it
    assert math.isnan(bins[2]["hit_share"])


def test_auroc_by_hand_and_against_every_pair():
    # hits score 0.9 and 0.8, misses 0.1 and 0.8: 3 pairs won, one tied -> 3.5 / 4
    assert M.score_auroc(np.array([0.9, 0.8, 0.1, 0.8]), np.array([1, 1, 0, 0], bool)) == 0.875
    assert math.isnan(M.score_auroc(np.array([0.3, 0.4]), np.array([True, True])))
    rng = np.random.default_rng(0)
    s = np.round(rng.random(300), 2)  # ties on purpose
    h = rng.random(300) < s
    pos, neg = s[h], s[~h]
    brute = ((pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()) / (
        len(pos) * len(neg)
    )
    assert abs(M.score_auroc(s, h) - brute) < 1e-12


def test_reliability_of_keypoints_by_hand():
    gt_boxes = np.array([[0.0, 0.0, 30.0, 40.0]] * 2)  # diagonal 50: a hit is within 2.5 px
    gt = np.array([[[10.0, 10.0], [20.0, 20.0]], [[10.0, 10.0], [np.nan, np.nan]]])
    pred = np.array([[[11.0, 10.0], [25.0, 20.0]], [[np.nan, np.nan], [20.0, 20.0]]])
    scores = np.array([[0.95, 0.85], [0.15, 0.99]])
    rel = score_reliability(scores, pred, gt, gt_boxes)
    # scored: the three visible keypoints; hit: only the first (1 px off); the masked one
    # (no position, score 0.15) is a miss; the invisible one (score 0.99) is not scored
    assert rel["keypoints"] == 3 and rel["pdj"] == 0.05
    got = {(b["lo"], b["count"], b["hit_share"]) for b in rel["bins"] if b["count"]}
    assert got == {(0.1, 1, 0.0), (0.8, 1, 0.0), (0.9, 1, 1.0)}
    assert rel["auroc"] == 1.0  # the hit outscores both misses


def test_evaluate_arrays_reports_it_when_scores_are_given_and_eval_prints_it():
    rng = np.random.default_rng(1)
    F, K = 40, 3
    gb = np.tile([[[0.0, 0.0, 60.0, 80.0]]], (F, 1, 1))
    gk = rng.uniform(10, 50, (F, 1, K, 2))
    err = rng.uniform(0, 10, (F, 1, K))
    pk = np.concatenate([gk + err[..., None] / np.sqrt(2), (1 - err / 10)[..., None]], -1)
    res = evaluate_arrays(gb, pk, gb, gk)
    rel = res["overall"]["score_reliability"]
    assert rel["keypoints"] == F * K and rel["auroc"] == 1.0  # the score falls with the error
    assert "score_reliability" not in evaluate_arrays(gb, pk[..., :2], gb, gk)["overall"]
    text = format_table(res)
    assert "keypoint score against PDJ@0.05 hits, all targets: AUROC 1.00" in text
    assert "0.9-1.0" in text


def test_box_score_reliability_by_hand():
    from steptrack.analysis.evaluation import box_score_reliability

    gt = np.array([[0.0, 0.0, 10.0, 10.0]] * 3)
    pred = np.array([[0.0, 0.0, 10.0, 10.0], [6.0, 0.0, 16.0, 10.0], [np.nan] * 4])
    # IoU 1 (hit), 40 / 160 = 0.25 (miss), no box (miss)
    rel = box_score_reliability(np.array([0.9, 0.3, 0.05]), pred, gt)
    assert rel["iou"] == 0.5 and rel["boxes"] == 3 and rel["auroc"] == 1.0
    got = {(b["lo"], b["count"], b["hit_share"]) for b in rel["bins"] if b["count"]}
    assert got == {(0.0, 1, 0.0), (0.3, 1, 0.0), (0.9, 1, 1.0)}
    gb = gt[:, None]
    res = evaluate_arrays(pred[:, None], np.zeros((3, 1, 2, 2)), gb, np.zeros((3, 1, 2, 2)),
                          assignment=[0], box_scores=np.array([[0.9], [0.3], [0.05]]))  # fmt: skip
    assert res["overall"]["box_score_reliability"]["auroc"] == 1.0
    assert "box score against IoU >= 0.5 hits, all targets: AUROC 1.00" in format_table(res)
