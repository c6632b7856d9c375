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
    if not len(k):
        return np.zeros((k.shape[1], feature_size, feature_size), dtype=np.float32)
    # gaussian_map for every keypoint at once (a training hot path): a point with a NaN
    # coordinate gives a zero factor, which the max over objects ignores (Gaussians >= 0).
    cells = (k - stride // 2) / stride  # (N, K, 2) in cell units
    g = np.arange(feature_size, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        e = np.exp(-((g - cells[..., None]) ** 2) / (2 * sigma_cells**2))  # (N, K, 2, W)
    e = np.where(np.isfinite(e), e, 0.0)
    return np.max(e[:, :, 1, :, None] * e[:, :, 0, None, :], axis=0).astype(np.float32)


@dataclass(frozen=True)
class Decoded:
    """Crop-space decoding of one target's head outputs."""

    box_xyxy: np.ndarray  # (4,)
    box_score: float
    keypoints: np.ndarray  # (K, 3): x, y, score


def _argmax2d(m: np.ndarray) -> tuple[int, int]:
    idx = int(np.argmax(m))
    return idx // m.shape[1], idx % m.shape[1]


def refine_peak(m: np.ndarray, iy: int, ix: int) -> tuple[float, float]:
    """Sub-cell peak position (y, x) of map ``m`` around its maximum at (iy, ix).

    A separable quadratic fit to the log of the 3-cell neighbourhood in each direction:
    exact for a Gaussian peak, clipped to half a cell; a border or non-positive neighbour
    keeps the whole-cell position on that axis.
    """
    pos = []
    for axis, i in ((0, iy), (1, ix)):
        n = m.shape[axis]
        if i <= 0 or i >= n - 1:
            pos.append(float(i))
            continue
        idx = [iy, ix]
        vals = []
        for d in (-1, 0, 1):
            idx[axis] = i + d
            vals.append(float(m[tuple(idx)]))
        if min(vals) <= 0 or not np.all(np.isfinite(vals)):
            pos.append(float(i))
            continue
        lm, l0, lp = np.log(vals)
        den = lm - 2.0 * l0 + lp
        delta = 0.5 * (lm - lp) / den if den < 0 else 0.0
        pos.append(i + float(np.clip(delta, -0.5, 0.5)))
    return pos[0], pos[1]


#: How keypoints are read from the maps (recorded per bundle as model.json ``geometry.kp_decoder``):
#: ``offset``: cell centre of the map maximum + the offset there (the paper);
#: ``vote``: the positions predicted by the maximum and its 8 neighbours (centre + own
#: offset) averaged with the map values as weights: less noise from any single offset.
KP_DECODERS = ("offset", "vote")


def vote_keypoints(
    kgm: np.ndarray, off: np.ndarray, ky: np.ndarray, kx: np.ndarray, stride: int, crop_size: int
) -> np.ndarray:
    """(K, 2) ``vote`` positions of all keypoints at once (one vectorised pass per frame).

    Keypoint j: the positions predicted by the 3 x 3 cells around its maximum (ky[j], kx[j])
    inside the map, averaged with the clipped map values as weights; where those weights
    are not finite or sum to <= 0, the maximum's own prediction.
    """
    k, h, w = kgm.shape
    d = np.arange(-1, 2)
    yy = np.asarray(ky)[:, None, None] + d[None, :, None]
    xx = np.asarray(kx)[:, None, None] + d[None, None, :]
    inside = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
    yc, xc = np.clip(yy, 0, h - 1), np.clip(xx, 0, w - 1)
    j = np.arange(k)[:, None, None]
    wts = np.where(inside, np.clip(kgm[j, yc, xc].astype(np.float64), 0.0, None), 0.0)
    bad = ~np.isfinite(wts).all(axis=(1, 2)) | (wts.sum(axis=(1, 2)) <= 0)
    if bad.any():
        wts[bad] = 0.0
        wts[bad, 1, 1] = 1.0
    px = np.where(inside, stride // 2 + stride * xc + off[j, 0, yc, xc] * crop_size, 0.0)
    py = np.where(inside, stride // 2 + stride * yc + off[j, 1, yc, xc] * crop_size, 0.0)
    tot = wts.sum(axis=(1, 2))
    return np.stack([(wts * px).sum(axis=(1, 2)) / tot, (wts * py).sum(axis=(1, 2)) / tot], 1)


def decode(
    bgm: np.ndarray,
    ltrb: np.ndarray,
    kgm: np.ndarray,
    kom: np.ndarray,
    stride: int,
    crop_size: int,
    kp_decoder: str = "offset",
) -> Decoded:
    """Decode one target: box LTRB at argmax(bgm); keypoint j from kgm[j] and its offsets.

    The keypoint maps may lie on a finer grid than the box map (the fine keypoint branch);
    their stride is ``crop_size // kgm.shape[-1]``.

    Args:
        bgm: (H, W) box score map. ltrb: (4, H, W) normalised LTRB.
        kgm: (K, H2, W2) keypoint score maps. kom: (2K, H2, W2) normalised offsets.
        kp_decoder: one of :data:`KP_DECODERS`.
    """
    if kp_decoder not in KP_DECODERS:
        raise ValueError(f"unknown keypoint decoder {kp_decoder!r}")
    s2 = stride // 2
    iy, ix = _argmax2d(bgm)
    cx, cy = s2 + stride * ix, s2 + stride * iy
    left, top, right, bottom = (ltrb[:, iy, ix].astype(np.float64) * crop_size).tolist()
    box = np.array([cx - left, cy - top, cx + right, cy + bottom])
    k = kgm.shape[0]
    ks = crop_size // kgm.shape[-1]
    kps = np.zeros((k, 3))
    flat = kgm.reshape(k, -1)
    am = np.argmax(flat, axis=1)
    ky, kx = am // kgm.shape[2], am % kgm.shape[2]
    off = kom.reshape(k, 2, *kom.shape[1:])
    j = np.arange(k)
    if kp_decoder == "vote":
        kps[:, :2] = vote_keypoints(kgm, off, ky, kx, ks, crop_size)
    else:
        kps[:, 0] = ks // 2 + ks * kx + off[j, 0, ky, kx] * crop_size
        kps[:, 1] = ks // 2 + ks * ky + off[j, 1, ky, kx] * crop_size
    kps[:, 2] = np.clip(flat[j, am], 0.0, 1.0)
    return Decoded(box, float(np.clip(bgm[iy, ix], 0.0, 1.0)), kps)


def decode_batch(
    bgm: np.ndarray,
    ltrb: np.ndarray,
    kgm: np.ndarray,
    kom: np.ndarray,
    stride: int,
    crop_size: int,
    kp_decoder: str = "offset",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`decode` of N targets in one vectorised pass, the same numbers row by row.

    Args: :func:`decode`'s maps with a leading target axis N.

    Returns:
        crop-space boxes (N, 4), box scores (N,) and keypoints (N, K, 3).
    """
    if kp_decoder not in KP_DECODERS:
        raise ValueError(f"unknown keypoint decoder {kp_decoder!r}")
    n, h, w = bgm.shape
    s2 = stride // 2
    rows = np.arange(n)
    am_box = np.argmax(bgm.reshape(n, h * w), axis=1)
    iy, ix = am_box // w, am_box % w
    cx, cy = s2 + stride * ix, s2 + stride * iy
    lt = ltrb[rows, :, iy, ix].astype(np.float64) * crop_size  # (N, 4): l, t, r, b
    boxes = np.stack([cx - lt[:, 0], cy - lt[:, 1], cx + lt[:, 2], cy + lt[:, 3]], axis=1)
    scores = np.clip(bgm.reshape(n, h * w)[rows, am_box], 0.0, 1.0)
    k, kh, kw = kgm.shape[1:]
    ks = crop_size // kw
    rk = n * k  # one row per (target, keypoint): decode's per-keypoint work, stacked
    flat = kgm.reshape(rk, kh * kw)
    am = np.argmax(flat, axis=1)
    ky, kx = am // kw, am % kw
    off = kom.reshape(rk, 2, kh, kw)
    j = np.arange(rk)
    kps = np.zeros((rk, 3))
    if kp_decoder == "vote":
        kps[:, :2] = vote_keypoints(kgm.reshape(rk, kh, kw), off, ky, kx, ks, crop_size)
    else:
        kps[:, 0] = ks // 2 + ks * kx + off[j, 0, ky, kx] * crop_size
        kps[:, 1] = ks // 2 + ks * ky + off[j, 1, ky, kx] * crop_size
    kps[:, 2] = np.clip(flat[j, am], 0.0, 1.0)
    return boxes, scores, kps.reshape(n, k, 3)
