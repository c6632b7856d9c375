"""Identity metrics of multi-target tracks: IDF1, identity switches, longest right-animal run.

Inputs are arrays aligned on the evaluated frames: predicted boxes ``(F, T, 4)`` xyxy with
``lost`` flags ``(F, T)``, and ground-truth boxes ``(F, G, 4)`` xyxy, NaN where an animal is
not labelled. A prediction exists where its box is finite and it is not lost (lost targets
count as no prediction). A prediction and a ground-truth animal *match* on a frame when the
IoU of their boxes is at least :data:`MATCH_IOU` (0.5). Keypoint-only ground truth is
matched through its keypoint box (:mod:`steptrack.analysis.ground_truth` makes one).

* IDF1 (Ristani et al. 2016): each ground-truth animal gets at most one predicted target
  for the whole clip, chosen to maximise the frames they match (IDTP); IDFN = labelled
  ground truth - IDTP, IDFP = predictions - IDTP; IDF1 = 2 IDTP / (2 IDTP + IDFP + IDFN).
* identity switches (CLEAR MOT, Bernardin & Stiefelhagen 2008): each frame pairs animals
  and predictions one to one (a pair from earlier frames is kept while it still matches,
  the rest by minimum total 1 - IoU); a switch is a ground-truth animal paired with another
  target than the last one it was paired with.
* longest run: per target, the longest stretch of the frames where its IDF1 animal is
  labelled on which it matches that animal.

The same definitions as py-motmetrics (``motmetrics`` 1.4, checked in
tests/test_identity_metrics.py); everything is pure numpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..geometry import box_iou

#: Minimum box IoU for a prediction to match a ground-truth animal on a frame.
MATCH_IOU: float = 0.5
_INFEASIBLE = 1e9  # cost of a pair that may not be matched


def linear_assignment(cost: np.ndarray) -> list[tuple[int, int]]:
    """Minimum-total-cost one-to-one (row, column) pairs of a rectangular cost matrix."""
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"cost must be 2-D, got shape {c.shape}")
    if c.size == 0:
        return []
    if not np.all(np.isfinite(c)):
        raise ValueError("cost must be finite")
    flip = c.shape[0] > c.shape[1]
    if flip:
        c = c.T
    n, m = c.shape
    # shortest augmenting paths with potentials (Kuhn-Munkres, O(n^2 m)); 1-based columns
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    p = np.zeros(m + 1, dtype=np.int64)  # row (1-based) holding each column, 0 = free
    way = np.zeros(m + 1, dtype=np.int64)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = p[j0]
            free = ~used[1:]
            cur = c[i0 - 1] - u[i0] - v[1:]
            better = free & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            cand = np.where(free, minv[1:], np.inf)
            j1 = int(np.argmin(cand)) + 1
            delta = cand[j1 - 1]
            u[p[used]] += delta
            v[used] -= delta
            minv[1:][free] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = int(way[j0])
            p[j0] = p[j1]
            j0 = j1
    pairs = [(int(p[j]) - 1, j - 1) for j in range(1, m + 1) if p[j]]
    if flip:
        pairs = [(b, a) for a, b in pairs]
    return sorted(pairs)


def _check(
    pred_boxes: np.ndarray, gt_boxes: np.ndarray, lost: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pb = np.asarray(pred_boxes, dtype=np.float64)
    gb = np.asarray(gt_boxes, dtype=np.float64)
    if pb.ndim != 3 or gb.ndim != 3 or pb.shape[2] != 4 or gb.shape[2] != 4:
        raise ValueError(f"boxes must be (F, N, 4): pred {pb.shape}, gt {gb.shape}")
    if pb.shape[0] != gb.shape[0]:
        raise ValueError(f"pred has {pb.shape[0]} frames, gt has {gb.shape[0]}")
    lo = np.zeros(pb.shape[:2], bool) if lost is None else np.asarray(lost, dtype=bool)
    if lo.shape != pb.shape[:2]:
        raise ValueError(f"lost has shape {lo.shape}, pred boxes {pb.shape}")
    return pb, gb, lo


def present(
    pred_boxes: np.ndarray, gt_boxes: np.ndarray, lost: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(F, T)`` predictions that exist (finite box, not lost) and ``(F, G)`` labelled animals."""
    pb, gb, lo = _check(pred_boxes, gt_boxes, lost)
    return np.all(np.isfinite(pb), axis=-1) & ~lo, np.all(np.isfinite(gb), axis=-1)


