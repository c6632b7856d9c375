"""Automatic first-frame boxes for a static camera: background subtraction and blobs.

``find_targets(video, n)`` returns n boxes (xywh) on the init frame in the keypoint-extent
convention of training, so ``steptrack track --init auto`` can start without hand-drawn
boxes. The steps:

1. Learn the scene (:mod:`steptrack.autoinit.background`): sample frames spread over the whole
   video, vote the animals' polarity (brighter or darker than the background) and estimate
   a background that is robust to animals that rest.
2. Foreground on the init frame: the polarity-flipped difference to the background,
   thresholded and closed to join body, wings and legs.
3. Blobs (:mod:`steptrack.autoinit.blobs`): plausible connected components ranked by area; the N
   largest are the targets, each boxed by its body and nearby appendages. When fewer than
   N show, blobs of touching animals are split.
4. Blob boxes -> keypoint-extent boxes: scaled by :data:`BLOB_TO_KEYPOINT_SCALE` (fitted
   with :func:`measure_blob_scale`) and padded by the box rule like training labels.

Limits: the camera must be static and the animals must differ from the background in
brightness; an animal that never moves in the sampled frames is part of the background.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ..geometry import box_from_keypoints, box_iou, xyxy_to_xywh
from ..model.spec import BoxRule
from .background import (
    estimate_background,
    estimate_polarity,
    foreground_mask,
    sample_video_frames,
    to_gray,
    to_working,
    working_scale,
)
from .blobs import BLOB_TO_KEYPOINT_SCALE, Blob, blob_to_box, find_blobs, typical_blob_area

__all__ = [
    "BLOB_TO_KEYPOINT_SCALE",
    "Blob",
    "Scene",
    "blob_to_box",
    "blobs_in_frame",
    "detect_blobs",
    "estimate_background",
    "estimate_polarity",
    "find_blobs",
    "find_targets",
    "foreground_mask",
    "learn_scene",
    "scene_from_frames",
    "measure_blob_scale",
    "sample_video_frames",
]

log = logging.getLogger(__name__)


@dataclass
class Scene:
    """What the video sampling learned: working-resolution background and polarity."""

    background: np.ndarray
    polarity: int
    scale: float
    stack: np.ndarray


def learn_scene(video_path: str | Path, init_frame: int = 0, sample_frames: int = 60) -> Scene:
    """Sample a video and estimate its polarity and background (steps 1-3)."""
    stack, _, scale = sample_video_frames(video_path, sample_frames, init_frame)
    return _scene(stack, scale)


def scene_from_frames(frames: Sequence[np.ndarray]) -> Scene:
    """The scene of frames of one static camera (BGR or grey, original size): what a live
    source's ``--init auto`` learns from the frames it watched."""
    if not frames:
        raise ValueError("a scene needs frames")
    scale = working_scale(frames[0].shape)
    return _scene(np.stack([to_working(to_gray(f), scale) for f in frames]), scale)


def _scene(stack: np.ndarray, scale: float) -> Scene:
    """Polarity and background of a grey stack at the working resolution."""
    ss = np.sort(stack, axis=0)
    polarity = estimate_polarity(stack, sorted_stack=ss)
    return Scene(estimate_background(stack, polarity, ss), polarity, scale, stack)


def blobs_in_frame(scene: Scene, frame: np.ndarray, n_targets: int) -> list[Blob]:
    """Animal blobs of one frame (BGR or gray, original size) in original pixels."""
    g = to_gray(frame)
    if scene.scale != 1.0:
        h, w = scene.background.shape
        g = cv2.resize(g, (w, h), interpolation=cv2.INTER_AREA)
    mask = foreground_mask(g, scene.background, scene.polarity)
    blobs = find_blobs(mask, n_targets)
    if len(blobs) < n_targets and n_targets > 1:
        typical = typical_blob_area(scene.stack, scene.background, scene.polarity, n_targets)
        blobs = find_blobs(mask, n_targets, typical)
    s = scene.scale
    if s != 1.0:
        blobs = [Blob(b.box_xyxy / s, b.area / s**2, b.centroid / s, b.pixels / s) for b in blobs]
    return blobs


