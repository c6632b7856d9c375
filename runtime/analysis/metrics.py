"""Pose and tracking metrics (docs/architecture.md §5), pure NumPy.

Conventions shared by every function here:

* Keypoints are ``(..., K, 2)`` arrays of (x, y) pixels (extra columns such as a score are
  ignored); NaN marks a missing point.
* A ground-truth keypoint is *visible* when both its coordinates are finite. Only visible
  keypoints are scored.
* A visible keypoint whose prediction is missing (NaN) counts as a **miss** for PDJ and OKS
  (it is in the denominator and contributes 0) and is **excluded** from MSE and the pixel
  errors (a distance cannot be computed). :func:`missing_predictions` counts them so that a
  report can show how many there were.
* Boxes are xyxy; a NaN box is "absent" (the target is not labelled, or the track is lost).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from ..geometry import box_iou

#: OKS sigma used for every keypoint when a bundle has none: the mean of the 17 COCO person
#: keypoint sigmas (0.0669; the per-keypoint values range from 0.025 for eyes to 0.107 for
#: hips). With k = 2 * sigma a keypoint ``0.134 * sqrt(box area)`` from the truth scores
#: exp(-1/2) = 0.61.
DEFAULT_OKS_SIGMA: float = 0.067

#: Default IoU thresholds of the overlap-precision (success) curve: 0.01, 0.02, ..., 1.00.
DEFAULT_OP_THRESHOLDS: np.ndarray = np.arange(1, 101) / 100.0


def _xy(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)[..., :2]


def visible(gt: np.ndarray) -> np.ndarray:
    """``(..., K)`` mask of ground-truth keypoints with finite x and y."""
    return np.all(np.isfinite(_xy(gt)), axis=-1)


def keypoint_distances(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Euclidean pixel distance per keypoint, ``(..., K)``; NaN where either point is missing."""
    d = _xy(pred) - _xy(gt)
    return np.sqrt(np.sum(d * d, axis=-1))


def missing_predictions(pred: np.ndarray, gt: np.ndarray) -> int:
    """Number of visible ground-truth keypoints that have no (finite) prediction."""
    return int(np.sum(visible(gt) & ~visible(pred)))


