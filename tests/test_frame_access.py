"""One frame-access path: auto-init, the background model and tracking agree on frame F.

The clip is an h264 .mkv whose packets 10-19 the demuxer never delivers (the frames keep
their timestamps), with one bright square moving 1 px right per frame: where the square
is says which frame was read. OpenCV's own seek counts the frames it decoded, so it would
land 10 frames late after the gap.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from .reliability_support import drop_packets, install_fakes

W, H, N, SIDE = 160, 120, 100, 14
DROPPED = list(range(10, 20))


def _square_x(i: int) -> int:
    return 10 + i


def _frame(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    f = np.clip(rng.normal(40, 3, (H, W, 3)), 0, 255).astype(np.uint8)
    f[50 : 50 + SIDE, _square_x(i) : _square_x(i) + SIDE] = 220
    return f


def _centre_x(img: np.ndarray) -> float:
    gray = img.mean(axis=2) if img.ndim == 3 else img
    return float(np.nonzero(gray.max(axis=0) > 130)[0].mean())


@pytest.fixture(scope="module")
def gappy(tmp_path_factory) -> Path:
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    d = tmp_path_factory.mktemp("gap")
    src = d / "sq.mkv"
    subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo",
         "-pix_fmt", "bgr24", "-s", f"{W}x{H}", "-r", "25", "-i", "-", "-c:v", "libx264",
         "-g", "1", "-crf", "10", "-pix_fmt", "yuv420p", str(src)],
        input=b"".join(_frame(i).tobytes() for i in range(N)), check=True, timeout=120,
    )  # fmt: skip
    return drop_packets(src, d / "gap.mkv", DROPPED)


def test_read_frames_numbers_frames_as_tracking_does(gappy):
    from steptrack.io.frames import read_frames
    from steptrack.io.video import VideoReader

    with VideoReader(gappy) as r:
        seen = {i: f for i, f in r if f is not None}
    assert sorted(set(range(N)) - set(seen)) == DROPPED  # the gap, by timestamp
    got = read_frames(gappy, [3, 15, 40, 41, 95, 400])
    assert sorted(got) == [3, 40, 41, 95]  # 15 is missing from the stream, 400 past the end
    for i, img in got.items():
        assert _centre_x(img) == pytest.approx(_square_x(i) + SIDE / 2 - 0.5, abs=1.0), i
        assert np.array_equal(img, seen[i])


def test_background_samples_are_the_numbered_frames(gappy):
    from steptrack.autoinit.background import _sample_file, to_gray
    from steptrack.io.frames import read_frames

    frames = _sample_file(gappy, 12, 40)
    assert 40 in frames and not set(frames) & set(DROPPED)
    ref = read_frames(gappy, frames)
    for i, g in frames.items():
        assert np.array_equal(g, to_gray(ref[i])), i


def test_auto_init_boxes_the_frame_tracking_starts_on(gappy, monkeypatch, tmp_path):
    from steptrack import cli
    from steptrack.io.tracks_read import read_tracks

    made = install_fakes(monkeypatch.setattr, tmp_path / ".bundles")
    monkeypatch.chdir(tmp_path)
    rc = cli.main(
        [
            "track",
            str(gappy),
            "--model",
            "fake",
            "--init",
            "auto",
            "--targets",
            "1",
            "--init-frame",
            "40",
            "--max-frames",
            "5",
            "--out",
            "a.csv",
            "--quiet",
        ]
    )
    assert rc == 0
    t = read_tracks(tmp_path / "a.csv")
    assert t.frames.tolist() == [40, 41, 42, 43, 44]
    (plan_box,) = made[0].job.boxes  # what auto-init found, xywh
    centre = plan_box[0] + plan_box[2] / 2
    assert centre == pytest.approx(_square_x(40) + SIDE / 2, abs=1.5)  # frame 40, not 50
    x1, _, x2, _ = t.boxes[0, 0]  # the fake tracker reports the init box on the first row
    assert (x1 + x2) / 2 == pytest.approx(centre, abs=1e-2)
