"""Geometry: box conventions, keypoint boxes, IoU, the search crop and its exact affine."""

from __future__ import annotations

import numpy as np
import pytest
from steptrack.geometry import (
    Crop,
    box_from_keypoints,
    box_iou,
    search_crop,
    warp_crop,
    xywh_to_xyxy,
    xyxy_center_size,
    xyxy_to_xywh,
)


def test_xywh_xyxy_hand_and_round_trip():
    assert np.array_equal(xywh_to_xyxy([10, 20, 30, 40]), [10, 20, 40, 60])
    assert np.array_equal(xyxy_to_xywh([10, 20, 40, 60]), [10, 20, 30, 40])
    rng = np.random.default_rng(0)
    b = rng.uniform(-50, 500, (3, 5, 4))
    b[..., 2:] = np.abs(b[..., 2:]) + 1
    assert xywh_to_xyxy(b).shape == (3, 5, 4)
    np.testing.assert_allclose(xyxy_to_xywh(xywh_to_xyxy(b)), b, atol=1e-9)


def test_box_from_keypoints_pad_and_min_pad():
    kps = np.array([[10.0, 20.0], [110.0, 60.0], [np.nan, np.nan], [60.0, np.nan]])
    # extent (100, 40): x pad = 10% of 100 = 10; y pad = max(4, 8) = 8; NaN rows ignored
    np.testing.assert_allclose(box_from_keypoints(kps), [0.0, 12.0, 120.0, 68.0])
    # a single visible keypoint: min pad 8 px on every side
    np.testing.assert_allclose(box_from_keypoints([[50.0, 50.0]]), [42, 42, 58, 58])
    # a third column (scores) is ignored
    np.testing.assert_allclose(box_from_keypoints([[50.0, 50.0, 0.3]]), [42, 42, 58, 58])


def test_box_from_keypoints_all_nan():
    out = box_from_keypoints(np.full((5, 2), np.nan))
    assert out.shape == (4,) and np.all(np.isnan(out))


@pytest.mark.parametrize(
    "a,b,expected",
    [
        ([0, 0, 10, 10], [20, 20, 30, 30], 0.0),  # disjoint
        ([0, 0, 10, 10], [10, 0, 20, 10], 0.0),  # touching edges
        ([0, 0, 10, 10], [0, 0, 20, 20], 100 / 400),  # nested
        ([0, 0, 10, 10], [5, 0, 15, 10], 50 / 150),  # half overlap
        ([0, 0, 10, 10], [0, 0, 10, 10], 1.0),
        ([0, 0, 10, 10], [np.nan, 0, 10, 10], 0.0),
        ([0, 0, 0, 10], [0, 0, 0, 10], 0.0),  # empty boxes
    ],
)
def test_box_iou_hand_cases(a, b, expected):
    assert float(box_iou(np.array(a, float), np.array(b, float))) == pytest.approx(expected)
    assert float(box_iou(np.array(b, float), np.array(a, float))) == pytest.approx(expected)


def test_box_iou_broadcasts():
    a = np.array([[0, 0, 10, 10]], float)
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [np.nan] * 4])
    np.testing.assert_allclose(box_iou(a, b), [1.0, 1 / 3, 0.0])


def test_crop_round_trip_and_matrix():
    crop = Crop(origin=(12.5, -7.25), scale=1.7, size=64)
    rng = np.random.default_rng(1)
    p = rng.uniform(-100, 300, (10, 2))
    np.testing.assert_allclose(crop.to_image(crop.to_crop(p)), p, atol=1e-9)
    np.testing.assert_allclose(crop.to_crop([12.5, -7.25]), [0, 0])
    np.testing.assert_allclose(crop.to_crop([13.5, -6.25]), [1.7, 1.7])
    # the 2x3 matrix agrees with to_crop
    m = crop.matrix
    np.testing.assert_allclose(p @ m[:, :2].T + m[:, 2], crop.to_crop(p), atol=1e-9)
    box = np.array([20.0, 30.0, 60.0, 90.0])
    np.testing.assert_allclose(crop.box_to_image(crop.box_to_crop(box)), box, atol=1e-9)
    np.testing.assert_allclose(crop.box_to_crop(box)[:2], crop.to_crop(box[:2]))


def test_search_crop_side_and_centre():
    center, size = np.array([100.0, 50.0]), np.array([20.0, 80.0])
    crop = search_crop(center, size, 2.0, 64)
    side = 2.0 * np.sqrt(20.0 * 80.0)  # 80
    assert crop.size == 64
    assert crop.scale == pytest.approx(64 / side)
    np.testing.assert_allclose(crop.origin, [100 - side / 2, 50 - side / 2])
    np.testing.assert_allclose(crop.to_crop(center), [32.0, 32.0])
    # the box edges land where the factor says: w = 20 px -> 20 * 64 / 80 = 16 crop px
    b = crop.box_to_crop(np.array([90.0, 10.0, 110.0, 90.0]))
    np.testing.assert_allclose(b[2] - b[0], 16.0)
    np.testing.assert_allclose(b[3] - b[1], 64.0)
    c5 = search_crop(center, size, 5.0, 288)
    assert c5.scale == pytest.approx(288 / (5.0 * 40.0))


