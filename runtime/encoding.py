"""Label maps (targets for training, inputs for the memory encoding) and their decoding.

All maps live on the feature grid of a crop: cell (jx, jy) has crop-space centre
``c = (stride // 2 + stride * jx, stride // 2 + stride * jy)``. Offsets are normalised by
the crop size S. Sign conventions:

* box LTRB map ``B_om``: ``(cx - x1, cy - y1, x2 - cx, y2 - cy) / S`` (positive inside);
* keypoint offset map ``K_om``: ``(keypoint - c) / S`` per keypoint, channels
  ``[x_0, y_0, x_1, y_1, ...]``, so a keypoint decodes as ``c + S * offset``.

Gaussian maps use sigma in cell units. Scores are map maxima clipped to [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def cell_centers(feature_size: int, stride: int) -> np.ndarray:
    """(H, W, 2) crop-space centres (x, y) of the feature cells."""
    j = stride // 2 + stride * np.arange(feature_size, dtype=np.float64)
    xs, ys = np.meshgrid(j, j)
    return np.stack([xs, ys], axis=-1)


def box_ltrb_map(box_xyxy: np.ndarray, feature_size: int, stride: int, crop_size: int):
    """B_om (4, H, W) float32 for a crop-space xyxy box."""
    c = cell_centers(feature_size, stride)
    b = np.asarray(box_xyxy, dtype=np.float64)
    ltrb = np.stack(
        [c[..., 0] - b[0], c[..., 1] - b[1], b[2] - c[..., 0], b[3] - c[..., 1]], axis=0
    )
    return (ltrb / crop_size).astype(np.float32)


def keypoint_offset_map(keypoints: np.ndarray, feature_size: int, stride: int, crop_size: int):
    """K_om (2K, H, W) float32 for crop-space keypoints (K, 2); NaN keypoints give zeros."""
    k = np.asarray(keypoints, dtype=np.float64)[:, :2]
    c = cell_centers(feature_size, stride)
    off = (k[:, None, None, :] - c[None]) / crop_size  # (K, H, W, 2)
    off = np.where(np.isfinite(off), off, 0.0)
    return off.transpose(0, 3, 1, 2).reshape(-1, feature_size, feature_size).astype(np.float32)


def gaussian_map(
    points: np.ndarray, feature_size: int, stride: int, sigma_cells: float
) -> np.ndarray:
    """(H, W) float32: the max over crop-space points (P, 2) of unit Gaussians; NaNs skipped."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    out = np.zeros((feature_size, feature_size), dtype=np.float64)
    if len(p) == 0:
        return out.astype(np.float32)
    cells = (p - stride // 2) / stride  # point position in cell units
    g = np.arange(feature_size, dtype=np.float64)
    dx = g[None, :] - cells[:, 0:1]  # (P, W)
    dy = g[None, :] - cells[:, 1:2]  # (P, H)
    ex = np.exp(-(dx**2) / (2 * sigma_cells**2))
    ey = np.exp(-(dy**2) / (2 * sigma_cells**2))
    out = np.max(ey[:, :, None] * ex[:, None, :], axis=0)
    return out.astype(np.float32)


def keypoint_gaussian_maps(
    keypoints: np.ndarray, feature_size: int, stride: int, sigma_cells: float
) -> np.ndarray:
    """(K, H, W) maps for keypoints (..., K, 2): one channel per keypoint, max over objects.

    With keypoints (K, 2) this is K_gm (one target); with (N, K, 2) it is K_gmsp (all
    annotated objects in the crop). Invisible keypoints give zero maps.
    """
    k = np.asarray(keypoints, dtype=np.float64)[..., :2]
    if k.ndim == 2:
        k = k[None]
    return np.stack(
        [gaussian_map(k[:, j], feature_size, stride, sigma_cells) for j in range(k.shape[1])]
    )


@dataclass(frozen=True)
class Decoded:
    """Crop-space decoding of one target's head outputs."""

    box_xyxy: np.ndarray  # (4,)
    box_score: float
    keypoints: np.ndarray  # (K, 3): x, y, score


def _argmax2d(m: np.ndarray) -> tuple[int, int]:
    idx = int(np.argmax(m))
    return idx // m.shape[1], idx % m.shape[1]


def decode(
    bgm: np.ndarray,
    ltrb: np.ndarray,
    kgm: np.ndarray,
    kom: np.ndarray,
    stride: int,
    crop_size: int,
) -> Decoded:
    """Decode one target: box LTRB at argmax(bgm); keypoint j = cell centre + offset at argmax(kgm[j]).

    Args:
        bgm: (H, W) box score map. ltrb: (4, H, W) normalised LTRB.
        kgm: (K, H, W) keypoint score maps. kom: (2K, H, W) normalised offsets.
    """
    s2 = stride // 2
    iy, ix = _argmax2d(bgm)
    cx, cy = s2 + stride * ix, s2 + stride * iy
    left, top, right, bottom = (ltrb[:, iy, ix].astype(np.float64) * crop_size).tolist()
    box = np.array([cx - left, cy - top, cx + right, cy + bottom])
    k = kgm.shape[0]
    kps = np.zeros((k, 3))
    flat = kgm.reshape(k, -1)
    am = np.argmax(flat, axis=1)
    ky, kx = am // kgm.shape[2], am % kgm.shape[2]
    off = kom.reshape(k, 2, *kom.shape[1:])
    j = np.arange(k)
    kps[:, 0] = s2 + stride * kx + off[j, 0, ky, kx] * crop_size
    kps[:, 1] = s2 + stride * ky + off[j, 1, ky, kx] * crop_size
    kps[:, 2] = np.clip(flat[j, am], 0.0, 1.0)
    return Decoded(box, float(np.clip(bgm[iy, ix], 0.0, 1.0)), kps)
