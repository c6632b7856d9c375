"""Stale boxes on a stream: ``steptrack live tcp://...`` joins a running stream (ffmpeg on
127.0.0.1 serving a still frame of the fly clip, lossless H.264 in MPEG-TS, so every frame
it sends shows the flies where the clip's first frame does, whenever live joins). Boxes on
empty arena are refused on the first frame with one line naming the target and pointing to
``--init auto`` and the status page, exit 2, nothing left behind; the clip's boxes pass
and are tracked; ``--no-box-check`` starts anyway."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from .live_support import BOXES, CLIP, ROOT, read_rows
from .test_live_stream import ffmpeg, free_port

EMPTY = [[150.0, 330.0, 128.0, 84.0], [600.0, 400.0, 92.0, 140.0]]  # arena, no fly near


@pytest.fixture(scope="module")
def still(tmp_path_factory) -> Path:
    """The clip's first frame as a PNG, by ``steptrack grab``."""
    png = tmp_path_factory.mktemp("still") / "frame0.png"
    cmd = [sys.executable, "-m", "steptrack.cli", "grab", str(CLIP), str(png)]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, timeout=120)
    return png


def serve_still(png: Path, port: int) -> subprocess.Popen:
    cmd = [ffmpeg(), "-hide_banner", "-loglevel", "error", "-re", "-loop", "1", "-framerate",
           "25", "-i", str(png), "-c:v", "libx264", "-qp", "0", "-preset", "ultrafast",
           "-tune", "zerolatency", "-pix_fmt", "yuv420p", "-g", "10", "-f", "mpegts",
           f"tcp://127.0.0.1:{port}?listen=1"]  # fmt: skip
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL)


def join(png: Path, out: Path, boxes: list, *extra: str) -> subprocess.CompletedProcess:
    """``steptrack live`` on the still stream for 2 s with these boxes."""
    out.parent.mkdir(parents=True, exist_ok=True)
    (out.parent / "boxes.json").write_text(json.dumps(boxes))
    port = free_port()
    server = serve_still(png, port)
    try:
        cmd = [sys.executable, "-m", "steptrack.cli", "live", f"tcp://127.0.0.1:{port}",
               "--wait-for-source", "--boxes", str(out.parent / "boxes.json"), "--out",
               str(out), "--quiet", "--duration", "2s", *extra]  # fmt: skip
        return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    finally:
        server.kill()
        server.wait()


def clip_boxes() -> list:
    return json.loads(BOXES.read_text())


def test_stale_boxes_on_a_stream_are_refused(still, tmp_path):
    boxes = clip_boxes()
    boxes[1]["box"] = EMPTY[1]  # fly1's box on empty arena: fly0's is right
    out = tmp_path / "run"
    p = join(still, out, boxes)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("steptrack: error: frame 0: "), p.stderr
    assert "target(s) fly1 (box score 0." in lines[0] and "fly0" not in lines[0]
    assert "--init auto --targets 2" in lines[0] and "--init page --serve" in lines[0]
    assert not out.exists()  # the run made the folder, and took it away again


def test_boxes_on_empty_arena_are_refused_and_good_boxes_pass(still, tmp_path):
    empty = [{"id": f"fly{i}", "box": b} for i, b in enumerate(EMPTY)]
    p = join(still, tmp_path / "a" / "run", empty)
    assert p.returncode == 2 and "target(s) fly0 (box score" in p.stderr, p.stderr
    assert "fly1 (box score" in p.stderr
    out = tmp_path / "b" / "run"
    p = join(still, out, clip_boxes())
    assert p.returncode == 0, p.stderr
    rows = read_rows(sorted(out.glob("*.tracks.csv")))
    tracked = [r for r in rows if r["dropped"] == "0" and r["gap"] == "0"]
    assert {r["target"] for r in tracked} == {"fly0", "fly1"}
    assert all(r["lost"] == "0" for r in tracked), "the flies stand still: never lost"
    forced = tmp_path / "c" / "run"
    p = join(still, forced, empty, "--no-box-check")
    assert p.returncode == 0, p.stderr
    assert sorted(forced.glob("*.tracks.csv"))
