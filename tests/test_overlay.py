"""Overlay drawing and the overlay video writer."""

from __future__ import annotations

import cv2
import numpy as np
from steptrack.io.overlay import OverlayWriter, draw_frame, placeholder_frame
from steptrack.results import FrameResult, TargetResult


def _result(lost: bool = False) -> FrameResult:
    kp = np.array([[40.0, 40.0, 0.9], [60.0, 50.0, 0.95], [80.0, 60.0, 0.1]])
    return FrameResult(
        0, (TargetResult("a", np.array([20.0, 20.0, 100.0, 90.0]), 0.8, kp, True, lost),)
    )


def test_draw_frame_marks_targets():
    frame = np.full((120, 160, 3), 30, np.uint8)
    img = draw_frame(frame, _result(), 5, edges=[(0, 1), (1, 2)], pcutoff=0.5)
    assert img.shape == frame.shape and (img != frame).any()
    assert (frame == 30).all()  # input untouched
    assert tuple(img[40, 40]) != (30, 30, 30)  # confident keypoint filled
    assert tuple(img[60, 80]) != (30, 30, 30)  # low-confidence keypoint drawn
    big = np.full((600, 800, 3), 30, np.uint8)
    img = draw_frame(big, _result(), 5, pcutoff=0.5)
    assert tuple(img[60, 80]) == (30, 30, 30)  # ...as a hollow ring (centre untouched)
    assert img[60, 74:87].max() > 30
    lost = draw_frame(frame, _result(lost=True), 5)
    edge = lost[22:88, 19:22].astype(int)  # left box edge
    red = (edge[..., 2] > 120) & (edge[..., 0] < 80) & (edge[..., 1] < 80)
    assert red.any() and not red.any(axis=1).all()  # red, with gaps (dashed)
    assert draw_frame(frame, None, 3).shape == frame.shape
    assert placeholder_frame(160, 120, 9).shape == (120, 160, 3)


def test_overlay_writer_reopens(tmp_path):
    out = tmp_path / "ov.mp4"
    frame = np.full((120, 160, 3), 30, np.uint8)
    with OverlayWriter(out, 25, (160, 120)) as w:
        for i in range(12):
            w.write(draw_frame(frame, _result(), i))
    assert w.path.exists()
    assert not any(".partial" in p.name for p in tmp_path.iterdir())
    cap = cv2.VideoCapture(str(w.path))
    n = 0
    while True:
        ok, f = cap.read()
        if not ok:
            break
        assert f.shape == (120, 160, 3)
        n += 1
    assert n == 12


def test_overlay_failure_removes_temp(tmp_path):
    w = OverlayWriter(tmp_path / "ov.avi", None, (64, 48))
    assert w.fourcc == "MJPG"
    w.write(np.zeros((48, 64, 3), np.uint8))
    w.close(success=False)
    assert list(tmp_path.iterdir()) == []
