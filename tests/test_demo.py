"""``steptrack demo``: the bundled sample clip tracks with the default bundle."""

from __future__ import annotations

import json
from importlib import resources

import cv2
import numpy as np
from steptrack import cli
from steptrack.data import DEMO_BOXES, DEMO_VIDEO
from steptrack.io.tracks_read import read_tracks

FRAMES = 150


def test_sample_clip_is_small_and_documented():
    data = resources.files("steptrack.data")
    with resources.as_file(data / DEMO_VIDEO) as p:
        assert p.stat().st_size <= 3_000_000
        cap = cv2.VideoCapture(str(p))
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES
        cap.release()
    boxes = json.loads((data / DEMO_BOXES).read_text())
    assert [b["id"] for b in boxes] == ["fly0", "fly1"]
    readme = (data / "README.md").read_text()
    assert "Clear BSD" in readme and "make_demo_clip.py" in readme


def test_demo_writes_tracks_and_overlay(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "demo.overlay.mp4",
        "demo.tracks.csv",
        "demo.tracks.csv.run.json",
    ]  # its run record
    assert capsys.readouterr().err == ""  # --quiet: no bar, no summary
    t = read_tracks(out / "demo.tracks.csv")
    assert t.frames.tolist() == list(range(FRAMES)) and t.target_ids == ["fly0", "fly1"]
    assert t.keypoints.shape == (FRAMES, 2, 13, 3)
    assert not t.decode_failed.any() and not t.lost.any()
    assert np.isfinite(t.boxes).all() and (t.box_score > 0.3).all()
    # the two flies stay apart: the boxes never collapse onto one animal
    c = (t.boxes[..., :2] + t.boxes[..., 2:]) / 2
    assert (np.linalg.norm(c[:, 0] - c[:, 1], axis=-1) > 100).all()
    cap = cv2.VideoCapture(str(out / "demo.overlay.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.shape[:2] == (800, 784)
