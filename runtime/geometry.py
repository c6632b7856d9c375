"""Pure geometry: box conventions, the square search crop and its exact affine.

Coordinates are (x, y) in OpenCV's pixel convention (integer values at pixel centres)
everywhere. A crop is described by its image->crop affine; crop coordinates map back
with the inverse, so points round-trip exactly.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np


def xywh_to_xyxy(box: np.ndarray) -> np.ndarray:
    """(x, y, w, h) -> (x1, y1, x2, y2); works on (..., 4) arrays."""
    b = np.asarray(box, dtype=np.float64)
    return np.concatenate([b[..., :2], b[..., :2] + b[..., 2:4]], axis=-1)


def xyxy_to_xywh(box: np.ndarray) -> np.ndarray:
    """(x1, y1, x2, y2) -> (x, y, w, h); works on (..., 4) arrays."""
    b = np.asarray(box, dtype=np.float64)
    return np.concatenate([b[..., :2], b[..., 2:4] - b[..., :2]], axis=-1)


def xyxy_center_size(box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre (..., 2) and size (..., 2) of xyxy boxes."""
    b = np.asarray(box, dtype=np.float64)
    return (b[..., :2] + b[..., 2:4]) / 2.0, b[..., 2:4] - b[..., :2]


def center_size_to_xyxy(center: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Inverse of :func:`xyxy_center_size`."""
    c = np.asarray(center, dtype=np.float64)
    s = np.asarray(size, dtype=np.float64)
    return np.concatenate([c - s / 2.0, c + s / 2.0], axis=-1)


def box_from_keypoints(
    keypoints: np.ndarray, pad_frac: float = 0.1, min_pad: float = 8.0
) -> np.ndarray:
    """Tight xyxy box of the visible (finite) keypoints, padded on each side.

    Each side grows by ``max(pad_frac * extent, min_pad)`` pixels, per axis. This is the
    box rule used for keypoint-only labels in training, evaluation and auto-init; returns
    NaNs when no keypoint is visible.
    """
    k = np.asarray(keypoints, dtype=np.float64)[..., :2]
    ok = np.all(np.isfinite(k), axis=-1)
    if not np.any(ok):
        return np.full(4, np.nan)
    p = k[ok]
    lo, hi = p.min(axis=0), p.max(axis=0)
    pad = np.maximum(pad_frac * (hi - lo), min_pad)
    return np.concatenate([lo - pad, hi + pad])


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of xyxy boxes, broadcasting over leading axes; 0 where either box is empty/NaN."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    lt = np.maximum(a[..., :2], b[..., :2])
    rb = np.minimum(a[..., 2:4], b[..., 2:4])
    wh = np.clip(rb - lt, 0.0, None)
    inter = wh[..., 0] * wh[..., 1]
    area_a = np.clip(a[..., 2] - a[..., 0], 0, None) * np.clip(a[..., 3] - a[..., 1], 0, None)
    area_b = np.clip(b[..., 2] - b[..., 0], 0, None) * np.clip(b[..., 3] - b[..., 1], 0, None)
    union = area_a + area_b - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    return np.nan_to_num(iou, nan=0.0)


@dataclass(frozen=True)
class Crop:
    """A square search crop: image point p maps to crop point (p - origin) * scale."""

    origin: tuple[float, float]
    scale: float
    size: int

    @property
    def matrix(self) -> np.ndarray:
        """The 2x3 image->crop affine for ``cv2.warpAffine``."""
        s = self.scale
        return np.array(
            [[s, 0.0, -s * self.origin[0]], [0.0, s, -s * self.origin[1]]], dtype=np.float64
        )

    def to_crop(self, points: np.ndarray) -> np.ndarray:
        """Image (..., 2) points -> crop coordinates."""
        p = np.asarray(points, dtype=np.float64)
        return (p - np.asarray(self.origin)) * self.scale

    def to_image(self, points: np.ndarray) -> np.ndarray:
        """Crop (..., 2) points -> image coordinates (exact inverse of :meth:`to_crop`)."""
        p = np.asarray(points, dtype=np.float64)
        return p / self.scale + np.asarray(self.origin)

    def box_to_crop(self, box_xyxy: np.ndarray) -> np.ndarray:
        b = np.asarray(box_xyxy, dtype=np.float64)
        return self.to_crop(b.reshape(*b.shape[:-1], 2, 2)).reshape(b.shape)

    def box_to_image(self, box_xyxy: np.ndarray) -> np.ndarray:
        b = np.asarray(box_xyxy, dtype=np.float64)
        return self.to_image(b.reshape(*b.shape[:-1], 2, 2)).reshape(b.shape)


def search_crop(
    center: np.ndarray, size: np.ndarray, search_area_factor: float, crop_size: int
) -> Crop:
    """The square crop of side ``search_area_factor * sqrt(w * h)`` centred on ``center``."""
    w, h = float(size[0]), float(size[1])
    side = search_area_factor * float(np.sqrt(max(w, 1e-6) * max(h, 1e-6)))
    side = max(side, 1.0)
    origin = (float(center[0]) - side / 2.0, float(center[1]) - side / 2.0)
    return Crop(origin=origin, scale=crop_size / side, size=int(crop_size))


def warp_crop(
    image: np.ndarray,
    crop: Crop,
    border_value: float | tuple[float, ...] = 0.0,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Sample ``crop`` from ``image`` (H, W[, C] uint8) as float32; outside is ``border_value``.

    ``out``: a C-contiguous float32 (S, S[, C]) array to write the crop into (a row of a
    batch), returned; by default a new array.

    The crop is resampled in float, not rounded back to uint8: a sub-pixel change of the
    crop then changes the pixels continuously, which keeps the tracking loop numerically
    stable (tiny differences between two runtimes do not grow into different tracks).
    Only the image patch under the crop is converted to float, so this stays cheap.
    """
    border: tuple[float, ...]
    if isinstance(border_value, Iterable):  # one value per channel
        border = tuple(float(v) for v in border_value)
    else:
        border = (float(border_value),) * 3
    s, (ox, oy), n = crop.scale, crop.origin, crop.size
    h, w = image.shape[:2]
    x0 = max(int(np.floor(ox)) - 2, 0)
    y0 = max(int(np.floor(oy)) - 2, 0)
    x1 = min(int(np.ceil(ox + n / s)) + 3, w)
    y1 = min(int(np.ceil(oy + n / s)) + 3, h)
    shape = (n, n) + image.shape[2:]
    if out is None:
        out = np.empty(shape, np.float32)
    elif out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float32 {shape} array, got {out.shape}")
    if x0 >= x1 or y0 >= y1:  # the crop lies wholly outside the image
        out[...] = border[: out.shape[-1]] if out.ndim == 3 else border[0]
        return out
    patch = image[y0:y1, x0:x1].astype(np.float32)
    m = np.array([[s, 0.0, s * (x0 - ox)], [0.0, s, s * (y0 - oy)]], dtype=np.float64)
    res = cv2.warpAffine(
        patch,
        m,
        (n, n),
        dst=out,
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=border,
    )
    if res is not out:  # OpenCV wrote elsewhere (it should not for a matching dst)
        out[...] = res
    return out
