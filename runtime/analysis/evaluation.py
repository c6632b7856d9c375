"""A tracks CSV scored against ground-truth labels (docs/architecture.md §5).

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

import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BundleError, InputError, ParameterError
from ..model.spec import ModelSpec
from . import identity as ID
from . import metrics as M
from .ground_truth import ground_truth_arrays

log = logging.getLogger(__name__)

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
) -> dict[str, Any]:
    """Score tracks against ground truth, all arrays aligned on the evaluated frames.

    Args:
        pred_boxes: ``(F, T, 4)`` xyxy track boxes, NaN where the tracker gave none.
        pred_keypoints: ``(F, T, K, 2|3)`` predicted keypoints (a score column is ignored).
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
    pk = np.asarray(pred_keypoints, dtype=np.float64)[..., :2]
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


def video_fps(paths: Sequence[str | os.PathLike]) -> float | None:
    """Frame rate from the header of the first of ``paths`` that is a readable video."""
    import cv2

    for p in paths:
        if not Path(p).is_file():
            continue
        cap = cv2.VideoCapture(str(p))
        try:
            fps = float(cap.get(cv2.CAP_PROP_FPS)) if cap.isOpened() else 0.0
        finally:
            cap.release()
        if np.isfinite(fps) and fps > 0:
            return fps
    return None


def load_spec(model: str) -> ModelSpec:
    """The manifest of a shipped model name or bundle folder (for sigmas and box rule)."""
    from ..model import bundle as bundles

    try:
        return bundles.load(model).spec
    except BundleError:
        p = Path(model) / "model.json"
        if p.is_file():
            return ModelSpec.load(p)
        raise


def check_sources(
    tracks_path: str | os.PathLike, pose: Any, source: str | None
) -> tuple[dict[str, int] | None, str | None]:
    """Check that a tracks CSV and the labels come from the same video or images.

    With the run's frame record (:mod:`steptrack.io.frame_record`): image labels are
    matched to rows by file name, and tracks of other files than the labelled ones are
    refused; a tracked video must be the labelled one (a video of that name among the
    labels is picked when ``source`` is not given). Without a record, image labels are
    matched by folder position, with a warning.

    Returns:
        ``(image file name -> frame, source)`` for :func:`ground_truth_arrays`.

    Raises:
        InputError: the tracks and labels come from different sources.
    """
    from ..io.frame_record import read_frame_record
    from ..io.images import is_image

    rec = read_frame_record(tracks_path)
    images = [Path(lf.source) for lf in pose.frames if is_image(lf.source)]
    videos = sorted({Path(lf.source) for lf in pose.frames if not is_image(lf.source)})
    if rec is None:
        if images:
            log.warning(
                "%s has no frame record: CSV frames are matched to labelled images by their "
                "position in the labels' folder; if another folder was tracked the numbers "
                "are wrong (`steptrack eval LABELS --model BUNDLE` runs the model itself)",
                tracks_path,
            )
        return None, source
    if rec.kind == "images":
        if not images:
            raise InputError(
                f"{tracks_path} tracked the images of {rec.video}, but the labels "
                "are on video frames"
            )
        frames = rec.frame_of()
        hit = sum(p.name in frames for p in images)
        if not hit:
            raise InputError(
                f"tracks and labels come from different sources: none of the {len(images)} "
                f"labelled images is among the {len(frames)} files tracked from {rec.video}"
            )
        if hit < len(images):
            log.warning("%d of %d labelled images were not tracked", len(images) - hit, len(images))
        return frames, source
    if not videos:
        raise InputError(
            f"{tracks_path} tracked the video {rec.video}, but the labels are on images"
        )
    name = Path(rec.video).name
    same = [v for v in videos if v.name == name]
    if not same:
        raise InputError(
            f"tracks and labels come from different sources: {tracks_path} tracked {name}, the "
            f"labels are on {', '.join(v.name for v in videos[:3])}"
        )
    if source is None and len(videos) > 1:
        source = str(same[0])
    return None, source


