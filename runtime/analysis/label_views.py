"""Views of labelled images for evaluation: short synthetic sequences and drawn results.

:func:`synthetic_sequence` moves one labelled image along a smooth random similarity path
(:func:`steptrack.trajectory.evaluation_trajectory` with the training sampler's default
motion: rotation within +-20 degrees, scale 0.8-1.25, translation up to half the animals'
extent), starting from the image itself, so a tracker can be started from the labelled
boxes on frame 0 and scored on the following frames. The path is seeded by the image's
*name*, so the numbers do not depend on the order of the labels.
:func:`draw_labels_and_predictions` draws one evaluated image for ``eval --images``
(:func:`image_writer` writes them).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..errors import InputError
from ..geometry import box_from_keypoints
from ..io.images import is_image
from ..model.spec import BoxRule
from ..results import FrameResult
from ..trajectory import affine_points, evaluation_trajectory, points_inside
from . import metrics as M

LABEL_COLOR = (255, 255, 255)
ERROR_COLOR = (0, 0, 255)


def name_key(name: str, seed: int = 0) -> tuple[int, int]:
    """The path seed of a source name (stable across runs and label orders)."""
    return zlib.crc32(name.encode("utf-8")), int(seed)


def _moved_box(m: np.ndarray, box: np.ndarray) -> np.ndarray:
    corners = np.array([[box[0], box[1]], [box[2], box[1]], [box[2], box[3]], [box[0], box[3]]])
    c = affine_points(m, corners)
    return np.concatenate([c.min(axis=0), c.max(axis=0)])


def synthetic_sequence(
    image: np.ndarray,
    keypoints: np.ndarray,
    boxes: Sequence[np.ndarray | None],
    name: str,
    n_frames: int,
    rule: BoxRule,
    seed: int = 0,
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """An image moved along a path from the identity, with its labels moved alike.

    Args:
        image: (H, W, 3) BGR.
        keypoints: (N, K, 2) labelled keypoints (NaN = missing).
        boxes: per instance its own xyxy box, or None (then the keypoint box by ``rule``).
        name: the image's source name (seeds the path).

    Returns:
        ``(frames, keypoints (T, N, K, 2), boxes (T, N, 4) xyxy)``; keypoints moved outside
        the image are NaN (on frame 0 none that were inside the image).
    """
    h, w = image.shape[:2]
    kb = [
        b if b is not None else box_from_keypoints(k, rule.pad_frac, rule.min_pad_px)
        for k, b in zip(keypoints, boxes)
    ]
    allb = np.stack(kb)
    union = np.concatenate([np.nanmin(allb[:, :2], axis=0), np.nanmax(allb[:, 2:], axis=0)])
    center, size = (union[:2] + union[2:]) / 2, union[2:] - union[:2]
    mats = evaluation_trajectory(
        name_key(name, seed), n_frames, center, size, keypoints, image.shape, from_identity=True
    )
    border = tuple(float(v) for v in cv2.mean(image)[:3])
    frames, kps, bxs = [], [], []
    for m in mats:
        frames.append(
            image
            if np.allclose(m, np.eye(3))
            else cv2.warpAffine(
                image,
                m[:2],
                (w, h),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=border,
            )
        )
        k = affine_points(m, keypoints)
        k = np.where(points_inside(k, image.shape)[..., None], k, np.nan)
        kps.append(k)
        bxs.append(
            np.stack(
                [
                    _moved_box(m, b)
                    if b is not None
                    else box_from_keypoints(kk, rule.pad_frac, rule.min_pad_px)
                    for kk, b in zip(k, boxes)
                ]
            )
        )
    return frames, np.stack(kps), np.stack(bxs)


def draw_labels_and_predictions(
    image: np.ndarray,
    result: FrameResult,
    labels: np.ndarray,
    edges: Sequence[tuple[int, int]],
    title: str,
    pcutoff: float | None = None,
) -> np.ndarray:
    """Predictions (the overlay's style) with the labels as white rings joined to them."""
    from ..io.overlay import draw_frame

    img = draw_frame(image, result, 0, edges, pcutoff)
    unit = max(min(img.shape[:2]) / 500.0, 0.5)
    r = max(3, int(round(4 * unit)))
    for t, gt in zip(result.targets, labels):
        for (x, y), (px, py) in zip(gt, np.asarray(t.keypoints)[:, :2]):
            if not (np.isfinite(x) and np.isfinite(y)):
                continue
            p = (int(round(x)), int(round(y)))
            if np.isfinite(px) and np.isfinite(py):
                cv2.line(img, p, (int(round(px)), int(round(py))), ERROR_COLOR, 1, cv2.LINE_AA)
            cv2.circle(img, p, r, LABEL_COLOR, 1, cv2.LINE_AA)
    cv2.rectangle(
        img, (0, img.shape[0] - int(22 * unit) - 6), (img.shape[1], img.shape[0]), (0, 0, 0), -1
    )
    cv2.putText(
        img,
        title,
        (6, img.shape[0] - 6),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45 * unit,
        LABEL_COLOR,
        1,
        cv2.LINE_AA,
    )
    return img


def image_writer(folder: Path, spec: Any, sides: set[str]) -> Callable[..., None]:
    """``eval --images``: a function drawing one evaluated image of the ``sides`` asked for
    into ``folder`` (labels joined to predictions, the mean error in the title)."""
    folder.mkdir(parents=True, exist_ok=True)

    def draw(side, name, frame, image, result, gt_full) -> None:
        if side not in sides:
            return
        p = Path(name)
        stem = (
            p.with_suffix("").as_posix() if is_image(name) else f"{p.as_posix()}_f{int(frame):06d}"
        )
        stem = stem.replace("/", "__").replace(".", "_")
        pred = np.stack([np.asarray(t.keypoints)[:, :2] for t in result.targets])
        d = M.keypoint_distances(pred, gt_full)
        err = f"  mean error {np.nanmean(d):.1f} px" if np.isfinite(d).any() else ""
        img = draw_labels_and_predictions(
            image, result, gt_full, spec.skeleton, f"{name} [{side}]{err}"
        )
        if not cv2.imwrite(str(folder / f"{stem}.png"), img):
            raise InputError(f"cannot write {folder / stem}.png")

    return draw
