"""STEP losses against hand-computed values and an independent GIoU."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from steptrack.export.losses import (
    LossWeights,
    hinged_offset_loss,
    ltrb_giou_loss,
    step_loss,
    target_classification_loss,
)


def test_target_classification_loss_hand_case():
    pred = torch.tensor([[[0.5, 0.2], [-0.1, 0.3]]])
    target = torch.tensor([[[1.0, 0.0], [0.04, 0.06]]])
    # positives (target > 0.05): (0.5-1)^2 = 0.25, (0.3-0.06)^2 = 0.0576
    # negatives: relu(0.2)^2 = 0.04, relu(-0.1)^2 = 0 (target 0.04 is below the threshold)
    expected = (0.25 + 0.0576 + 0.04 + 0.0) / 4
    assert float(target_classification_loss(pred, target, 0.05)) == pytest.approx(expected)
    # a different threshold makes the 0.04 cell positive: (-0.1 - 0.04)^2 = 0.0196
    expected2 = (0.25 + 0.0576 + 0.04 + 0.0196) / 4
    assert float(target_classification_loss(pred, target, 0.01)) == pytest.approx(expected2)


def _giou_xyxy(a, b):
    """Independent GIoU of two xyxy boxes."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    area = lambda r: (r[2] - r[0]) * (r[3] - r[1])  # noqa: E731
    union = area(a) + area(b) - inter
    enc = (max(a[2], b[2]) - min(a[0], b[0])) * (max(a[3], b[3]) - min(a[1], b[1]))
    return inter / union - (enc - union) / enc


def _ltrb(box, c):
    return [c[0] - box[0], c[1] - box[1], box[2] - c[0], box[3] - c[1]]


def _as_map(ltrb):
    return torch.tensor(ltrb, dtype=torch.float64).reshape(1, 4, 1, 1)


def test_ltrb_giou_identical_is_zero():
    t = torch.rand(2, 4, 3, 3, dtype=torch.float64) + 0.1
    w = torch.ones(2, 3, 3, dtype=torch.float64)
    assert float(ltrb_giou_loss(t, t.clone(), w)) == pytest.approx(0.0, abs=1e-12)


def test_ltrb_giou_hand_pair():
    # cell centre (0, 0): pred box [-1,-1,1,1], target box [0,0,2,2]
    # inter 1, union 4+4-1 = 7, enclosing 3x3 = 9 -> GIoU = 1/7 - 2/9 = -5/63
    pred, target = _as_map([1, 1, 1, 1]), _as_map([0, 0, 2, 2])
    w = torch.ones(1, 1, 1, dtype=torch.float64)
    assert _giou_xyxy([-1, -1, 1, 1], [0, 0, 2, 2]) == pytest.approx(-5 / 63)
    assert float(ltrb_giou_loss(pred, target, w)) == pytest.approx(1 + 5 / 63)


def test_ltrb_giou_random_pairs_weighted_mean():
    rng = np.random.default_rng(0)
    n = 6
    preds, targets, losses = [], [], []
    for _ in range(n):
        c = rng.uniform(-5, 5, 2)
        pb = np.concatenate([c - rng.uniform(0.2, 3, 2), c + rng.uniform(0.2, 3, 2)])
        tb = np.concatenate([rng.uniform(-8, 8, 2), [0, 0]])
        tb[2:] = tb[:2] + rng.uniform(0.5, 6, 2)
        preds.append(_ltrb(pb, c))
        targets.append(_ltrb(tb, c))  # may be negative: the cell centre outside the target
        losses.append(1 - _giou_xyxy(pb, tb))
    pred = torch.tensor(preds, dtype=torch.float64).T.reshape(1, 4, 2, 3)
    target = torch.tensor(targets, dtype=torch.float64).T.reshape(1, 4, 2, 3)
    weights = np.array([2.0, 1.0, 0.0, 0.5, 1.0, 0.0])
    w = torch.tensor(weights).reshape(1, 2, 3)
    expected = float(np.sum(weights * losses) / weights.sum())
    assert float(ltrb_giou_loss(pred, target, w)) == pytest.approx(expected, rel=1e-9)


