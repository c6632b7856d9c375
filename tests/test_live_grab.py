"""``steptrack grab SOURCE frame.png``: the frame of a video file, of a real TCP stream
(ffmpeg on 127.0.0.1; lossless, so the frame is one of the clip's, found by its pixels),
written whole as a PNG; one line and exit 2 for a source that does not open; an existing
path replaced only with ``--overwrite`` and only when ``steptrack grab`` wrote it."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from .live_support import CLIP, ROOT
from .support import read_frames
from .test_live_stream import free_port, serve


def grab(*args: object) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "steptrack.cli", "grab", *map(str, args)]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_grab_a_file_frame_is_the_clips(tmp_path):
    frames = read_frames(CLIP, 0, 4)
    out = tmp_path / "f.png"
    p = grab(CLIP, out)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == f"{out}: 784x800 frame of {CLIP}"
    assert np.array_equal(cv2.imread(str(out)), frames[0])  # PNG: lossless
    p = grab(CLIP, out, "--skip", 3, "--overwrite")
    assert p.returncode == 0, p.stderr
    assert np.array_equal(cv2.imread(str(out)), frames[3])
    assert os.listdir(tmp_path) == ["f.png"]  # no temp left behind


def test_grab_a_stream(tmp_path):
    port = free_port()
    server = serve(port)
    try:
        out = tmp_path / "s.png"
        p = grab(f"tcp://127.0.0.1:{port}", out, "--timeout", 20)
    finally:
        server.kill()
        server.wait()
    assert p.returncode == 0, p.stderr
    clip = {hashlib.md5(f.tobytes()).hexdigest() for f in read_frames(CLIP, 0, 150)}
    assert hashlib.md5(cv2.imread(str(out)).tobytes()).hexdigest() in clip


@pytest.mark.parametrize("source, what", [
    ("{tmp}/missing.mp4", "cannot open this file"),
    ("tcp://127.0.0.1:{port}", "cannot open this stream"),
    ("/dev/video97", "cannot open this camera"),
])  # fmt: skip
def test_a_source_that_does_not_open_is_one_line(tmp_path, source, what):
    src = source.format(tmp=tmp_path, port=free_port())
    p = grab(src, tmp_path / "x.png", "--timeout", 2)
    assert p.returncode == 2
    assert p.stderr.splitlines() == [f"steptrack: error: {src}: {what}"], p.stderr
    assert not (tmp_path / "x.png").exists()


def test_existing_outputs_rule(tmp_path):
    mine = tmp_path / "mine.png"
    cv2.imwrite(str(mine), np.zeros((8, 8, 3), np.uint8))  # a PNG steptrack did not write
    before = mine.read_bytes()
    p = grab(CLIP, mine, "--overwrite")
    assert p.returncode == 2 and "is not a steptrack grabbed frame" in p.stderr, p.stderr
    assert mine.read_bytes() == before
    out = tmp_path / "f.png"
    assert grab(CLIP, out).returncode == 0
    first = out.read_bytes()
    p = grab(CLIP, out, "--skip", 1)
    assert p.returncode == 2 and "pass --overwrite" in p.stderr, p.stderr
    assert out.read_bytes() == first
    p = grab(CLIP, tmp_path / "f.jpg")
    assert p.returncode == 2 and "ending in .png" in p.stderr
    p = grab(CLIP, tmp_path / "g.png", "--skip", 1000)  # the clip has 150 frames
    assert p.returncode == 2 and "gave 150 frame(s), fewer than --skip 1000 + 1" in p.stderr, (
        p.stderr
    )
    assert not (tmp_path / "g.png").exists()
