"""STEP training losses (paper Eq. 7-9), as pure tensor functions."""

from __future__ import annotations

from dataclasses import dataclass

import torch


def target_classification_loss(pred: torch.Tensor, target: torch.Tensor, threshold: float = 0.05):
    """DiMP's loss: squared error on positive cells (target > threshold), squared ReLU on the rest.

    Mean over all cells of every map in the batch.
    """
    pos = target > threshold
    err = torch.where(pos, pred - target, torch.relu(pred))
    return (err**2).mean()


def ltrb_giou_loss(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """1 - GIoU between boxes given as LTRB distances from the same cell centre.

    pred/target (B, 4, H, W) (positive inside the box), weight (B, H, W) selects and weighs
    the cells (e.g. the positive region of the target map). Returns the weighted mean.
    """
    pl, pt, pr, pb = pred.unbind(1)
    tl, tt, tr, tb = target.unbind(1)
    area_p = (pl + pr) * (pt + pb)
    area_t = (tl + tr) * (tt + tb)
    iw = torch.minimum(pl, tl) + torch.minimum(pr, tr)
    ih = torch.minimum(pt, tt) + torch.minimum(pb, tb)
    inter = iw.clamp(min=0) * ih.clamp(min=0)
    union = area_p + area_t - inter
    cw = torch.maximum(pl, tl) + torch.maximum(pr, tr)
    ch = torch.maximum(pt, tt) + torch.maximum(pb, tb)
    enclose = cw * ch
    giou = inter / union.clamp(min=1e-9) - (enclose - union) / enclose.clamp(min=1e-9)
    w = weight.clamp(min=0)
    return ((1.0 - giou) * w).sum() / w.sum().clamp(min=1e-9)


def hinged_offset_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    near: torch.Tensor,
    visible: torch.Tensor,
    scale: float,
    hinge: float = 0.0,
) -> torch.Tensor:
    """Hinged MSE on keypoint offsets, on cells near each visible keypoint only.

    pred/target (B, 2K, H, W) normalised offsets; near (B, K, H, W) >0 on the cells to
    supervise (e.g. K_gm above threshold); visible (B, K) bool. Errors are multiplied by
    ``scale`` (crop size / stride: cell units) so the loss is O(1); ``hinge`` (cells) is a
    dead zone: relu(|e| - hinge)^2.
    """
    b, k2, h, w = pred.shape
    e = (pred - target).reshape(b, k2 // 2, 2, h, w) * scale
    e = torch.relu(e.abs() - hinge) ** 2
    m = (near > 0).float() * visible[:, :, None, None].float()
    return (e.sum(2) * m).sum() / m.sum().clamp(min=1.0)


@dataclass
class LossWeights:
    """Paper weights: 100 box map, 10 GIoU, 100 keypoint maps, 10 offsets, 100 GMSP."""

    bgm: float = 100.0
    giou: float = 10.0
    kgm: float = 100.0
    kom: float = 10.0
    gmsp: float = 100.0
    cls_threshold: float = 0.05
    offset_hinge: float = 0.0


def step_loss(out: dict, batch: dict, cfg_scale: float, w: LossWeights) -> dict[str, torch.Tensor]:
    """All STEP terms for one batch; returns the parts and their weighted sum under 'loss'."""
    thr = w.cls_threshold
    vis = batch["test_vis"]
    kgm_t = batch["test_kgm"] * vis[:, :, None, None]
    parts = {
        "bgm": target_classification_loss(out["bgm"], batch["test_bgm"], thr),
        "giou": ltrb_giou_loss(out["ltrb"], batch["test_bom"], (batch["test_bgm"] > thr).float()),
        "kgm": target_classification_loss(out["kgm"], kgm_t, thr),
        "kom": hinged_offset_loss(
            out["kom"], batch["test_kom"], kgm_t > thr, vis, cfg_scale, w.offset_hinge
        ),
        "gmsp": target_classification_loss(out["gmsp_mem"], batch["mem_kgmsp"], thr),
    }
    parts["loss"] = (
        w.bgm * parts["bgm"]
        + w.giou * parts["giou"]
        + w.kgm * parts["kgm"]
        + w.kom * parts["kom"]
        + w.gmsp * parts["gmsp"]
    )
    return parts