def pair_ious(
    pred_boxes: np.ndarray, gt_boxes: np.ndarray, lost: np.ndarray | None = None
) -> np.ndarray:
    """``(F, G, T)`` IoU of every animal with every prediction; NaN where either is absent."""
    pb, gb, lo = _check(pred_boxes, gt_boxes, lost)
    hp, hg = present(pb, gb, lo)
    iou = box_iou(gb[:, :, None, :], pb[:, None, :, :])
    return np.where(hg[:, :, None] & hp[:, None, :], iou, np.nan)


def match_mask(ious: np.ndarray, threshold: float = MATCH_IOU) -> np.ndarray:
    """``(F, G, T)`` pairs that match: IoU >= ``threshold`` (NaN never matches)."""
    a = np.asarray(ious, dtype=np.float64)
    return np.nan_to_num(a, nan=-1.0) >= threshold


def id_assignment(matches: np.ndarray) -> list[int]:
    """The IDF1 pairing: target per animal (-1: none) maximising the frames they match."""
    m = np.asarray(matches, dtype=bool)
    counts = m.sum(axis=0).astype(np.float64)  # (G, T)
    G = counts.shape[0]
    out = [-1] * G
    for g, t in linear_assignment(-counts):
        if counts[g, t] > 0:
            out[g] = t
    return out


def clear_matches(ious: np.ndarray, threshold: float = MATCH_IOU) -> np.ndarray:
    """``(F, G)`` target paired with each animal per frame under CLEAR MOT (-1: none)."""
    a = np.asarray(ious, dtype=np.float64)
    F, G, T = a.shape
    ok = match_mask(a, threshold)
    out = np.full((F, G), -1, dtype=np.int64)
    last = [-1] * G  # animal -> last paired target
    for f in np.flatnonzero(ok.any(axis=(1, 2))):  # frames without any match pair nothing
        okf = ok[f].tolist()
        row = [-1] * G
        taken = [False] * T
        for g in range(G):  # keep earlier pairs that still match
            t = last[g]
            if t >= 0 and not taken[t] and okf[g][t]:
                row[g], taken[t] = t, True
        gs = [
            g for g in range(G) if row[g] < 0 and any(okf[g][t] and not taken[t] for t in range(T))
        ]
        if gs:
            ts = [t for t in range(T) if not taken[t]]
            sub = ok[f][np.ix_(gs, ts)]
            cost = np.where(sub, 1.0 - a[f][np.ix_(gs, ts)], _INFEASIBLE)
            for i, j in linear_assignment(cost):
                if sub[i, j]:
                    row[gs[i]] = ts[j]
        for g in range(G):
            if row[g] >= 0:
                last[g] = row[g]
        out[f] = row
    return out


def id_switches(paired: np.ndarray) -> np.ndarray:
    """``(G,)`` switches per animal: frames paired with another target than the last one."""
    p = np.asarray(paired, dtype=np.int64)
    out = np.zeros(p.shape[1], dtype=np.int64)
    for g in range(p.shape[1]):
        seq = p[:, g][p[:, g] >= 0]
        out[g] = int(np.sum(seq[1:] != seq[:-1]))
    return out


