"""Real network streams: ffmpeg serves the demo fly clip as lossless H.264 in MPEG-TS over
TCP on 127.0.0.1, and GStreamer's gst-rtsp-server serves it over RTSP (Debian packages;
skipped without them); ``steptrack live tcp://...`` / ``rtsp://...`` tracks it. The server is killed mid-run and
started again: live reconnects, the outage gets ``gap`` rows, and the rows (before and after
the outage) equal an offline Tracker run over exactly the frames it received and tracked
(which source frame each one was is found by its pixels: the stream is lossless). The
restarted server goes on 0.6 s after the last frame received (as a camera that kept
recording would); both flies are then followed again under their own ids.
"""

from __future__ import annotations

import hashlib
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import steptrack
from steptrack.io.boxes import load_boxes_file
from steptrack.live import CaptureConfig, LiveOptions, run_live

from .live_processors import Hasher
from .live_support import BOXES, CLIP, assert_identities, clip_index, read_rows
from .support import read_frames


def ffmpeg() -> str:
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    return imageio_ffmpeg.get_ffmpeg_exe()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(port: int, start: int = 0) -> subprocess.Popen:
    """ffmpeg looping the clip from frame ``start`` at its rate (-re), lossless H.264 (qp 0),
    MPEG-TS, TCP listener."""
    cmd = [ffmpeg(), "-hide_banner", "-loglevel", "error", "-re", "-stream_loop", "-1",
           "-ss", f"{start / 25:.2f}", "-i", str(CLIP),
           "-c:v", "libx264", "-qp", "0", "-preset", "ultrafast", "-tune", "zerolatency",
           "-pix_fmt", "yuv420p", "-g", "10", "-f", "mpegts",
           f"tcp://127.0.0.1:{port}?listen=1"]  # fmt: skip
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL)


def has_rtsp_server() -> bool:
    """Debian's python3 with gst-rtsp-server's bindings (see tests/rtsp_server.py)."""
    code = (
        "import gi; gi.require_version('GstRtspServer', '1.0'); "
        "from gi.repository import GstRtspServer"
    )
    try:
        return (
            subprocess.run([SYSTEM_PYTHON, "-c", code], capture_output=True, timeout=30).returncode
            == 0
        )
    except (OSError, subprocess.TimeoutExpired):
        return False


def serve_rtsp(port: int, start: int, folder) -> subprocess.Popen:
    """gst-rtsp-server on 127.0.0.1 (lossless H.264 over RTP); from frame ``start`` by a
    lossless (FFV1) copy of the clip cut there."""
    clip = CLIP
    if start:
        clip = folder / f"from_{start}.mkv"
        subprocess.run([ffmpeg(), "-hide_banner", "-loglevel", "error", "-y", "-ss",
                        f"{start / 25:.2f}", "-i", str(CLIP), "-c:v", "ffv1", "-pix_fmt",
                        "yuv420p", str(clip)], check=True, timeout=120)  # fmt: skip
    server = subprocess.Popen([SYSTEM_PYTHON, str(HERE / "rtsp_server.py"), str(clip.resolve()),
                               str(port)], stdout=subprocess.DEVNULL)  # fmt: skip
    wait_listening(port, server)
    return server