def mse(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean squared pixel distance over visible keypoints that have a prediction.

    Pooled over every leading axis (all frames and targets given). Visible keypoints without
    a prediction are excluded (see the module docstring). NaN when nothing can be scored.
    """
    d = keypoint_distances(pred, gt)
    ok = np.isfinite(d)
    if not np.any(ok):
        return float("nan")
    return float(np.mean(d[ok] ** 2))


def oks(
    pred: np.ndarray,
    gt: np.ndarray,
    area: np.ndarray | float,
    sigmas: np.ndarray | Sequence[float] | float | None = None,
) -> np.ndarray:
    """COCO object keypoint similarity per instance.

    ``OKS = mean_i exp(-d_i^2 / (2 s^2 k_i^2))`` over visible keypoints i, with ``s^2`` the
    ground-truth box area and ``k_i = 2 sigma_i``. A visible keypoint without a prediction
    contributes 0.

    Args:
        pred: ``(..., K, 2)`` predicted keypoints.
        gt: ``(..., K, 2)`` ground-truth keypoints.
        area: box area(s), broadcastable to the leading shape ``(...)``.
        sigmas: ``(K,)`` per-keypoint sigmas, one scalar, or None for
            :data:`DEFAULT_OKS_SIGMA`.

    Returns:
        ``(...)`` OKS values in [0, 1]; NaN for instances with no visible keypoint or a
        non-positive / NaN area.
    """
    gt = _xy(gt)
    K = gt.shape[-2]
    if sigmas is None:
        sigmas = DEFAULT_OKS_SIGMA
    sig = np.broadcast_to(np.asarray(sigmas, dtype=np.float64), (K,))
    k2 = (2.0 * sig) ** 2
    s2 = np.asarray(area, dtype=np.float64)[..., None]
    d2 = keypoint_distances(pred, gt) ** 2
    vis = visible(gt)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.exp(-d2 / (2.0 * s2 * k2))
    e = np.where(np.isfinite(e), e, 0.0)  # missing prediction -> 0
    n = vis.sum(axis=-1)
    total = np.sum(np.where(vis, e, 0.0), axis=-1)
    s2b = np.broadcast_to(s2[..., 0], n.shape)
    good = (n > 0) & np.isfinite(s2b) & (s2b > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(good, total / np.where(n > 0, n, 1), np.nan)
    return out


def box_diagonal(box_xyxy: np.ndarray) -> np.ndarray:
    """Diagonal length of xyxy boxes, ``(...)``."""
    b = np.asarray(box_xyxy, dtype=np.float64)
    return np.hypot(b[..., 2] - b[..., 0], b[..., 3] - b[..., 1])


def pdj_masks(
    pred: np.ndarray, gt: np.ndarray, gt_box_xyxy: np.ndarray, thr: float
) -> tuple[np.ndarray, np.ndarray]:
    """(hit, scored) boolean arrays ``(..., K)`` behind :func:`pdj`: a keypoint is scored
    where it is visible and its ground-truth box has a diagonal; hit where it is also
    predicted within ``thr`` times that diagonal."""
    diag = box_diagonal(gt_box_xyxy)[..., None]
    d = keypoint_distances(pred, gt)
    vis = visible(gt) & np.isfinite(diag) & np.broadcast_to(diag > 0, d.shape)
    with np.errstate(invalid="ignore"):
        hit = vis & np.isfinite(d) & (d <= thr * diag)
    return hit, vis


def pdj_hits(
    pred: np.ndarray, gt: np.ndarray, gt_box_xyxy: np.ndarray, thr: float
) -> tuple[int, int]:
    """(hits, visible) counts behind :func:`pdj`, for pooling across calls."""
    hit, vis = pdj_masks(pred, gt, gt_box_xyxy, thr)
    return int(hit.sum()), int(vis.sum())


#: score bins of :func:`score_bins` (the last one closed: a score of 1.0 is in it)
SCORE_EDGES: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def score_bins(
    scores: np.ndarray, hits: np.ndarray, edges: tuple[float, ...] = SCORE_EDGES
) -> list[dict[str, float | int]]:
    """What a score says: per score bin ``[lo, hi)`` (the last ``[lo, hi]``), how many are in
    it (``count``) and the share of them that were hits (NaN for an empty bin).

    ``scores`` and ``hits`` are aligned arrays (scored keypoints or boxes); NaN scores are
    left out."""
    s = np.asarray(scores, dtype=np.float64).ravel()
    h = np.asarray(hits, dtype=bool).ravel()
    keep = np.isfinite(s)
    s, h = s[keep], h[keep]
    out: list[dict[str, float | int]] = []
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        last = i == len(edges) - 2
        inside = (s >= lo) & ((s <= hi) if last else (s < hi))
        n = int(inside.sum())
        out.append({"lo": lo, "hi": hi, "count": n,
                    "hit_share": float(h[inside].mean()) if n else float("nan")})  # fmt: skip
    return out


def score_auroc(scores: np.ndarray, hits: np.ndarray) -> float:
    """The chance that a hit keypoint scores higher than a missed one (ties count half):
    the area under the ROC curve of the score as a hit detector; NaN without both kinds."""
    s = np.asarray(scores, dtype=np.float64).ravel()
    h = np.asarray(hits, dtype=bool).ravel()
    keep = np.isfinite(s)
    s, h = s[keep], h[keep]
    n_hit, n_miss = int(h.sum()), int((~h).sum())
    if not n_hit or not n_miss:
        return float("nan")
    order = np.argsort(s, kind="mergesort")
    ranks = np.empty(len(s), dtype=np.float64)
    sorted_s = s[order]
    # average ranks of tied scores (1-based)
    _, first, counts = np.unique(sorted_s, return_index=True, return_counts=True)
    avg = first + (counts + 1) / 2.0
    ranks[order] = np.repeat(avg, counts)
    u = ranks[h].sum() - n_hit * (n_hit + 1) / 2.0
    return float(u / (n_hit * n_miss))


def pdj(pred: np.ndarray, gt: np.ndarray, gt_box_xyxy: np.ndarray, thr: float) -> float:
    """Percentage of detected joints: the fraction of visible keypoints within ``thr`` times
    the diagonal of the ground-truth box (distance <= threshold).

    Pooled over every leading axis; ``gt_box_xyxy`` is ``(..., 4)`` matching the leading axes
    of ``gt``. A visible keypoint without a prediction is a miss. NaN when none is visible.
    """
    hits, n = pdj_hits(pred, gt, gt_box_xyxy, thr)
    return hits / n if n else float("nan")


def iou(pred_xyxy: np.ndarray, gt_xyxy: np.ndarray) -> np.ndarray:
    """Box IoU (:func:`steptrack.geometry.box_iou`): 0 where either box is NaN or empty."""
    return box_iou(pred_xyxy, gt_xyxy)


def op_curve(
    ious: np.ndarray, thresholds: np.ndarray | Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Overlap precision: the fraction of frames with IoU strictly above each threshold.

    Args:
        ious: per-frame IoUs (any shape; NaN entries are dropped, so mark frames that are
            not evaluated with NaN and lost frames with 0).
        thresholds: IoU thresholds; default :data:`DEFAULT_OP_THRESHOLDS` (0.01 ... 1.00).

    Returns:
        ``(thresholds, op)``; op is all-NaN when no IoU is given.
    """
    t = np.asarray(DEFAULT_OP_THRESHOLDS if thresholds is None else thresholds, dtype=np.float64)
    v = np.asarray(ious, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return t, np.full(t.shape, np.nan)
    return t, np.mean(v[None, :] > t[:, None], axis=1)


def auc(op: np.ndarray) -> float:
    """Area under an OP curve sampled on evenly spaced thresholds: the mean OP value.

    This is the OTB/LaSOT "success AUC". On the default grid (0.01 ... 1.00) it is the
    Riemann sum of OP_T over T in (0, 1], which is close to the mean IoU.
    """
    v = np.asarray(op, dtype=np.float64)
    return float(np.mean(v)) if v.size and np.all(np.isfinite(v)) else float("nan")


def identity_swaps(
    pred_boxes: np.ndarray, gt_boxes: np.ndarray, assignment: Sequence[int]
) -> np.ndarray:
    """Frames where a track overlaps another ground-truth target more than its own.

    The test uses IoU: frame f is a swap for track t when some other ground-truth target g
    has ``IoU(pred[f, t], gt[f, g]) > IoU(pred[f, t], gt[f, assignment[t]])`` (strictly, so
    ties, including 0 vs 0, are not swaps). Frames where the track's box or its own
    ground-truth box is NaN are not swaps (lost / unlabelled frames are reported
    separately); an unassigned track (``assignment[t] < 0``) has no swaps.

    Args:
        pred_boxes: ``(F, T, 4)`` xyxy track boxes.
        gt_boxes: ``(F, G, 4)`` xyxy ground-truth boxes.
        assignment: length-T ground-truth index per track, -1 for none.

    Returns:
        ``(F, T)`` boolean swap mask.
    """
    p = np.asarray(pred_boxes, dtype=np.float64)
    g = np.asarray(gt_boxes, dtype=np.float64)
    F, T = p.shape[:2]
    G = g.shape[1]
    ious = box_iou(p[:, :, None, :], g[:, None, :, :])  # (F, T, G)
    out = np.zeros((F, T), dtype=bool)
    for t in range(T):
        a = int(assignment[t])
        if a < 0 or G < 2:
            continue
        own = ious[:, t, a]
        others = np.delete(ious[:, t, :], a, axis=1).max(axis=1)
        valid = np.all(np.isfinite(p[:, t]), axis=-1) & np.all(np.isfinite(g[:, a]), axis=-1)
        out[:, t] = valid & (others > own)
    return out


def per_keypoint_errors(pred: np.ndarray, gt: np.ndarray) -> dict[str, np.ndarray]:
    """Pixel error per keypoint over every leading axis.

    Returns:
        dict with ``mean``, ``median``, ``rmse`` (``(K,)`` px, NaN where nothing was
        scored), ``count`` (scored points) and ``missing`` (visible points without a
        prediction).
    """
    d = keypoint_distances(pred, gt)
    K = d.shape[-1]
    d = d.reshape(-1, K)
    ok = np.isfinite(d)
    mean = np.full(K, np.nan)
    median = np.full(K, np.nan)
    rmse = np.full(K, np.nan)
    for k in range(K):
        if ok[:, k].any():
            v = d[ok[:, k], k]
            mean[k] = float(np.mean(v))
            median[k] = float(np.median(v))
            rmse[k] = float(np.sqrt(np.mean(v * v)))
    miss = (visible(gt) & ~visible(pred)).reshape(-1, K).sum(axis=0)
    return {"mean": mean, "median": median, "rmse": rmse, "count": ok.sum(axis=0), "missing": miss}


def per_keypoint_pdj(
    pred: np.ndarray, gt: np.ndarray, gt_box_xyxy: np.ndarray, thr: float
) -> np.ndarray:
    """:func:`pdj` of each keypoint, ``(K,)`` (NaN where a keypoint is never visible)."""
    K = _xy(gt).shape[-2]
    out = np.full(K, np.nan)
    for k in range(K):
        hits, n = pdj_hits(
            _xy(pred)[..., k : k + 1, :], _xy(gt)[..., k : k + 1, :], gt_box_xyxy, thr
        )
        if n:
            out[k] = hits / n
    return out


def assign_targets(iou_matrix: np.ndarray) -> list[int]:
    """Maximum-total-IoU assignment of tracks (rows) to ground-truth targets (columns).

    Exhaustive search over assignments (fine for the handful of animals in a video); above 8
    tracks or targets it falls back to greedy matching by descending IoU. Rows left without a
    column (more tracks than targets, or zero overlap) get -1.

    Args:
        iou_matrix: ``(T, G)`` IoUs (NaN treated as 0).

    Returns:
        length-T list of ground-truth indices (-1 for unmatched).
    """
    m = np.nan_to_num(np.asarray(iou_matrix, dtype=np.float64), nan=0.0)
    T, G = m.shape
    result = [-1] * T
    if T == 0 or G == 0:
        return result
    if max(T, G) <= 8:
        best: list[int] | None = None
        best_score = -1.0
        if T <= G:
            for cols in itertools.permutations(range(G), T):
                s = float(sum(m[r, c] for r, c in enumerate(cols)))
                if s > best_score + 1e-12:
                    best, best_score = list(cols), s
            assert best is not None  # IoUs are >= 0, so the first permutation beats -1
            pairs = list(enumerate(best))
        else:
            for rows in itertools.permutations(range(T), G):
                s = float(sum(m[r, c] for c, r in enumerate(rows)))
                if s > best_score + 1e-12:
                    best, best_score = list(rows), s
            assert best is not None  # IoUs are >= 0, so the first permutation beats -1
            pairs = [(r, c) for c, r in enumerate(best)]
    else:
        pairs = []
        used_r, used_c = set(), set()
        for idx in np.argsort(-m, axis=None, kind="stable"):
            r, c = divmod(int(idx), G)
            if r not in used_r and c not in used_c:
                pairs.append((r, c))
                used_r.add(r)
                used_c.add(c)
    for r, c in pairs:
        if m[r, c] > 0:
            result[r] = c
    return result