def detect_blobs(
    video_path: str | Path, n_targets: int, init_frame: int = 0, sample_frames: int = 60
) -> list[Blob]:
    """Animal blobs on the init frame, in original pixels, largest first."""
    scene = learn_scene(video_path, init_frame, sample_frames)
    frame = _read_frame(video_path, init_frame)
    blobs = blobs_in_frame(scene, frame, n_targets)
    log.info(
        "auto-init: animals %s than the background, %d blob(s) on frame %d (areas %s)",
        "brighter" if scene.polarity > 0 else "darker",
        len(blobs),
        init_frame,
        [round(b.area) for b in blobs[:8]],
    )
    return blobs


def _read_frame(video_path: str | Path, index: int) -> np.ndarray:
    """Frame ``index`` as tracking numbers it (:func:`steptrack.io.video.read_frame`)."""
    from ..io.video import read_frame

    return read_frame(video_path, index)


def measure_blob_scale(
    video_path: str | Path,
    keypoints: Mapping[int, np.ndarray],
    sample_frames: int = 60,
) -> tuple[float, float, int]:
    """Fit :data:`BLOB_TO_KEYPOINT_SCALE` from labelled frames of a video.

    Each labelled instance is matched to the blob whose box overlaps its tight keypoint
    extent most (frames whose blob count differs from the instance count, e.g. touching
    animals, are skipped, as are matches with IoU < 0.3); the scale is the geometric mean of
    extent / blob over widths and heights.

    Args:
        video_path: the video.
        keypoints: frame index -> ``(N, K, 2)`` keypoints of the animals in that frame.
        sample_frames: frames sampled for the background.

    Returns:
        ``(scale, log_sd, n_instances)``; the log-sd is the spread of the log ratios.
    """
    from ..io.frames import read_frames

    scene = learn_scene(video_path, min(keypoints), sample_frames)
    logs: list[float] = []
    n_inst = 0
    for f, img in sorted(read_frames(video_path, keypoints).items()):
        kp = np.asarray(keypoints[f], dtype=np.float64)
        blobs = blobs_in_frame(scene, img, 0)  # no splitting
        if len(blobs) != len(kp):
            continue
        for inst in kp:
            ext = box_from_keypoints(inst, 0.0, 0.0)
            if not np.all(np.isfinite(ext)):
                continue
            ious = [float(box_iou(b.box_xyxy, ext)) for b in blobs]
            j = int(np.argmax(ious))
            if ious[j] < 0.3:
                continue
            b = blobs[j].box_xyxy
            ratio = (ext[2:] - ext[:2]) / np.maximum(b[2:] - b[:2], 1e-6)
            logs.extend(np.log(ratio).tolist())
            n_inst += 1
    if not logs:
        raise InputError("no labelled instance matched a blob")
    v = np.asarray(logs)
    return float(np.exp(v.mean())), float(v.std()), n_inst


def find_targets(
    video_path: str,
    n_targets: int,
    init_frame: int = 0,
    box_rule: BoxRule | None = None,
    sample_frames: int = 60,
) -> np.ndarray:
    """Boxes of the ``n_targets`` animals on ``init_frame`` of a static-camera video.

    Args:
        video_path: the video.
        n_targets: how many animals to find.
        init_frame: frame index the boxes are for.
        box_rule: keypoint-box padding of the model (default 10%, at least 8 px).
        sample_frames: frames sampled across the video for the background.

    Returns:
        ``(n_targets, 4)`` float64 xywh boxes in original pixels, largest blob first.

    Raises:
        InputError: unreadable video, bad arguments, or fewer than n animals found.
    """
    if n_targets < 1:
        raise InputError("auto-init needs at least one target")
    blobs = detect_blobs(video_path, n_targets, init_frame, sample_frames)
    if len(blobs) < n_targets:
        raise InputError(
            f"auto-init found {len(blobs)} animal(s) on frame {init_frame}, not {n_targets}: "
            "draw the boxes (--boxes) or try another --init-frame"
        )
    boxes = np.stack([blob_to_box(b.box_xyxy, box_rule) for b in blobs[:n_targets]])
    return xyxy_to_xywh(boxes)
