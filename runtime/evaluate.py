"""``steptrack eval``: score a tracks CSV against ground-truth labels (design.md section 7).

Ground truth is anything :func:`steptrack.io.labels.read_labels` reads (SLEAP .slp,
DeepLabCut project / CSV / H5, COCO JSON). Frame numbers of the tracks CSV are matched to
labelled frames like this:

* a label on a video: the CSV frame is the video frame index;
* a label on an image: the CSV frame is the image's position (0-based) in its folder, in
  the natural sort order that ``steptrack track`` uses to read a folder of images.

Evaluated frames are the labelled frames between the first and the last frame of the
tracks CSV (and inside ``--frames``). A labelled frame without a CSV row scores like a
lost frame (IoU 0, keypoints missed). Predicted targets are paired with ground-truth tracks
by ``--targets`` or automatically by the largest total box IoU at the start of the
evaluation (:func:`auto_assignment`). Ground-truth boxes are the labels' boxes where present, else the
keypoint boxes of the model's box rule (10% of the extent per side, at least 8 px).

Metric definitions and the handling of missing keypoints are in :mod:`steptrack.metrics`;
the whole run reports per target and overall (pooled over targets) values.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import metrics as M
from .errors import BundleError, InputError
from .geometry import box_from_keypoints
from .io.atomic import write_text
from .spec import BoxRule, ModelSpec

log = logging.getLogger(__name__)

PDJ_THRESHOLDS: tuple[float, ...] = (0.05, 0.08)
OP_REPORTED: tuple[float, ...] = (0.5, 0.75)


# --------------------------------------------------------------------------- core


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
    out["per_keypoint"] = {
        name: {
            "mean_px": float(pk["mean"][k]),
            "median_px": float(pk["median"][k]),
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
    (:func:`steptrack.metrics.assign_targets`). Pairs without any overlap stay unpaired.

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
        sigmas: ``(K,)`` OKS sigmas; default :data:`steptrack.metrics.DEFAULT_OKS_SIGMA`.
        keypoint_names: K names for the per-keypoint table.
        target_ids: T track names; gt_ids: G ground-truth names; frames: F frame numbers.

    Returns:
        ``{"targets": [per-pair dict], "overall": dict, "matching": {track: gt},
        "keypoints": [...], "sigmas": [...], "op_thresholds": [...], ...}``; each metric
        dict has frames, mse, oks, pdj@0.05, pdj@0.08, mean_iou, op_auc, op@0.50, op@0.75,
        swap_frames, lost_frames, no_box_frames, visible/missing keypoints, per_keypoint,
        op_curve. Values with nothing to score are NaN.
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
    overall = {"target": "all", "gt": "all", **_pair_metrics(*cat, sig, names)}
    thr = M.DEFAULT_OP_THRESHOLDS
    for d in [*per, overall]:
        d["op_curve"] = d.pop("_op_curve").tolist()
        d.pop("_ious")
    fr = [int(f) for f in frames] if frames is not None else list(range(F))
    return {
        "targets": per,
        "overall": overall,
        "matching": {tids[t]: (gids[g] if g >= 0 else None) for t, g in enumerate(assignment)},
        "unmatched_gt": [gids[g] for g in range(G) if g not in assignment],
        "keypoints": names,
        "sigmas": [float(s) for s in sig],
        "op_thresholds": thr.tolist(),
        "frames_evaluated": len(fr),
        "first_frame": fr[0] if fr else None,
        "last_frame": fr[-1] if fr else None,
    }


# --------------------------------------------------------------------------- ground truth


def _image_position(source: Path, cache: dict[Path, dict[str, int]]) -> int | None:
    from .io.video import list_images

    folder = source.parent
    if folder not in cache:
        try:
            cache[folder] = {p.name: i for i, p in enumerate(list_images(folder))}
        except OSError:
            cache[folder] = {}
    return cache[folder].get(source.name)


def _is_image(path: str) -> bool:
    from .io.video import IMAGE_SUFFIXES

    return Path(path).suffix.lower() in IMAGE_SUFFIXES


def ground_truth_arrays(
    pose: Any, source: str | None = None, box_rule: BoxRule | None = None
) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray]:
    """Ground truth of one video or image folder as arrays.

    Args:
        pose: a :class:`steptrack.io.labels.PoseData`.
        source: pick the video / image folder whose path contains this text (needed when
            the labels cover several).
        box_rule: keypoint-box rule for instances without a box.

    Returns:
        ``(frames (F,), gt_ids (G,), boxes (F, G, 4), keypoints (F, G, K, 2))``, frames
        sorted, NaN where a target is not labelled.

    Raises:
        InputError: no labels, several sequences and no ``source``, untracked instances
            with more than one animal per frame.
    """
    rule = box_rule or BoxRule()

    def seq_of(lf) -> str:
        return str(Path(lf.source).parent) if _is_image(lf.source) else lf.source

    seqs: dict[str, list] = {}
    for lf in pose.frames:
        seqs.setdefault(seq_of(lf), []).append(lf)
    if source is not None:
        seqs = {k: v for k, v in seqs.items() if source in k}
        if not seqs:
            raise InputError(f"no labelled video or image folder matches --source {source!r}")
    if not seqs:
        raise InputError("the ground truth has no labelled frames")
    if len(seqs) > 1:
        names = ", ".join(sorted(Path(s).name for s in seqs)[:5])
        raise InputError(
            f"the ground truth covers {len(seqs)} videos/folders ({names}...): "
            "pick one with --source"
        )
    ((seq, lfs),) = seqs.items()
    cache: dict[Path, dict[str, int]] = {}
    by_frame: dict[int, Any] = {}
    unplaced = []
    for lf in lfs:
        if _is_image(lf.source):
            pos = _image_position(Path(lf.source), cache)
            if pos is None:
                unplaced.append(lf)
                continue
        else:
            pos = int(lf.frame_index)
        if pos in by_frame:
            by_frame[pos] = type(lf)(
                lf.source, lf.frame_index, by_frame[pos].instances + lf.instances
            )
        else:
            by_frame[pos] = lf
    if unplaced:  # images not found on disk: fall back to their order among the labels
        from .io.video import _natural_key

        if by_frame:
            raise InputError(f"{len(unplaced)} labelled images of {seq} are not on disk")
        log.warning("images of %s not found: numbering labelled images in name order", seq)
        for i, lf in enumerate(sorted(unplaced, key=lambda f: _natural_key(Path(f.source).name))):
            by_frame[i] = lf
    frames = np.array(sorted(by_frame), dtype=np.int64)
    tracked = any(inst.track is not None for f in frames for inst in by_frame[int(f)].instances)
    if tracked:
        gids: list[str] = []
        for f in frames:
            for inst in by_frame[int(f)].instances:
                if inst.track is not None and inst.track not in gids:
                    gids.append(inst.track)
    else:
        most = max(len(by_frame[int(f)].instances) for f in frames)
        if most > 1:
            raise InputError(
                f"the ground truth has up to {most} untracked animals per frame: "
                "eval needs labels with track identities"
            )
        gids = ["animal"]
    K = len(pose.keypoint_names)
    boxes = np.full((len(frames), len(gids), 4), np.nan)
    kps = np.full((len(frames), len(gids), K, 2), np.nan)
    gpos = {g: i for i, g in enumerate(gids)}
    for i, f in enumerate(frames):
        for inst in by_frame[int(f)].instances:
            g = gpos.get(inst.track, 0) if tracked else 0
            if tracked and inst.track is None:
                continue
            kp = np.asarray(inst.keypoints, dtype=np.float64)[:, :2]
            if inst.box_xyxy is not None:
                box = np.asarray(inst.box_xyxy, dtype=np.float64)
            else:
                box = box_from_keypoints(kp, rule.pad_frac, rule.min_pad_px)
            if not np.all(np.isfinite(box)):
                continue
            boxes[i, g] = box
            kps[i, g] = kp
    return frames, gids, boxes, kps


# --------------------------------------------------------------------------- files


def parse_targets(text: str) -> dict[str, str]:
    """``track_0=fly0,track_1=fly1`` -> ``{"track_0": "fly0", ...}``."""
    out: dict[str, str] = {}
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise InputError(f"--targets: expected TRACK=GT pairs, got {part!r}")
        a, b = (s.strip() for s in part.split("=", 1))
        if not a or not b:
            raise InputError(f"--targets: expected TRACK=GT pairs, got {part!r}")
        out[a] = b
    return out


def parse_frames(text: str | None) -> tuple[int | None, int | None]:
    """``A:B`` (either side optional) -> (A, B): frames A <= f < B."""
    if not text:
        return None, None
    if ":" not in text:
        raise InputError(f"--frames: expected A:B, got {text!r}")
    a, b = text.split(":", 1)
    try:
        return (int(a) if a.strip() else None, int(b) if b.strip() else None)
    except ValueError:
        raise InputError(f"--frames: expected integers A:B, got {text!r}") from None


def load_spec(model: str) -> ModelSpec:
    """The manifest of a shipped model name or bundle folder (for sigmas and box rule)."""
    from . import bundle as bundles

    try:
        return bundles.load(model).spec
    except BundleError:
        p = Path(model) / "model.json"
        if p.is_file():
            return ModelSpec.load(p)
        raise


def evaluate_files(
    tracks_path: str | os.PathLike,
    gt_path: str | os.PathLike,
    *,
    targets: Mapping[str, str] | None = None,
    model: str | None = None,
    frames: tuple[int | None, int | None] = (None, None),
    source: str | None = None,
) -> dict[str, Any]:
    """Read a tracks CSV and ground truth and score them (what ``steptrack eval`` runs).

    Args:
        tracks_path: tidy tracks CSV.
        gt_path: labels for :func:`steptrack.io.labels.read_labels`.
        targets: track id -> ground-truth track name; default automatic matching.
        model: bundle name or folder for OKS sigmas and the box rule.
        frames: ``(A, B)`` evaluate frames A <= f < B (None = open).
        source: text selecting one labelled video / folder.

    Returns:
        the :func:`evaluate_arrays` dict plus ``tracks``, ``ground_truth`` and ``model``.
    """
    from .io.labels import read_labels
    from .io.tracks import read_tracks

    tr = read_tracks(tracks_path)
    if len(tr.frames) == 0 or not tr.target_ids:
        raise InputError(f"{tracks_path}: the tracks CSV has no rows")
    spec = load_spec(model) if model else None
    pose = read_labels(gt_path)
    gframes, gids, gboxes, gkps = ground_truth_arrays(pose, source, spec.box_rule if spec else None)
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
    # frames: labelled, inside the tracked span and --frames
    lo, hi = int(tr.frames[0]), int(tr.frames[-1])
    a, b = frames
    sel = (gframes >= lo) & (gframes <= hi)
    if a is not None:
        sel &= gframes >= a
    if b is not None:
        sel &= gframes < b
    if not np.any(sel):
        raise InputError(
            f"no labelled frame inside the tracked frames {lo}..{hi}"
            + (f" and --frames {a}:{b}" if a is not None or b is not None else "")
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
        j = pos.get(int(f))
        if j is None:
            absent += 1
            continue
        pb[i] = tr.boxes[j]
        pk[i] = tr.keypoints[j][:, ti, :2]
        lost[i] = tr.lost[j]
    if absent:
        log.warning("%d labelled frames have no row in the tracks CSV: scored as lost", absent)
    assignment = None
    if targets:
        assignment = []
        for t in tr.target_ids:
            g = targets.get(t)
            if g is not None and g not in gids:
                raise InputError(f"--targets: no ground-truth track {g!r} (have {', '.join(gids)})")
            assignment.append(gids.index(g) if g is not None else -1)
        unknown = [t for t in targets if t not in tr.target_ids]
        if unknown:
            raise InputError(
                f"--targets: no track {unknown[0]!r} in the CSV (have {', '.join(tr.target_ids)})"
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
    )
    if assignment is None:
        log.info("matched tracks to ground truth: %s", res["matching"])
    res["tracks"] = str(tracks_path)
    res["ground_truth"] = str(gt_path)
    res["model"] = model
    res["frames_without_rows"] = absent
    return res


# --------------------------------------------------------------------------- output


def _json_clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _json_clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _json_clean(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(result: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Write ``result`` as JSON (NaN -> null) atomically: a temp file renamed into place."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    return write_text(p, json.dumps(_json_clean(dict(result)), indent=2) + "\n")


def _fmt(v: Any, pct: bool = False) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        return f"{100 * v:.1f}" if pct else f"{v:.3g}" if abs(v) >= 1000 else f"{v:.2f}"
    return str(v)


def format_table(result: Mapping[str, Any]) -> str:
    """A readable text report of an :func:`evaluate_arrays` result."""
    cols = [
        ("target", "target", False),
        ("gt", "gt", False),
        ("frames", "frames", False),
        ("MSE px2", "mse", False),
        ("OKS", "oks", False),
        ("PDJ.05%", "pdj@0.05", True),
        ("PDJ.08%", "pdj@0.08", True),
        ("mIoU", "mean_iou", False),
        ("AUC", "op_auc", False),
        ("OP.5%", "op@0.50", True),
        ("OP.75%", "op@0.75", True),
        ("swaps", "swap_frames", False),
        ("lost", "lost_frames", False),
    ]
    rows = [[h for h, _, _ in cols]]
    for d in [*result["targets"], result["overall"]]:
        rows.append([_fmt(d[k], pct) for _, k, pct in cols])
    widths = [max(len(r[i]) for r in rows) for i in range(len(cols))]
    lines = [
        "  ".join(c.rjust(w) if i > 1 else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
        for r in rows
    ]
    lines.insert(1, "-" * len(lines[0]))
    lines.insert(len(lines) - 1, "-" * len(lines[0]))
    out = [
        f"frames {result['first_frame']}..{result['last_frame']}: "
        f"{result['frames_evaluated']} labelled frames evaluated",
        *lines,
        "",
        "per-keypoint error, all targets (px):",
    ]
    pk = result["overall"]["per_keypoint"]
    nw = max([len(n) for n in pk] + [8])
    out.append(f"{'keypoint'.ljust(nw)}  {'mean':>7}  {'median':>7}  {'scored':>6}  {'missed':>6}")
    for name, d in pk.items():
        out.append(
            f"{name.ljust(nw)}  {_fmt(d['mean_px']):>7}  {_fmt(d['median_px']):>7}  "
            f"{d['count']:>6}  {d['missing']:>6}"
        )
    um = [t for t, g in result["matching"].items() if g is None]
    if um:
        out.append(f"tracks without ground truth (not scored): {', '.join(um)}")
    if result.get("unmatched_gt"):
        out.append(f"ground-truth tracks without a track: {', '.join(result['unmatched_gt'])}")
    return "\n".join(out)


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``steptrack eval``."""
    parser.add_argument("tracks", metavar="TRACKS.csv", help="tracks CSV from steptrack track")
    parser.add_argument(
        "ground_truth",
        metavar="GROUND_TRUTH",
        help="labels: SLEAP .slp, DeepLabCut project/CSV/H5, or COCO JSON",
    )
    parser.add_argument("--json", metavar="OUT", help="write every number to this JSON file")
    parser.add_argument(
        "--targets",
        metavar="MAP",
        help="pair tracks with ground-truth tracks, e.g. track_0=fly0,track_1=fly1 "
        "(default: best box overlap on the first evaluated frames)",
    )
    parser.add_argument(
        "--model", metavar="NAME|DIR", help="bundle whose OKS sigmas and box rule to use"
    )
    parser.add_argument(
        "--frames", metavar="A:B", help="evaluate frames A <= f < B only (either side optional)"
    )
    parser.add_argument(
        "--source",
        metavar="TEXT",
        help="when the labels cover several videos / image folders: the one whose path "
        "contains TEXT",
    )


def run(args: argparse.Namespace) -> int:
    """Run ``steptrack eval``; returns 0."""
    targets = parse_targets(args.targets) if args.targets else None
    res = evaluate_files(
        args.tracks,
        args.ground_truth,
        targets=targets,
        model=args.model,
        frames=parse_frames(args.frames),
        source=args.source,
    )
    sys.stdout.write(format_table(res) + "\n")
    if args.json:
        p = write_json(res, args.json)
        sys.stdout.write(f"wrote {p}\n")
    return 0
