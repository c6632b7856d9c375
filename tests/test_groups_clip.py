"""benchmarks/groups_clip.py: the four-fly clip's frames and labels are transformed alike."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest

from .support import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import groups_clip as G  # noqa: E402

W, H, N = 40, 30, 8


def dot(k: int) -> tuple[int, int]:
    """Where frame k of the test video has its bright square (x, y)."""
    return 4 + 3 * k, 5 + 2 * k


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "dots.avi"
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (W, H))
    assert out.isOpened()
    for k in range(N):
        f = np.zeros((H, W, 3), np.uint8)
        x, y = dot(k)
        f[y - 1 : y + 2, x - 1 : x + 2] = 255
        out.write(f)
    out.release()
    return path


def bright(img: np.ndarray) -> set[tuple[int, int]]:
    """Centres (x, y) of the bright squares of a frame."""
    n, _, _, c = cv2.connectedComponentsWithStats((img[..., 0] > 128).astype(np.uint8))
    return {(round(x), round(y)) for x, y in c[1:n]}


def test_partner_plays_the_split_backwards():
    split = range(2400, 3000)
    assert [G.partner(split, t) for t in (2400, 2401, 2999)] == [2999, 2998, 2400]


def test_frames_blend_each_frame_with_its_partner_rotated(video, monkeypatch):
    """Frame k holds its own square and frame N-1-k's rotated, at the points rotate_points
    gives; chunks of 3 frames (not a divisor of 8) meet without a gap."""
    monkeypatch.setattr(G, "CHUNK", 3)
    frames = list(G.frames(range(N), video))
    assert len(frames) == N
    for k, f in enumerate(frames):
        copy = G.rotate_points(np.array(dot(G.partner(range(N), k)), float), W, H)
        assert bright(f) == {dot(k), (int(copy[0]), int(copy[1]))}


def test_blend_keeps_the_lighter_pixel():
    a = np.array([[[10, 10, 10], [200, 200, 200]]], np.uint8)
    b = np.array([[[50, 50, 50], [0, 0, 0]]], np.uint8)  # rotated: [[0], [50]]
    assert G.blend(a, b)[..., 0].tolist() == [[10, 200]]


def test_overlap_frames_counts_touching_boxes():
    far = [[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10], [60, 0, 70, 10]]
    touch = [[0, 0, 10, 10], [20, 0, 30, 10], [5, 5, 15, 15], [60, 0, 70, 10]]
    b = np.array([far, touch, far], float)
    assert G.overlap_frames(b) == {"original_with_copy": 1, "originals": 0, "copies": 0}


def test_the_copies_labels_are_their_source_frames_rotated():
    kp = G.keypoints(range(2400, 3000))
    src = G.load_keypoints()
    assert kp.shape == (600, 4) + src.shape[2:]
    np.testing.assert_array_equal(kp[0, :2], src[2400])
    np.testing.assert_array_equal(kp[0, 2:], 1023 - src[2999])
    np.testing.assert_array_equal(kp[599, 2:], 1023 - src[2400])
