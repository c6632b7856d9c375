"""VideoReader: files, image folders, failed decodes and up-front errors."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from steptrack.errors import InputError
from steptrack.io.video import VideoReader, list_images, read_frame

W, H, N = 64, 48, 30


def _frame(i: int) -> np.ndarray:
    f = np.zeros((H, W, 3), np.uint8)
    f[:, :, 0] = (i * 8) % 256
    f[:, :, 1] = 100
    cv2.putText(f, str(i), (4, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
    return f


def _level(frame: np.ndarray) -> int:
    """Recover the frame number from the blue level of a corner (lossy codecs)."""
    return int(round(float(np.median(frame[40:, 50:, 0])) / 8))


@pytest.fixture(scope="module")
def avi(tmp_path_factory) -> str:
    p = tmp_path_factory.mktemp("vid") / "syn.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 25, (W, H))
    assert w.isOpened()
    for i in range(N):
        w.write(_frame(i))
    w.release()
    return str(p)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("imgs")
    for i in [0, 1, 2, 10, 11]:  # natural order: img2 before img10
        cv2.imwrite(str(d / f"img{i}.png"), _frame(i))
    (d / "notes.txt").write_text("not an image")
    return d


def test_file_properties_and_order(avi):
    with VideoReader(avi) as r:
        assert (r.width, r.height, r.fps, r.frame_count) == (W, H, 25.0, N)
        items = list(r)
    assert [i for i, _ in items] == list(range(N))
    assert all(f is not None and f.dtype == np.uint8 and f.shape == (H, W, 3) for _, f in items)
    assert [_level(f) for _, f in items] == list(range(N))


@pytest.mark.parametrize("prefetch", [0, 3])
def test_start_and_max_frames(avi, prefetch):
    with VideoReader(avi, start_frame=7, max_frames=5, prefetch=prefetch) as r:
        assert r.expected_frames == 5
        items = list(r)
    assert [i for i, _ in items] == [7, 8, 9, 10, 11]
    assert [_level(f) for _, f in items] == [7, 8, 9, 10, 11]


def test_read_frame(avi):
    assert _level(read_frame(avi, 13)) == 13


def test_close_early_stops_thread(avi):
    r = VideoReader(avi, prefetch=2)
    it = iter(r)
    next(it)
    r.close()
    assert r._thread is None


def test_folder_natural_order_and_bad_image(folder):
    assert [p.name for p in list_images(folder)] == [
        "img0.png",
        "img1.png",
        "img2.png",
        "img10.png",
        "img11.png",
    ]
    (folder / "img11.png").write_bytes(b"corrupt")
    with VideoReader(folder, fps=30) as r:
        assert (r.width, r.height, r.frame_count, r.fps) == (W, H, 5, 30.0)
        items = list(r)
    assert [i for i, _ in items] == [0, 1, 2, 3, 4]
    assert items[4][1] is None
    assert _level(items[3][1]) == 10
    assert VideoReader(folder).fps is None


def test_mid_file_corruption_reports_none_and_continues(avi, tmp_path):
    data = bytearray(open(avi, "rb").read())
    # Garble the inside of frame 12's JPEG: that read fails, the next ones decode.
    soi = [m.start() for m in re.finditer(b"\xff\xd8\xff", bytes(data))]
    assert len(soi) == N
    data[soi[12] + 100 : soi[12] + 200] = b"\x55" * 100
    bad = tmp_path / "bad.avi"
    bad.write_bytes(bytes(data))
    with VideoReader(bad) as r:
        items = list(r)
    assert [i for i, _ in items] == list(range(N))
    assert items[12][1] is None
    assert r.failed_frames == [12]
    good = [(i, f) for i, f in items if f is not None]
    assert all(f.any() for _, f in good)  # never a substitute zero frame
    assert [_level(f) for _, f in good] == [i for i, _ in good]  # still aligned


def test_errors(tmp_path, avi):
    with pytest.raises(InputError, match="no such file"):
        VideoReader(tmp_path / "missing.mp4")
    txt = tmp_path / "notes.mp4"
    txt.write_text("hello, I am not a video\n")
    with pytest.raises(InputError, match="not a readable video") as e:
        VideoReader(txt)
    assert str(txt) in str(e.value) and "\n" not in str(e.value)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no images"):
        VideoReader(empty)
    with pytest.raises(InputError, match="past the end"):
        VideoReader(avi, start_frame=N + 5)
    with pytest.raises(InputError):
        read_frame(avi, 10_000)