def wait_listening(port: int, server: subprocess.Popen, timeout: float = 60.0) -> None:
    """Block until the server accepts TCP connections: gst's python needs seconds to start on a
    loaded machine, and live (rightly) refuses a source that does not open at the start."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and server.poll() is None:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise AssertionError(f"the RTSP server on port {port} did not start")


SYSTEM_PYTHON = "/usr/bin/python3"
HERE = Path(__file__).parent
PROTOCOLS = [
    pytest.param("tcp", id="mpegts-over-tcp"),
    pytest.param(
        "rtsp",
        id="rtsp",
        marks=pytest.mark.skipif(
            not has_rtsp_server() and not os.environ.get("CI"),  # CI installs it: fail there
            reason="no gst-rtsp-server (.ci/install-system-deps)",
        ),
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_stream_with_a_server_restart(tmp_path, protocol):
    source = read_frames(CLIP, 0, 150)
    which_now = {hashlib.md5(f.tobytes()).hexdigest(): i for i, f in enumerate(source)}.get
    port = free_port()

    def start_server(start: int = 0) -> subprocess.Popen:
        if protocol == "rtsp":
            return serve_rtsp(port, start, tmp_path)
        return serve(port, start)

    url = f"rtsp://127.0.0.1:{port}/live" if protocol == "rtsp" else f"tcp://127.0.0.1:{port}"
    servers = [start_server()]
    Hasher.instances.clear()
    events: dict[str, float] = {}

    def wait_for(done, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not (
            Hasher.instances and done([n for n, _ in Hasher.instances[0].calls])
        ):
            time.sleep(0.05)

    def after_gap(frames: list[int]) -> int:
        jumps = [i for i in range(1, len(frames)) if frames[i] > frames[i - 1] + 1]
        return len(frames) - jumps[-1] if jumps else 0

    def chaos():
        wait_for(lambda f: len(f) >= 8)
        servers[0].kill()  # the server dies mid-stream
        servers[0].wait(10)
        events["killed"] = time.monotonic()
        time.sleep(1.5)
        # ... and comes back, the scene 0.6 s on from the last frame received (a camera
        # keeps recording through an outage; the flies moved meanwhile)
        last = which_now(Hasher.instances[0].calls[-1][1])
        events["restart_at"] = (last + 15) % 150
        servers.append(start_server((last + 15) % 150))
        wait_for(lambda f: after_gap(f) >= 30)  # 30 frames tracked after the outage
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C: the run ends cleanly after the frame

    t = threading.Thread(target=chaos, daemon=True)
    t.start()
    try:
        opts = LiveOptions(
            source=url, out_dir=tmp_path / "run",
            boxes=tuple(load_boxes_file(BOXES)),
            capture=CaptureConfig(duration_s=90.0, queue_size=2, drop="none", backoff_s=(0.2, 1.0)),
            processors=("tests.live_processors:Hasher",), quiet=True,
        )  # fmt: skip
        summary = run_live(opts)
    finally:
        t.join(30)
        for s in servers:
            s.kill()
            s.wait(10)
    assert "killed" in events and summary.reconnects >= 1 and summary.stopped_by == "SIGINT"
    rows = read_rows(sorted((tmp_path / "run").glob("*.tracks.csv")))
    frames = [int(r["frame"]) for r in rows]
    assert frames == [f for f in range(frames[-1] + 1) for _ in range(2)]
    gap = [int(r["frame"]) for r in rows[::2] if r["gap"] == "1"]
    assert gap, "the outage is marked"
    assert all(r["x1"] == "nan" for r in rows if r["gap"] == "1")

    # Which source frame each tracked frame was: the stream is lossless, so by its pixels.
    (h,) = Hasher.instances
    which = clip_index(source, h.calls)
    before = [n for n in which if n < gap[0]]
    after = [n for n in which if n > gap[-1]]
    assert len(before) >= 5 and len(after) >= 5
    assert which[after[0]] == events["restart_at"], "the restarted server's first frame"

    # Parity: an offline Tracker over the same frames in the same order.
    specs = load_boxes_file(BOXES)
    tr = steptrack.Tracker(steptrack.load("flies"))
    order = sorted(which)
    ref = {order[0]: tr.init(source[which[order[0]]], np.stack([s.box for s in specs]),
                             ids=["fly0", "fly1"])}  # fmt: skip
    for n in order[1:]:
        ref[n] = tr.step(source[which[n]])
    live = {(int(r["frame"]), r["target"]): r for r in rows}
    for n, res in ref.items():
        for t_ in res.targets:
            r = live[(n, t_.target_id)]
            got = [float(r[k]) for k in ("x1", "y1", "x2", "y2")]
            np.testing.assert_allclose(got, t_.box_xyxy, atol=2e-3)

    # Identities after the restart: each fly is on its own animal again.
    assert_identities(rows, which, source, gap[-1])