def longest_runs(matches: np.ndarray, labelled: np.ndarray, assignment: Sequence[int]) -> list[int]:
    """Per target: longest run of matching its IDF1 animal, over frames where it is labelled."""
    m = np.asarray(matches, dtype=bool)
    lab = np.asarray(labelled, dtype=bool)
    runs = [0] * m.shape[2]
    for g, t in enumerate(assignment):
        if t < 0:
            continue
        best = cur = 0
        for hit in m[lab[:, g], g, t]:
            cur = cur + 1 if hit else 0
            best = max(best, cur)
        runs[t] = best
    return runs


def _ratio(a: float, b: float) -> float:
    return float(a / b) if b > 0 else float("nan")


def identity_metrics(
    pred_boxes: np.ndarray,
    gt_boxes: np.ndarray,
    lost: np.ndarray | None = None,
    *,
    fps: float | None = None,
    frames: Sequence[int] | np.ndarray | None = None,
    threshold: float = MATCH_IOU,
) -> dict[str, Any]:
    """IDF1, identity switches (total, per hour) and longest runs of tracks against ground truth.

    Args:
        pred_boxes: ``(F, T, 4)`` xyxy predicted boxes, NaN where none.
        gt_boxes: ``(F, G, 4)`` xyxy ground-truth boxes, NaN where not labelled.
        lost: ``(F, T)`` lost flags (a lost target is no prediction).
        fps: video frame rate, for switches per hour (NaN without it).
        frames: F video frame numbers of the rows (their span is the clip length);
            default 0..F-1.
        threshold: minimum IoU of a match.

    Returns:
        ``{"idf1", "idp", "idr", "idtp", "idfp", "idfn", "id_switches", "switches_per_hour",
        "hours", "id_assignment" (animal index -> target index or -1), "per_gt": [{"idtp",
        "frames", "idf1", "switches"}], "per_target": [{"predictions", "longest_run"}],
        "min_longest_run"}``; ratios with nothing to count are NaN.
    """
    pb, gb, lo = _check(pred_boxes, gt_boxes, lost)
    if not 0.0 < threshold <= 1.0:
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps}")
    F, T = pb.shape[:2]
    fr = np.arange(F) if frames is None else np.asarray(frames, dtype=np.int64)
    if fr.shape != (F,):
        raise ValueError(f"frames has {fr.size} entries for {F} rows")
    hp, hg = present(pb, gb, lo)
    ious = pair_ious(pb, gb, lo)
    ok = match_mask(ious, threshold)
    assign = id_assignment(ok)
    n_gt, n_pred = hg.sum(axis=0), hp.sum(axis=0)
    idtp_g = [int(ok[:, g, t].sum()) if t >= 0 else 0 for g, t in enumerate(assign)]
    idtp = sum(idtp_g)
    idfn, idfp = int(n_gt.sum()) - idtp, int(n_pred.sum()) - idtp
    switches = id_switches(clear_matches(ious, threshold))
    total = int(switches.sum())
    hours = float((fr.max() - fr.min() + 1) / fps / 3600.0) if fps and F else float("nan")
    runs = longest_runs(ok, hg, assign)
    held = [runs[t] for t in assign if t >= 0]
    per_gt = [
        {
            "idtp": idtp_g[g],
            "frames": int(n_gt[g]),
            "idf1": _ratio(2 * idtp_g[g], n_gt[g] + (n_pred[t] if t >= 0 else 0)),
            "switches": int(switches[g]),
        }
        for g, t in enumerate(assign)
    ]
    return {
        "idf1": _ratio(2 * idtp, 2 * idtp + idfp + idfn),
        "idp": _ratio(idtp, idtp + idfp),
        "idr": _ratio(idtp, idtp + idfn),
        "idtp": idtp,
        "idfp": idfp,
        "idfn": idfn,
        "id_switches": total,
        "switches_per_hour": _ratio(total, hours) if np.isfinite(hours) else float("nan"),
        "hours": hours,
        "iou_threshold": float(threshold),
        "id_assignment": assign,
        "per_gt": per_gt,
        "per_target": [{"predictions": int(n_pred[t]), "longest_run": runs[t]} for t in range(T)],
        "min_longest_run": min(held) if held else 0,
    }
