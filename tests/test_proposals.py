"""Static-camera proposals (steptrack.autoinit.proposals): blobs of the auto-init background model,
refused on a moving camera; ``steptrack track --static-camera`` end to end on the demo clip."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from steptrack.autoinit.proposals import BlobProposer
from steptrack.errors import InputError

from .support import ROOT


def _video(path, frames) -> str:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (w, h))
    for f in frames:
        vw.write(f)
    vw.release()
    return str(path)


def _blobs_moving(n=40, size=(160, 120)):
    out = []
    for t in range(n):
        f = np.full((size[1], size[0], 3), 30, np.uint8)
        cv2.circle(f, (20 + 3 * t, 40), 8, (220, 220, 220), -1)
        cv2.circle(f, (140 - 2 * t, 90), 8, (220, 220, 220), -1)
        out.append(f)
    return out


def test_blob_proposer_finds_the_moving_animals(tmp_path):
    frames = _blobs_moving()
    prop = BlobProposer.from_video(_video(tmp_path / "static.avi", frames))
    boxes = prop(frames[10])
    assert boxes.shape == (2, 4)
    centres = np.sort((boxes[:, :2] + boxes[:, 2:]) / 2, axis=0)
    np.testing.assert_allclose(centres, [[50, 40], [120, 90]], atol=3)
    empty = np.full_like(frames[0], 30)
    assert prop(empty).shape == (0, 4)


def test_blob_proposer_refuses_a_moving_camera(tmp_path):
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 255, (120, 400), np.uint8)
    texture = cv2.GaussianBlur(texture, (5, 5), 0)
    frames = [np.repeat(texture[:, 5 * t : 5 * t + 160, None], 3, axis=2) for t in range(40)]
    with pytest.raises(InputError, match="does not look static"):
        BlobProposer.from_video(_video(tmp_path / "pan.avi", frames))


def test_track_static_camera_on_the_demo_clip(tmp_path):
    video = ROOT / "runtime" / "data" / "demo_flies.mp4"
    boxes = ROOT / "runtime" / "data" / "demo_flies_boxes.json"
    out = tmp_path / "t.csv"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "steptrack.cli",
            "track",
            str(video),
            "--boxes",
            str(boxes),
            "--static-camera",
            "--max-frames",
            "8",
            "--threads",
            "2",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "static camera" in r.stderr and "re-acquired 0 time(s)" in r.stderr
    head = out.read_text().splitlines()[0].split(",")
    assert head[9:11] == ["decode_failed", "reacquired"]
    assert len(json.loads(boxes.read_text())) == 2