def test_hinged_offset_loss_hand_case():
    b, k, h, w = 1, 2, 2, 2
    scale = 4.0
    pred = torch.zeros(b, 2 * k, h, w)
    target = torch.zeros(b, 2 * k, h, w)
    # keypoint 0 (channels 0=x, 1=y); errors given in cell units, divided by scale
    pred[0, 0, 0, 0] = 1.0 / scale  # e_x = 1.0 at cell (0, 0)
    pred[0, 1, 0, 0] = -0.25 / scale  # e_y = -0.25 at cell (0, 0)
    pred[0, 1, 0, 1] = 2.0 / scale  # e_y = 2.0 at cell (0, 1)
    pred[0, 0, 1, 1] = 9.0 / scale  # big error at a cell that is not near: ignored
    pred[0, 2:, :, :] = 5.0  # keypoint 1 is invisible: ignored
    near = torch.zeros(b, k, h, w)
    near[0, 0, 0, 0] = 1.0
    near[0, 0, 0, 1] = 0.3
    near[0, 1] = 1.0
    visible = torch.tensor([[True, False]])
    # hinge 0.5: (1 - 0.5)^2 + 0 at cell (0,0); (2 - 0.5)^2 at cell (0,1); 2 supervised cells
    out = hinged_offset_loss(pred, target, near, visible, scale, hinge=0.5)
    assert float(out) == pytest.approx((0.25 + 2.25) / 2)
    # no hinge: (1 + 0.0625 + 4) / 2
    out0 = hinged_offset_loss(pred, target, near, visible, scale, hinge=0.0)
    assert float(out0) == pytest.approx((1 + 0.0625 + 4) / 2)
    # nothing visible: 0 (no division by zero)
    out_none = hinged_offset_loss(pred, target, near, torch.tensor([[False, False]]), scale)
    assert float(out_none) == 0.0


def test_step_loss_returns_all_parts_and_weighted_sum():
    torch.manual_seed(0)
    b, m, k, h, g = 2, 2, 3, 4, 8
    out = {
        "bgm": torch.rand(b, h, h),
        "kgm": torch.rand(b, k, h, h),
        "ltrb": torch.rand(b, 4, h, h) + 0.1,
        "kom": torch.randn(b, 2 * k, h, h) * 0.1,
        "gmsp_mem": torch.rand(b, m, k, g, g),
    }
    batch = {
        "test_bgm": torch.rand(b, h, h),
        "test_bom": torch.rand(b, 4, h, h) + 0.1,
        "test_kgm": torch.rand(b, k, h, h),
        "test_kom": torch.randn(b, 2 * k, h, h) * 0.1,
        "test_vis": torch.tensor([[True, False, True], [True, True, True]]),
        "mem_kgmsp": torch.rand(b, m, k, g, g),
    }
    w = LossWeights(bgm=1.0, giou=2.0, kgm=3.0, kom=4.0, gmsp=5.0)
    parts = step_loss(out, batch, 4.0, w)
    assert set(parts) == {"bgm", "giou", "kgm", "kom", "gmsp", "loss"}
    for v in parts.values():
        assert v.ndim == 0 and torch.isfinite(v) and float(v) > 0
    expected = (
        parts["bgm"] + 2 * parts["giou"] + 3 * parts["kgm"] + 4 * parts["kom"] + 5 * parts["gmsp"]
    )
    assert float(parts["loss"]) == pytest.approx(float(expected), rel=1e-6)
    assert float(parts["bgm"]) == pytest.approx(
        float(target_classification_loss(out["bgm"], batch["test_bgm"], w.cls_threshold))
    )
    # invisible keypoints' maps are zeroed before the kgm loss: changing them changes nothing
    batch2 = dict(batch)
    batch2["test_kgm"] = batch["test_kgm"].clone()
    batch2["test_kgm"][0, 1] = 0.9
    parts2 = step_loss(out, batch2, 4.0, w)
    assert float(parts2["kgm"]) == pytest.approx(float(parts["kgm"]))
