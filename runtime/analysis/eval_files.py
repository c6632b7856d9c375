"""``steptrack eval``'s side of scoring: a tracks CSV and its labels read from files, checked
to come from the same video or images, and scored with
:func:`steptrack.analysis.evaluation.evaluate_arrays` (whose module doc says which frames
are scored and how tracks are paired with animals).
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
from . import metrics as M
from .evaluation import evaluate_arrays
from .ground_truth import ground_truth_arrays

log = logging.getLogger(__name__)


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
    pk = np.full((F, T, K, 3), np.nan)  # x, y and the score
    lost = np.zeros((F, T), bool)
    box_scores = np.full((F, T), np.nan)
    absent = 0
    for i, f in enumerate(ef):
        row = pos.get(int(f))
        if row is None:
            absent += 1
            continue
        pb[i] = tr.boxes[row]
        pk[i] = tr.keypoints[row][:, ti, :3]
        lost[i] = tr.lost[row]
        box_scores[i] = tr.box_score[row]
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
        box_scores=box_scores,
    )
    if assignment is None:
        log.info("matched tracks to ground truth: %s", res["matching"])
    res["tracks"] = str(tracks_path)
    res["ground_truth"] = str(gt_path)
    res["model"] = model
    res["frames_without_rows"] = absent
    return res
