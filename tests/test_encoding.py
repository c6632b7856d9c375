"""Label maps and their decoding, against hand values and a round trip."""

from __future__ import annotations

import numpy as np
import pytest
from steptrack.encoding import (
    box_ltrb_map,
    cell_centers,
    decode,
    decode_batch,
    gaussian_map,
    keypoint_gaussian_maps,
    keypoint_offset_map,
)


def test_cell_centers_stride_16():
    c = cell_centers(4, 16)
    assert c.shape == (4, 4, 2)
    np.testing.assert_array_equal(c[0, :, 0], [8, 24, 40, 56])  # x along columns
    np.testing.assert_array_equal(c[:, 0, 1], [8, 24, 40, 56])  # y along rows
    np.testing.assert_array_equal(c[1, 2], [40, 24])  # row jy=1, column jx=2
    np.testing.assert_array_equal(cell_centers(18, 16)[17, 17], [280, 280])
    np.testing.assert_array_equal(cell_centers(3, 15)[0, 1], [22, 7])  # floor(15/2) = 7


def test_box_ltrb_map_hand_values():
    m = box_ltrb_map(np.array([10.0, 20.0, 50.0, 60.0]), 4, 16, 64)
    assert m.shape == (4, 4, 4) and m.dtype == np.float32
    # cell (jy=1, jx=2): centre (40, 24) -> (40-10, 24-20, 50-40, 60-24) / 64
    np.testing.assert_allclose(m[:, 1, 2], np.array([30, 4, 10, 36]) / 64, rtol=1e-6)
    # cell (0, 0): centre (8, 8) lies outside the box, so left/top distances are negative
    np.testing.assert_allclose(m[:, 0, 0], np.array([-2, -12, 42, 52]) / 64, rtol=1e-6)


def test_keypoint_offset_map_sign_and_channels():
    kps = np.array([[50.0, 10.0], [np.nan, np.nan], [3.0, 60.0]])
    m = keypoint_offset_map(kps, 4, 16, 64)
    assert m.shape == (6, 4, 4) and m.dtype == np.float32
    # keypoint 0 at cell (jy=0, jx=1), centre (24, 8): (kp - c) / S
    np.testing.assert_allclose(m[0:2, 0, 1], np.array([26, 2]) / 64, rtol=1e-6)
    # invisible keypoint: zeros everywhere
    assert np.all(m[2:4] == 0)
    # keypoint 2, cell (jy=3, jx=0), centre (8, 56)
    np.testing.assert_allclose(m[4:6, 3, 0], np.array([-5, 4]) / 64, rtol=1e-6)
    # decoding convention: c + S * offset = keypoint at every cell
    c = cell_centers(4, 16)
    np.testing.assert_allclose(c[..., 0] + 64 * m[0], 50.0, atol=1e-4)
    np.testing.assert_allclose(c[..., 1] + 64 * m[1], 10.0, atol=1e-4)


@pytest.mark.parametrize("sigma", [0.7, 1.3])
def test_gaussian_map_peak_and_neighbours(sigma):
    g = gaussian_map(np.array([[24.0, 40.0]]), 4, 16, sigma)  # cell jx=1, jy=2
    assert g.shape == (4, 4) and g.dtype == np.float32
    assert g[2, 1] == pytest.approx(1.0)
    assert np.argmax(g) == 2 * 4 + 1
    one = np.exp(-1.0 / (2 * sigma**2))
    for iy, ix in ((1, 1), (3, 1), (2, 0), (2, 2)):
        assert g[iy, ix] == pytest.approx(one, rel=1e-5)
    assert g[1, 0] == pytest.approx(np.exp(-2.0 / (2 * sigma**2)), rel=1e-5)
    assert g[2, 3] == pytest.approx(np.exp(-4.0 / (2 * sigma**2)), rel=1e-5)


def test_gaussian_map_nan_and_empty():
    assert np.all(gaussian_map(np.array([[np.nan, np.nan]]), 4, 16, 0.7) == 0)
    assert np.all(gaussian_map(np.zeros((0, 2)), 4, 16, 0.7) == 0)


def test_keypoint_gaussian_maps_max_over_objects_and_invisible():
    sigma = 1.0
    # object A: kp0 at cell (1,1) centre (24,24); object B: kp0 one cell right (40, 24)
    kps = np.array(
        [
            [[24.0, 24.0], [np.nan, np.nan], [8.0, 8.0]],
            [[40.0, 24.0], [np.nan, np.nan], [np.nan, np.nan]],
        ]
    )
    m = keypoint_gaussian_maps(kps, 4, 16, sigma)
    assert m.shape == (3, 4, 4)
    # max, not sum: both peaks are exactly 1
    assert m[0, 1, 1] == pytest.approx(1.0)
    assert m[0, 1, 2] == pytest.approx(1.0)
    assert m[0].max() <= 1.0 + 1e-6
    assert np.all(m[1] == 0)  # keypoint 1 invisible on every object
    assert m[2, 0, 0] == pytest.approx(1.0)
    # one target (K, 2) equals the N=1 case
    np.testing.assert_array_equal(
        keypoint_gaussian_maps(kps[0], 4, 16, sigma), keypoint_gaussian_maps(kps[:1], 4, 16, sigma)
    )


