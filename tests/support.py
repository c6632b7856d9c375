"""Test helpers: where the real data is, and small readers for it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FLY_VIDEO = DATA / "flies" / "20190128_113421.120s.mp4"
FLY_SLP = DATA / "flies" / "20190128_113421.120s.predictions.slp"
OPENFIELD = DATA / "openfield"

#: A tiny network and optimiser for training tests (a 32-wide model, batches of 2).
TINY = """
[model]
d_model = 32
ffn_dim = 64
tower_width = 16
omra_map_width = 8
gmsp_width = 16

[optim]
batch_size = 2
val_samples = 2
warmup_steps = 1
log_every = 1
checkpoint_every = 5
threads = 1
"""


def fly_boxes_xywh(labels: np.ndarray, frame: int) -> np.ndarray:
    """Both flies' keypoint-extent boxes (the training box rule) as x, y, w, h."""
    from steptrack.geometry import box_from_keypoints, xyxy_to_xywh

    return np.stack([xyxy_to_xywh(box_from_keypoints(labels[frame, t])) for t in range(2)])


def read_frames(path: Path, start: int, n: int) -> list[np.ndarray]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    frames = []
    for _ in range(n):
        ok, f = cap.read()
        assert ok
        frames.append(f)
    cap.release()
    return frames