def test_warp_crop_integer_translation_is_exact():
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    crop = Crop(origin=(3.0, 5.0), scale=1.0, size=16)
    out = warp_crop(img, crop)
    assert out.shape == (16, 16, 3) and out.dtype == np.float32
    np.testing.assert_array_equal(out, img[5:21, 3:19])


def test_warp_crop_matches_full_image_warp_and_is_continuous():
    """The patch-based float crop equals OpenCV's whole-image warp (up to uint8 rounding),
    also across the border, and a tiny shift of the crop changes it only a tiny bit."""
    import cv2

    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8), (7, 7), 2)
    for origin, scale in (((10.3, 20.7), 1.37), ((-15.2, 80.1), 0.61), ((140.5, -9.9), 2.2)):
        crop = Crop(origin=origin, scale=scale, size=48)
        ref = cv2.warpAffine(
            img,
            crop.matrix,
            (48, 48),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(9, 9, 9),
        )
        out = warp_crop(img, crop, 9.0)
        assert np.abs(out - ref.astype(np.float32)).max() <= 1.0
        nudged = warp_crop(img, Crop((origin[0] + 1e-4, origin[1]), scale, 48), 9.0)
        assert np.abs(nudged - out).max() < 0.05


def _bright_point_image(h, w, x, y, value=255):
    img = np.zeros((h, w, 3), np.uint8)
    img[y, x] = value
    return img


@pytest.mark.parametrize(
    "point,center,size,factor",
    [
        ((70, 40), (64.0, 48.0), (30.0, 30.0), 2.0),  # upsampling, inside the image
        ((33, 81), (40.3, 70.9), (50.0, 20.0), 2.0),
        ((100, 10), (90.0, 20.0), (60.0, 60.0), 1.2),  # mild downsampling
        ((0, 0), (0.0, 0.0), (20.0, 20.0), 2.0),  # target at the image corner
        ((127, 95), (127.0, 95.0), (16.0, 24.0), 2.0),  # opposite corner
    ],
)
def test_warp_crop_point_lands_at_to_crop(point, center, size, factor):
    h, w = 96, 128
    img = _bright_point_image(h, w, *point)
    crop = search_crop(np.array(center), np.array(size), factor, 64)
    out = warp_crop(img, crop, border_value=0.0)
    g = out[..., 0].astype(float)
    assert g.max() > 0
    iy, ix = np.unravel_index(np.argmax(g), g.shape)
    expected = crop.to_crop(np.array(point, float))
    assert abs(ix - expected[0]) <= 1.0 and abs(iy - expected[1]) <= 1.0


def test_warp_crop_pads_outside_the_image():
    h, w = 96, 128
    img = _bright_point_image(h, w, 0, 0)
    img[1:, 1:] = 10
    crop = search_crop(np.array([0.0, 0.0]), np.array([20.0, 20.0]), 2.0, 64)
    out = warp_crop(img, crop, border_value=(77, 88, 99))
    # crop pixels that map well outside the image (x < -1 or y < -1) hold the padding
    uu, vv = np.meshgrid(np.arange(64), np.arange(64))
    pts = crop.to_image(np.stack([uu, vv], -1).astype(float))
    outside = (pts[..., 0] < -1.0) | (pts[..., 1] < -1.0)
    inside = (pts[..., 0] > 1.0) & (pts[..., 1] > 1.0)
    assert outside.any() and inside.any()
    np.testing.assert_array_equal(out[outside], np.broadcast_to([77, 88, 99], out[outside].shape))
    assert np.all(out[inside] == 10)
    # the corner pixel is the brightest and is where to_crop puts it
    g = out[..., 0].astype(float)
    iy, ix = np.unravel_index(np.argmax(g), g.shape)
    e = crop.to_crop(np.array([0.0, 0.0]))
    assert abs(ix - e[0]) <= 1.0 and abs(iy - e[1]) <= 1.0
    np.testing.assert_allclose(e, [32.0, 32.0])


def test_xyxy_center_size():
    c, s = xyxy_center_size(np.array([10.0, 20.0, 50.0, 80.0]))
    np.testing.assert_allclose(c, [30, 50])
    np.testing.assert_allclose(s, [40, 60])


def test_warp_crop_into_a_batch_row_is_the_same_crop():
    """out=: the crop is written into the given row (wholly outside too), equal to a new one."""
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    crops = [
        search_crop(np.array([30.3, 20.7]), np.array([14.0, 9.0]), 2.0, 24),
        search_crop(np.array([2.0, 58.0]), np.array([20.0, 20.0]), 2.0, 24),  # over a corner
        search_crop(np.array([500.0, 500.0]), np.array([10.0, 10.0]), 2.0, 24),  # outside
    ]
    batch = np.full((3, 24, 24, 3), -1.0, np.float32)
    for c, row in zip(crops, batch):
        assert warp_crop(img, c, (1.0, 2.0, 3.0), out=row) is row
    for c, row in zip(crops, batch):
        assert np.array_equal(row, warp_crop(img, c, (1.0, 2.0, 3.0)))
    with pytest.raises(ValueError):
        warp_crop(img, crops[0], out=np.zeros((24, 24, 3), np.float64))
