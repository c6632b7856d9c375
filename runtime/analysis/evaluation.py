"""Tracks scored against ground truth, as arrays (docs/architecture.md §5); reading them from a
tracks CSV and label files is :mod:`steptrack.analysis.eval_files` (``steptrack eval``).

Ground truth is anything :func:`steptrack.labels.readers.read_labels` reads (SLEAP .slp,
DeepLabCut project / CSV / H5, COCO JSON), turned into frame-aligned arrays by
:func:`steptrack.analysis.ground_truth.ground_truth_arrays` (how CSV frames meet labelled
video frames and images is described there).

Evaluated frames are the labelled frames between the first and the last frame of the
tracks CSV (and inside ``frames``). A labelled frame without a CSV row scores like a lost
frame (IoU 0, keypoints missed). Predicted targets are paired with ground-truth tracks by
``targets`` or automatically by the largest total box IoU at the start of the evaluation
(:func:`auto_assignment`).

Metric definitions and the handling of missing keypoints are in
:mod:`steptrack.analysis.metrics`; the whole run reports per target and overall (pooled
over targets) values. Identity metrics (IDF1, identity switches, switches per hour, the
longest run on the right animal) come from :mod:`steptrack.analysis.identity`, which
pairs tracks and animals on its own (one pairing for the whole clip, IoU >= 0.5).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from . import identity as ID
from . import metrics as M

PDJ_THRESHOLDS: tuple[float, ...] = (0.05, 0.08)
OP_REPORTED: tuple[float, ...] = (0.5, 0.75)


def _nanmean(v: np.ndarray) -> float:
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def _pair_metrics(
    pred_boxes: np.ndarray,
    pred_kp: np.ndarray,
    gt_boxes: np.ndarray,
    gt_kp: np.ndarray,
    lost: np.ndarray,
    swaps: np.ndarray,
    sigmas: np.ndarray,
    keypoint_names: Sequence[str],
) -> dict[str, Any]:
    """Metrics of one or more (track, ground truth) pairs stacked on the first axis.

    All inputs are restricted to the evaluated (labelled) frames already: ``pred_boxes``
    (N, 4), ``pred_kp`` (N, K, 2), ``gt_boxes`` (N, 4), ``gt_kp`` (N, K, 2), ``lost`` and
    ``swaps`` (N,).
    """
    n = len(gt_boxes)
    ious = M.iou(pred_boxes, gt_boxes) if n else np.zeros(0)
    thr, op = M.op_curve(ious)
    area = (gt_boxes[:, 2] - gt_boxes[:, 0]) * (gt_boxes[:, 3] - gt_boxes[:, 1])
    oks = M.oks(pred_kp, gt_kp, area, sigmas) if n else np.zeros(0)
    out: dict[str, Any] = {
        "frames": int(n),
        "mse": M.mse(pred_kp, gt_kp),
        "oks": _nanmean(oks),
    }
    for t in PDJ_THRESHOLDS:
        out[f"pdj@{t:.2f}"] = M.pdj(pred_kp, gt_kp, gt_boxes, t)
    out["mean_iou"] = _nanmean(ious)
    out["op_auc"] = M.auc(op)
    for t in OP_REPORTED:
        out[f"op@{t:.2f}"] = float(np.mean(ious > t)) if n else float("nan")
    out["swap_frames"] = int(np.sum(swaps))
    out["lost_frames"] = int(np.sum(lost))
    out["no_box_frames"] = int(np.sum(~np.all(np.isfinite(pred_boxes), axis=-1)))
    out["visible_keypoints"] = int(M.visible(gt_kp).sum())
    out["missing_keypoints"] = M.missing_predictions(pred_kp, gt_kp)
    pk = M.per_keypoint_errors(pred_kp, gt_kp)
    pdj_k = {
        t: M.per_keypoint_pdj(pred_kp, gt_kp, gt_boxes, t)
        if n
        else np.full(len(pk["mean"]), np.nan)
        for t in PDJ_THRESHOLDS
    }
    out["per_keypoint"] = {
        name: {
            "mean_px": float(pk["mean"][k]),
            "median_px": float(pk["median"][k]),
            "rmse_px": float(pk["rmse"][k]),
            **{f"pdj@{t:.2f}": float(pdj_k[t][k]) for t in PDJ_THRESHOLDS},
            "count": int(pk["count"][k]),
            "missing": int(pk["missing"][k]),
        }
        for k, name in enumerate(keypoint_names)
    }
    out["_op_curve"] = op
    out["_ious"] = ious
    return out


#: Frames (per ground-truth target) whose IoUs decide the automatic pairing.
MATCH_FRAMES: int = 10


def auto_assignment(pred_boxes: np.ndarray, gt_boxes: np.ndarray) -> list[int]:
    """Pair tracks with ground-truth targets by box overlap at the start of the evaluation.

    The score of a (track, target) pair is its mean IoU over the first
    :data:`MATCH_FRAMES` evaluated frames on which the target is labelled (so a target
    unlabelled on the first frame still gets paired); the pairing maximises the total score
    (:func:`steptrack.analysis.metrics.assign_targets`). Pairs without any overlap stay unpaired.

    Args:
        pred_boxes: ``(F, T, 4)`` xyxy track boxes on the evaluated frames.
        gt_boxes: ``(F, G, 4)`` xyxy ground-truth boxes (NaN where not labelled).

    Returns:
        length-T ground-truth index per track (-1 for none).
    """
    T, G = pred_boxes.shape[1], gt_boxes.shape[1]
    score = np.zeros((T, G))
    for g in range(G):
        rows = np.flatnonzero(np.all(np.isfinite(gt_boxes[:, g]), axis=-1))[:MATCH_FRAMES]
        if rows.size:
            score[:, g] = M.iou(pred_boxes[rows], gt_boxes[rows, g][:, None, :]).mean(axis=0)
    return M.assign_targets(score)


def evaluate_arrays(
    pred_boxes: np.ndarray,
    pred_keypoints: np.ndarray,
    gt_boxes: np.ndarray,
    gt_keypoints: np.ndarray,
    *,
    assignment: Sequence[int] | None = None,
    lost: np.ndarray | None = None,
    sigmas: Sequence[float] | np.ndarray | None = None,
    keypoint_names: Sequence[str] | None = None,
    target_ids: Sequence[str] | None = None,
    gt_ids: Sequence[str] | None = None,
    frames: Sequence[int] | np.ndarray | None = None,
    fps: float | None = None,
    box_scores: np.ndarray | None = None,
) -> dict[str, Any]:
    """Score tracks against ground truth, all arrays aligned on the evaluated frames.

    Args:
        pred_boxes: ``(F, T, 4)`` xyxy track boxes, NaN where the tracker gave none.
        pred_keypoints: ``(F, T, K, 2|3)`` predicted keypoints; a third column (their
            scores) gives ``overall["score_reliability"]``: what the scores say of a
            keypoint being a PDJ@0.05 hit (:func:`score_reliability`).
        gt_boxes: ``(F, G, 4)`` xyxy ground-truth boxes, NaN where a target is not labelled
            on a frame (that frame is then not evaluated for it).
        gt_keypoints: ``(F, G, K, 2)`` ground-truth keypoints, NaN = not visible.
        assignment: ground-truth index per track (-1: not evaluated); default
            :func:`auto_assignment`.
        lost: ``(F, T)`` lost flags of the tracker (counted, not used to score).
        sigmas: ``(K,)`` OKS sigmas; default :data:`steptrack.analysis.metrics.DEFAULT_OKS_SIGMA`.
        keypoint_names: K names for the per-keypoint table.
        target_ids: T track names; gt_ids: G ground-truth names; frames: F frame numbers.
        fps: video frame rate, for identity switches per hour.
        box_scores: ``(F, T)`` the tracks' box scores: they give
            ``overall["box_score_reliability"]`` (what they say of the box overlapping its
            animal's by IoU >= 0.5, :func:`box_score_reliability`).

    Returns:
        ``{"targets": [per-pair dict], "overall": dict, "matching": {track: gt},
        "identity": dict, "keypoints": [...], "sigmas": [...], "op_thresholds": [...],
        ...}``; each metric dict has frames, mse, oks, pdj@0.05, pdj@0.08, mean_iou,
        op_auc, op@0.50, op@0.75, swap_frames, lost_frames, no_box_frames, visible/missing
        keypoints, per_keypoint, op_curve, idf1 and id_switches (a target's row: those of
        its ground-truth animal; overall: all animals), and overall also
        switches_per_hour. ``identity`` is :func:`identity_summary`. Values with nothing
        to score are NaN.
    """
    pb = np.asarray(pred_boxes, dtype=np.float64)
    raw = np.asarray(pred_keypoints, dtype=np.float64)
    pk, ps = raw[..., :2], (raw[..., 2] if raw.shape[-1] > 2 else None)
    bs = None if box_scores is None else np.asarray(box_scores, dtype=np.float64)
    gb = np.asarray(gt_boxes, dtype=np.float64)
    gk = np.asarray(gt_keypoints, dtype=np.float64)[..., :2]
    F, T = pb.shape[:2]
    G = gb.shape[1]
    K = gk.shape[2]
    if pk.shape[:3] != (F, T, K) or gk.shape[:2] != (F, G) or gb.shape[0] != F:
        raise ValueError(
            f"shapes disagree: pred boxes {pb.shape}, pred keypoints {pk.shape}, "
            f"gt boxes {gb.shape}, gt keypoints {gk.shape}"
        )
    names = list(keypoint_names) if keypoint_names is not None else [str(k) for k in range(K)]
    tids = [str(t) for t in target_ids] if target_ids is not None else [str(t) for t in range(T)]
    gids = [str(g) for g in gt_ids] if gt_ids is not None else [str(g) for g in range(G)]
    lost_a = np.zeros((F, T), bool) if lost is None else np.asarray(lost, dtype=bool)
    sig = np.broadcast_to(
        np.asarray(M.DEFAULT_OKS_SIGMA if sigmas is None else sigmas, dtype=np.float64), (K,)
    )
    if assignment is None:
        assignment = auto_assignment(pb, gb)
    assignment = [int(a) for a in assignment]
    if len(assignment) != T:
        raise ValueError(f"assignment has {len(assignment)} entries for {T} tracks")
    swaps = M.identity_swaps(pb, gb, assignment)

    per: list[dict[str, Any]] = []
    pooled: dict[str, list[np.ndarray]] = {k: [] for k in ("pb", "pk", "gb", "gk", "lost", "sw")}
    pooled_scores: list[np.ndarray] = []
    pooled_box_scores: list[np.ndarray] = []
    for t, g in enumerate(assignment):
        if g < 0:
            continue
        rows = np.all(np.isfinite(gb[:, g]), axis=-1)  # frames where this target is labelled
        parts = (
            pb[rows, t],
            pk[rows, t],
            gb[rows, g],
            gk[rows, g],
            lost_a[rows, t],
            swaps[rows, t],
        )
        for key, v in zip(pooled, parts):
            pooled[key].append(v)
        if ps is not None:
            pooled_scores.append(ps[rows, t])
        if bs is not None:
            pooled_box_scores.append(bs[rows, t])
        d = _pair_metrics(*parts, sig, names)
        d = {"target": tids[t], "gt": gids[g], **d}
        per.append(d)
    if per:
        cat = [np.concatenate(pooled[k]) for k in pooled]
    else:
        cat = [np.zeros((0, 4)), np.zeros((0, K, 2)), np.zeros((0, 4)), np.zeros((0, K, 2))]
        cat += [np.zeros(0, bool), np.zeros(0, bool)]
    c_pb, c_pk, c_gb, c_gk, c_lost, c_sw = cat
    overall = {
        "target": "all",
        "gt": "all",
        **_pair_metrics(c_pb, c_pk, c_gb, c_gk, c_lost, c_sw, sig, names),
    }
    if ps is not None:
        c_ps = np.concatenate(pooled_scores) if pooled_scores else np.zeros((0, K))
        overall["score_reliability"] = score_reliability(c_ps, c_pk, c_gk, c_gb)
    if bs is not None:
        c_bs = np.concatenate(pooled_box_scores) if pooled_box_scores else np.zeros(0)
        overall["box_score_reliability"] = box_score_reliability(c_bs, c_pb, c_gb)
    thr = M.DEFAULT_OP_THRESHOLDS
    for d in [*per, overall]:
        d["op_curve"] = d.pop("_op_curve").tolist()
        d.pop("_ious")
    fr = [int(f) for f in frames] if frames is not None else list(range(F))
    ident = identity_summary(
        ID.identity_metrics(pb, gb, lost_a, fps=fps, frames=fr), tids, gids, fps
    )
    for d in per:
        g = ident["per_gt"][d["gt"]]
        d["idf1"], d["id_switches"] = g["idf1"], g["switches"]
    overall["idf1"] = ident["idf1"]
    overall["id_switches"] = ident["id_switches"]
    overall["switches_per_hour"] = ident["switches_per_hour"]
    return {
        "targets": per,
        "overall": overall,
        "matching": {tids[t]: (gids[g] if g >= 0 else None) for t, g in enumerate(assignment)},
        "identity": ident,
        "unmatched_gt": [gids[g] for g in range(G) if g not in assignment],
        "keypoints": names,
        "sigmas": [float(s) for s in sig],
        "op_thresholds": thr.tolist(),
        "frames_evaluated": len(fr),
        "first_frame": fr[0] if fr else None,
        "last_frame": fr[-1] if fr else None,
    }


#: the PDJ threshold a keypoint must meet to count as a hit in :func:`score_reliability`
RELIABILITY_PDJ = 0.05


def score_reliability(
    scores: np.ndarray, pred_kp: np.ndarray, gt_kp: np.ndarray, gt_boxes: np.ndarray
) -> dict[str, Any]:
    """What the keypoint scores say: of the scored keypoints (visible in the ground truth),
    per score bin the share that were PDJ@0.05 hits, and the AUROC of the score as a hit
    detector. A keypoint without a position (lost, or masked by ``pcutoff``) with a score is
    a miss with that score. ``scores`` (N, K), ``pred_kp``/``gt_kp`` (N, K, 2), ``gt_boxes``
    (N, 4)."""
    hit, scored = M.pdj_masks(pred_kp, gt_kp, gt_boxes, RELIABILITY_PDJ)
    s, h = np.asarray(scores, dtype=np.float64)[scored], hit[scored]
    return {
        "pdj": RELIABILITY_PDJ,
        "keypoints": int(np.isfinite(s).sum()),
        "auroc": M.score_auroc(s, h),
        "bins": M.score_bins(s, h),
    }


#: the IoU a box must reach to count as a hit in :func:`box_score_reliability` (OP@0.5)
RELIABILITY_IOU = 0.5


def box_score_reliability(
    scores: np.ndarray, pred_boxes: np.ndarray, gt_boxes: np.ndarray
) -> dict[str, Any]:
    """What the box scores say: of the labelled boxes, per score bin the share whose track
    box overlaps the label by IoU >= 0.5, and the AUROC of the score as a hit detector. A
    frame without a track box is a miss with its score. ``scores`` (N,), boxes (N, 4)."""
    hit = np.nan_to_num(M.iou(pred_boxes, gt_boxes), nan=0.0) >= RELIABILITY_IOU
    s = np.asarray(scores, dtype=np.float64)
    return {
        "iou": RELIABILITY_IOU,
        "boxes": int(np.isfinite(s).sum()),
        "auroc": M.score_auroc(s, hit),
        "bins": M.score_bins(s, hit),
    }


def identity_summary(
    res: Mapping[str, Any], target_ids: Sequence[str], gt_ids: Sequence[str], fps: float | None
) -> dict[str, Any]:
    """:func:`steptrack.analysis.identity.identity_metrics` keyed by track and animal names."""
    keys = (
        "idf1",
        "idp",
        "idr",
        "idtp",
        "idfp",
        "idfn",
        "id_switches",
        "switches_per_hour",
        "hours",
        "iou_threshold",
        "min_longest_run",
    )
    out: dict[str, Any] = {k: res[k] for k in keys}
    out["fps"] = fps
    out["matching"] = {
        gt_ids[g]: (target_ids[t] if t >= 0 else None) for g, t in enumerate(res["id_assignment"])
    }
    out["per_gt"] = {gt_ids[g]: dict(d) for g, d in enumerate(res["per_gt"])}
    out["per_target"] = {target_ids[t]: dict(d) for t, d in enumerate(res["per_target"])}
    return out