def _nearest_cell(p, stride, n):
    return np.clip(np.round((np.asarray(p) - stride // 2) / stride), 0, n - 1).astype(int)


@pytest.mark.parametrize("crop_size,stride", [(64, 16), (288, 16), (96, 8)])
def test_decode_round_trip(crop_size, stride):
    rng = np.random.default_rng(crop_size + stride)
    n = crop_size // stride
    sigma = 0.9
    for _ in range(25):
        c = rng.uniform(0.1 * crop_size, 0.9 * crop_size, 2)
        wh = rng.uniform(8, 0.6 * crop_size, 2)
        box = np.concatenate([c - wh / 2, c + wh / 2])
        kps = rng.uniform(2, crop_size - 2, (4, 2))
        bgm = gaussian_map(c[None], n, stride, sigma)
        # the argmax cell is the cell nearest the point
        iy, ix = np.unravel_index(np.argmax(bgm), bgm.shape)
        assert (ix, iy) == tuple(_nearest_cell(c, stride, n))
        ltrb = box_ltrb_map(box, n, stride, crop_size)
        kgm = keypoint_gaussian_maps(kps, n, stride, sigma)
        kom = keypoint_offset_map(kps, n, stride, crop_size)
        for j in range(4):
            jy, jx = np.unravel_index(np.argmax(kgm[j]), kgm[j].shape)
            assert (jx, jy) == tuple(_nearest_cell(kps[j], stride, n))
        d = decode(bgm, ltrb, kgm, kom, stride, crop_size)
        np.testing.assert_allclose(d.box_xyxy, box, atol=0.5)
        np.testing.assert_allclose(d.keypoints[:, :2], kps, atol=0.5)
        assert 0.0 < d.box_score <= 1.0
        assert d.keypoints.shape == (4, 3)
        assert np.all((d.keypoints[:, 2] > 0) & (d.keypoints[:, 2] <= 1))


def test_decode_scores_clipped():
    n, stride, s = 4, 16, 64
    bgm = np.zeros((n, n), np.float32)
    bgm[2, 3] = 3.5
    kgm = -np.ones((2, n, n), np.float32)
    kgm[0, 1, 1] = 7.0
    ltrb = np.full((4, n, n), 0.1, np.float32)
    kom = np.zeros((4, n, n), np.float32)
    d = decode(bgm, ltrb, kgm, kom, stride, s)
    assert d.box_score == 1.0
    # box read at the argmax cell (jy=2, jx=3): centre (56, 40), +-6.4 px
    np.testing.assert_allclose(d.box_xyxy, [56 - 6.4, 40 - 6.4, 56 + 6.4, 40 + 6.4], atol=1e-4)
    np.testing.assert_allclose(d.keypoints[:, 2], [1.0, 0.0])
    np.testing.assert_allclose(d.keypoints[0, :2], [24, 24])
    d2 = decode(-bgm, ltrb, kgm, kom, stride, s)
    assert d2.box_score == 0.0


@pytest.mark.parametrize("kp_decoder", ["offset", "vote"])
def test_decode_batch_is_decode_row_by_row(kp_decoder):
    """Every row of the batched decoding equals decode() of that target exactly, ties,
    border maxima, negative and all-zero keypoint maps included."""
    rng = np.random.default_rng(3)
    n, k, h, h2 = 5, 4, 12, 24
    bgm = rng.random((n, h, h)).astype(np.float32)
    bgm[1] = 0.5  # a tie everywhere: the first cell, as np.argmax
    bgm[2, 0, h - 1] = 2.0  # a border maximum, score clipped
    ltrb = rng.random((n, 4, h, h)).astype(np.float32) * 0.3
    kgm = rng.normal(size=(n, k, h2, h2)).astype(np.float32)
    kgm[3, 1] = 0.0  # vote weights sum to 0: the maximum's own prediction
    kgm[4, 2] = -1.0  # negative everywhere: clipped weights, score 0
    kgm[0, 0, 0, 0] = 9.0  # a corner maximum (neighbours outside the map)
    kom = rng.normal(size=(n, 2 * k, h2, h2)).astype(np.float32) * 0.05
    boxes, scores, kps = decode_batch(bgm, ltrb, kgm, kom, 16, 192, kp_decoder)
    for i in range(n):
        d = decode(bgm[i], ltrb[i], kgm[i], kom[i], 16, 192, kp_decoder)
        assert np.array_equal(boxes[i], d.box_xyxy)
        assert float(scores[i]) == d.box_score
        assert np.array_equal(kps[i], d.keypoints)
    with pytest.raises(ValueError):
        decode_batch(bgm, ltrb, kgm, kom, 16, 192, "nearest")