def evaluate_files(
    tracks_path: str | os.PathLike,
    gt_path: str | os.PathLike,
    *,
    targets: Mapping[str, str] | None = None,
    model: str | None = None,
    frames: tuple[int | None, int | None] = (None, None),
    source: str | None = None,
    fps: float | None = None,
) -> dict[str, Any]:
    """Read a tracks CSV and ground truth and score them (what ``steptrack eval`` runs).

    Args:
        tracks_path: tidy tracks CSV.
        gt_path: labels for :func:`steptrack.labels.readers.read_labels`.
        targets: track id -> ground-truth track name; default automatic matching.
        model: bundle name or folder for OKS sigmas and the box rule.
        frames: ``(A, B)`` evaluate frames A <= f < B (None = open).
        source: text selecting one labelled video / folder.
        fps: frame rate for switches per hour; default the tracked video's (from its frame
            record) or the labelled video's header; none for image folders.

    Returns:
        the :func:`evaluate_arrays` dict plus ``tracks``, ``ground_truth`` and ``model``.

    Raises:
        ParameterError: ``targets`` names a missing track, ``frames`` leaves no labelled
            frame, ``source`` matches nothing, ``fps`` is not > 0.
        InputError: unreadable files, no rows, no keypoint names in common.
    """
    from ..io.frame_record import read_frame_record
    from ..io.images import is_image
    from ..io.tracks_read import read_tracks
    from ..labels.readers import read_labels

    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ParameterError("fps", f"{{name}} must be > 0, got {fps}")
    tr = read_tracks(tracks_path)
    if len(tr.frames) == 0 or not tr.target_ids:
        raise InputError(f"{tracks_path}: the tracks CSV has no rows")
    spec = load_spec(model) if model else None
    pose = read_labels(gt_path)
    image_frames, source = check_sources(tracks_path, pose, source)
    gframes, gids, gboxes, gkps = ground_truth_arrays(
        pose, source, spec.box_rule if spec else None, image_frames
    )
    if fps is None:
        rec = read_frame_record(tracks_path)
        videos = [rec.video] if rec is not None and rec.kind == "video" else []
        videos += sorted(
            {
                lf.source
                for lf in pose.frames
                if not is_image(lf.source) and (source is None or source in str(lf.source))
            }
        )
        fps = video_fps(videos)
    # keypoints by name
    common = [n for n in pose.keypoint_names if n in tr.keypoint_names]
    if not common:
        raise InputError(
            f"no keypoint names in common: tracks have {list(tr.keypoint_names)[:6]}, "
            f"ground truth has {list(pose.keypoint_names)[:6]}"
        )
    dropped = [n for n in pose.keypoint_names if n not in common]
    if dropped:
        log.warning("keypoints not in the tracks CSV, not scored: %s", ", ".join(dropped))
    gi = [pose.keypoint_names.index(n) for n in common]
    ti = [tr.keypoint_names.index(n) for n in common]
    sigmas = np.full(len(common), M.DEFAULT_OKS_SIGMA)
    if spec is not None and spec.oks_sigmas:
        for j, n in enumerate(common):
            if n in spec.keypoints:
                sigmas[j] = spec.oks_sigmas[spec.keypoints.index(n)]
    # frames: labelled, inside the tracked span and inside ``frames``
    lo, hi = int(tr.frames[0]), int(tr.frames[-1])
    a, b = frames
    sel = (gframes >= lo) & (gframes <= hi)
    if a is not None:
        sel &= gframes >= a
    if b is not None:
        sel &= gframes < b
    if not np.any(sel):
        if a is None and b is None:
            raise InputError(f"no labelled frame inside the tracked frames {lo}..{hi}")
        raise ParameterError(
            "frames", f"no labelled frame inside the tracked frames {lo}..{hi} and {{name}} {a}:{b}"
        )
    ef = gframes[sel]
    pos = {int(f): i for i, f in enumerate(tr.frames)}
    F, T = len(ef), len(tr.target_ids)
    K = len(common)
    pb = np.full((F, T, 4), np.nan)
    pk = np.full((F, T, K, 2), np.nan)
    lost = np.zeros((F, T), bool)
    absent = 0
    for i, f in enumerate(ef):
        row = pos.get(int(f))
        if row is None:
            absent += 1
            continue
        pb[i] = tr.boxes[row]
        pk[i] = tr.keypoints[row][:, ti, :2]
        lost[i] = tr.lost[row]
    if absent:
        log.warning("%d labelled frames have no row in the tracks CSV: scored as lost", absent)
    assignment = None
    if targets:
        assignment = []
        for t in tr.target_ids:
            g = targets.get(t)
            if g is not None and g not in gids:
                raise ParameterError(
                    "targets", f"{{name}}: no ground-truth track {g!r} (have {', '.join(gids)})"
                )
            assignment.append(gids.index(g) if g is not None else -1)
        unknown = [t for t in targets if t not in tr.target_ids]
        if unknown:
            raise ParameterError(
                "targets",
                f"{{name}}: no track {unknown[0]!r} in the CSV (have {', '.join(tr.target_ids)})",
            )
    res = evaluate_arrays(
        pb,
        pk,
        gboxes[sel],
        gkps[sel][:, :, gi],
        assignment=assignment,
        lost=lost,
        sigmas=sigmas,
        keypoint_names=common,
        target_ids=tr.target_ids,
        gt_ids=gids,
        frames=ef,
        fps=fps,
    )
    if assignment is None:
        log.info("matched tracks to ground truth: %s", res["matching"])
    res["tracks"] = str(tracks_path)
    res["ground_truth"] = str(gt_path)
    res["model"] = model
    res["frames_without_rows"] = absent
    return res
