"""Auto-init: synthetic videos (polarity, resting animals, errors) and the real data."""

from __future__ import annotations

import functools
from pathlib import Path

import cv2
import numpy as np
import pytest
from steptrack.autoinit import targets as ai
from steptrack.errors import InputError
from steptrack.geometry import box_from_keypoints, box_iou, xywh_to_xyxy

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
FLY_VIDEO = DATA / "flies" / "20190128_113421.120s.mp4"
FLY_SLP = DATA / "flies" / "20190128_113421.120s.predictions.slp"
OPENFIELD = DATA / "openfield" / "videos" / "m3v1mp4.mp4"

W, H, N = 200, 150, 100


def _centres(i: int) -> list[tuple[float, float]]:
    """Animal A rests at (50, 45) for 80% of the video, then walks; B walks in a circle."""
    a = (50.0, 45.0) if i < 80 else (50.0 + 6.0 * (i - 79), 45.0)
    ang = 2 * np.pi * i / N
    b = (120.0 + 35.0 * np.cos(ang), 90.0 + 35.0 * np.sin(ang))
    return [a, b]


def _write_video(path: Path, bright_animals: bool) -> Path:
    rng = np.random.default_rng(0)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (W, H))
    if not vw.isOpened():
        pytest.skip("no MJPG video writer")
    yy, xx = np.mgrid[0:H, 0:W]
    texture = 8.0 * np.sin(xx / 7.0) * np.cos(yy / 9.0)
    for i in range(N):
        img = 190.0 + texture + rng.normal(0, 3, (H, W))
        for cx, cy in _centres(i):
            inside = ((xx - cx) / 14.0) ** 2 + ((yy - cy) / 7.0) ** 2 <= 1.0
            img[inside] = 40.0
        if bright_animals:
            img = 255.0 - img
        frame = np.clip(img, 0, 255).astype(np.uint8)
        vw.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
    vw.release()
    return path


def _true_boxes(i: int) -> np.ndarray:
    return np.array([[cx - 14, cy - 7, cx + 14, cy + 7] for cx, cy in _centres(i)])


@pytest.mark.parametrize("bright", [False, True])
def test_synthetic_resting_animal_both_polarities(tmp_path: Path, bright: bool):
    video = _write_video(tmp_path / "v.avi", bright)
    boxes = xywh_to_xyxy(ai.find_targets(str(video), 2, init_frame=0, sample_frames=40))
    assert boxes.shape == (2, 4)
    for t in _true_boxes(0):
        # the found box is the padded keypoint-extent box of the blob: it holds the animal
        best = max(boxes, key=lambda b: box_iou(b, t))
        assert best[0] <= t[0] + 1 and best[1] <= t[1] + 1
        assert best[2] >= t[2] - 1 and best[3] >= t[3] - 1
        assert (best[2] - best[0]) < 3 * (t[2] - t[0])
    # polarity is found either way
    stack, _, _ = ai.sample_video_frames(video, 20)
    assert ai.estimate_polarity(stack) == (1 if bright else -1)


def test_synthetic_too_few_and_bad_args(tmp_path: Path):
    video = _write_video(tmp_path / "v.avi", False)
    with pytest.raises(InputError, match="found 2 animal"):
        ai.find_targets(str(video), 3, init_frame=10, sample_frames=30)
    with pytest.raises(InputError, match="outside"):
        ai.find_targets(str(video), 1, init_frame=N + 5)
    with pytest.raises(InputError, match="not found"):
        ai.find_targets(str(tmp_path / "none.mp4"), 1)
    with pytest.raises(InputError, match="at least one"):
        ai.find_targets(str(video), 0)


def test_touching_animals_split_with_typical_area():
    mask = np.zeros((100, 160), np.uint8)
    cv2.ellipse(mask, (60, 50), (20, 10), 0, 0, 360, 1, -1)
    cv2.ellipse(mask, (95, 50), (20, 10), 0, 0, 360, 1, -1)  # touching the first
    single = float(np.pi * 20 * 10)
    assert len(ai.find_blobs(mask, 2)) == 1
    blobs = ai.find_blobs(mask, 2, typical_area=single)
    assert len(blobs) == 2
    xs = sorted(b.centroid[0] for b in blobs)
    assert xs[0] == pytest.approx(60, abs=6) and xs[1] == pytest.approx(95, abs=6)
    # a blob not much larger than one animal is not split
    assert len(ai.find_blobs(mask, 2, typical_area=single * 1.5)) == 1


def test_blob_to_box_rule():
    box = ai.blob_to_box(np.array([10.0, 10.0, 110.0, 60.0]), scale=1.0)
    # extent 100 x 50, pad max(10%, 8) per side -> 10 and 8
    np.testing.assert_allclose(box, [0, 2, 120, 68])
    box = ai.blob_to_box(np.array([0.0, 0.0, 10.0, 10.0]), scale=2.0)
    np.testing.assert_allclose(box, [-13, -13, 23, 23])


@functools.lru_cache(maxsize=1)
def _fly_label_boxes() -> dict[int, list[np.ndarray]]:
    from steptrack.labels.readers import read_slp

    pose = read_slp(FLY_SLP)
    return {
        lf.frame_index: [box_from_keypoints(i.keypoints) for i in lf.instances]
        for lf in pose.frames
    }


@pytest.mark.slow
@pytest.mark.usefixtures("shared_data")
@pytest.mark.parametrize("frame", [0, 500, 1500, 2700])
def test_flies_found_on_init_frames(frame: int):
    labels = _fly_label_boxes()[frame]
    boxes = xywh_to_xyxy(ai.find_targets(str(FLY_VIDEO), 2, init_frame=frame))
    for lab in labels:
        assert max(box_iou(b, lab) for b in boxes) >= 0.5


@pytest.mark.slow
@pytest.mark.usefixtures("shared_data")
def test_blob_scale_measurement_matches_constant():
    from steptrack.labels.readers import read_slp

    pose = read_slp(FLY_SLP)
    kp = {lf.frame_index: np.stack([i.keypoints for i in lf.instances]) for lf in pose.frames}
    sub = {f: kp[f] for f in range(0, 2400, 240)}  # 10 training frames
    scale, log_sd, n = ai.measure_blob_scale(FLY_VIDEO, sub, sample_frames=30)
    assert n >= 16
    assert scale == pytest.approx(ai.BLOB_TO_KEYPOINT_SCALE, rel=0.1)
    assert log_sd < 0.15


@pytest.mark.slow
@pytest.mark.usefixtures("shared_data")
def test_openfield_mouse():
    (box,) = xywh_to_xyxy(ai.find_targets(str(OPENFIELD), 1, init_frame=0))
    # checked by eye on frame 0: head near (80, 95), tail base near (165, 165)
    for x, y in [(80, 95), (165, 165)]:
        assert box[0] <= x <= box[2] and box[1] <= y <= box[3]
    assert (box[2] - box[0]) * (box[3] - box[1]) < 0.15 * 640 * 480
