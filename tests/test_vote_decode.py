"""The vectorised ``vote`` keypoint decoder equals the per-keypoint definition (issue 22)."""

from __future__ import annotations

import numpy as np
from steptrack.encoding import decode, vote_keypoints


def _vote_one(kgm_j, off_j, iy, ix, stride, crop_size):
    """The definition, one keypoint at a time: the 3 x 3 window inside the map."""
    h, w = kgm_j.shape
    y0, y1, x0, x1 = max(iy - 1, 0), min(iy + 2, h), max(ix - 1, 0), min(ix + 2, w)
    wts = np.clip(kgm_j[y0:y1, x0:x1].astype(np.float64), 0.0, None)
    if not np.isfinite(wts).all() or wts.sum() <= 0:
        wts = np.zeros_like(wts)
        wts[iy - y0, ix - x0] = 1.0
    gy, gx = np.mgrid[y0:y1, x0:x1]
    px = stride // 2 + stride * gx + off_j[0, y0:y1, x0:x1] * crop_size
    py = stride // 2 + stride * gy + off_j[1, y0:y1, x0:x1] * crop_size
    return (wts * px).sum() / wts.sum(), (wts * py).sum() / wts.sum()


def _case(rng, k=13, n=24):
    kgm = rng.normal(0, 0.3, (k, n, n)).astype(np.float32)
    off = rng.normal(0, 0.02, (k, 2, n, n)).astype(np.float32)
    ky, kx = rng.integers(0, n, k), rng.integers(0, n, k)
    ky[:3], kx[3:6] = 0, n - 1  # windows cut by the border
    kgm[6, :, :] = -1.0  # every weight <= 0: the maximum's own prediction
    kgm[7, max(ky[7] - 1, 0), kx[7]] = np.nan  # a NaN weight in the window
    return kgm, off, ky, kx


def test_vote_keypoints_equals_per_keypoint_definition():
    rng = np.random.default_rng(0)
    for _ in range(300):
        kgm, off, ky, kx = _case(rng)
        got = vote_keypoints(kgm, off, ky, kx, 8, 192)
        want = np.array(
            [_vote_one(kgm[j], off[j], int(ky[j]), int(kx[j]), 8, 192) for j in range(len(ky))]
        )
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_decode_vote_reads_the_map_maxima():
    rng = np.random.default_rng(1)
    kgm, off, _, _ = _case(rng)
    kgm = np.nan_to_num(kgm, nan=0.0)
    bgm = rng.random((12, 12)).astype(np.float32)
    ltrb = np.full((4, 12, 12), 0.1, np.float32)
    d = decode(bgm, ltrb, kgm, off.reshape(-1, 24, 24), 16, 192, "vote")
    am = kgm.reshape(13, -1).argmax(1)
    want = [_vote_one(kgm[j], off[j], int(am[j] // 24), int(am[j] % 24), 8, 192) for j in range(13)]
    np.testing.assert_allclose(d.keypoints[:, :2], want, atol=1e-9)
