"""Issue 30 item 9: the status server shows the source as given with its credentials
redacted (also in live.json and the log), refuses unknown Host headers, escapes target ids,
drops idle and surplus connections, bounds requests, stays quiet when a client resets, and
shows the source state and the last frame's age."""

from __future__ import annotations

import json
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from steptrack.live.status import StatusBoard, StatusServer

from .live_support import BOXES, CLIP, ROOT

SECRET = "S3cretPass"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    """Whether something listens on 127.0.0.1:port (read from /proc: no connection made)."""
    with open("/proc/net/tcp") as f:
        rows = [line.split() for line in f.readlines()[1:]]
    return any(r[1] == f"0100007F:{port:04X}" and r[3] == "0A" for r in rows)


def http(
    port: int, path: str = "/status", host: str | None = None, extra: bytes = b""
) -> tuple[int, bytes]:
    """(status code, body) of one GET with the given Host header."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        h = host if host is not None else f"127.0.0.1:{port}"
        s.sendall(f"GET {path} HTTP/1.1\r\nHost: {h}\r\n".encode() + extra + b"\r\n")
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), body


def test_stream_source_is_shown_as_given_without_its_password(tmp_path):
    ff = pytest.importorskip("imageio_ffmpeg").get_ffmpeg_exe()
    port, web = free_port(), free_port()
    server = subprocess.Popen([ff, "-hide_banner", "-loglevel", "error", "-re", "-stream_loop",
                               "-1", "-i", str(CLIP), "-c:v", "libx264", "-preset", "ultrafast",
                               "-f", "mpegts", f"tcp://127.0.0.1:{port}?listen=1"],
                              stdin=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    out = tmp_path / "run"
    url = f"tcp://admin:{SECRET}@127.0.0.1:{port}/cam"
    try:
        deadline = time.monotonic() + 60
        while not listening(port):
            assert server.poll() is None and time.monotonic() < deadline, "no ffmpeg listener"
            time.sleep(0.05)
        cmd = [sys.executable, "-m", "steptrack.cli", "live", url, "--boxes", str(BOXES),
               "--out", str(out), "--serve", str(web)]  # fmt: skip
        p = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
        try:
            deadline, status = time.monotonic() + 120, {}
            while time.monotonic() < deadline and not status.get("frames"):
                assert p.poll() is None, p.communicate()[1]
                try:
                    status = json.loads(http(web)[1])
                except OSError:
                    pass
                time.sleep(0.2)
            assert status["source"] == f"tcp://***:***@127.0.0.1:{port}/cam"
            assert status["source_state"] == "open"
        finally:
            p.send_signal(signal.SIGTERM)
            try:
                _, err = p.communicate(timeout=120)
            finally:
                p.kill()
    finally:
        server.kill()
        server.wait()
    record = (out / "live.json").read_text()
    assert SECRET not in record and SECRET not in err, err
    assert json.loads(record)["source"] == f"tcp://***:***@127.0.0.1:{port}/cam"


def test_a_source_that_does_not_open_is_named_without_its_password(tmp_path):
    url = f"tcp://admin:{SECRET}@127.0.0.1:{free_port()}/cam"
    cmd = [sys.executable, "-m", "steptrack.cli", "live", url, "--boxes", str(BOXES),
           "--out", str(tmp_path / "run"), "--quiet"]  # fmt: skip
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and SECRET not in p.stderr, p.stderr
    ours = [line for line in p.stderr.splitlines() if line.startswith("steptrack:")]
    assert len(ours) == 1 and "tcp://***:***@127.0.0.1:" in ours[0], p.stderr  # (OpenCV's own
    # warning line may come before it)


class Board:
    """A StatusBoard stand-in with fixed answers."""

    jpeg = b"\xff\xd8jpeg"

    def __init__(self, ids: list[str]) -> None:
        self.ids = ids

    def status(self) -> dict:
        return {"source": "cam", "source_state": "open", "last_frame_age_s": 0.1, "frames": 5,
                "targets": [{"id": i, "state": "tracked", "box_score": 1.0,
                             "lost_at_start": False} for i in self.ids]}  # fmt: skip


@pytest.fixture()
def server():
    srv = StatusServer(Board(["fly0"]), "127.0.0.1", 0)  # type: ignore[arg-type]
    yield srv
    srv.stop()


def test_unknown_host_headers_are_refused(server):
    port = server.address[1]
    assert http(port)[0] == 200
    assert http(port, host=f"localhost:{port}")[0] == 200
    assert http(port, host="evil.example")[0] in (421, 403)
    assert http(port, "/frame.jpg", host=f"rebind.evil.example:{port}")[0] in (421, 403)


def test_a_large_request_is_refused(server):
    headers = b"".join(b"X-Pad-%d: %s\r\n" % (i, b"a" * 1000) for i in range(40))
    assert http(server.address[1], extra=headers)[0] == 431


def test_an_idle_connection_is_closed(server):
    with socket.create_connection(server.address, timeout=60) as s:
        t0 = time.monotonic()
        assert s.recv(100) == b""  # the server hung up (no timeout: recv raises here)
        assert time.monotonic() - t0 < 30


def test_connections_are_capped():
    # idle connections are dropped after 120 s here (not 10 s), so that a slow machine's
    # first connections still hold their slots when the last ones are checked
    server = StatusServer(Board(["fly0"]), "127.0.0.1", 0, timeout=120)  # type: ignore[arg-type]
    base = threading.active_count()
    socks = [socket.create_connection(server.address, timeout=30) for _ in range(40)]
    try:
        closed = 0
        for s in socks[16:]:  # beyond the cap: hung up at once (an idle one after 10 s)
            s.settimeout(5)
            try:
                closed += s.recv(10) == b""
            except TimeoutError:
                pass
        assert closed == 24
        assert threading.active_count() <= base + 16
    finally:
        for s in socks:
            s.close()
        server.stop()


def test_a_client_reset_prints_nothing(capfd):
    srv = StatusServer(Board(["fly0"]), "127.0.0.1", 0)  # type: ignore[arg-type]
    try:
        for _ in range(3):
            s = socket.create_connection(srv.address, timeout=10)
            s.sendall(b"GET /sta")
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            s.close()  # a reset mid-request
        assert http(srv.address[1])[0] == 200  # served after the resets
    finally:
        srv.stop()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "ConnectionResetError" not in err, err


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium")
def test_target_ids_are_text_not_markup():
    evil = '<img src=x onerror="document.title=1">'
    srv = StatusServer(Board(["fly0", evil]), "127.0.0.1", 0)  # type: ignore[arg-type]
    try:
        cmd = [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--virtual-time-budget=4000",
            "--dump-dom",
            f"http://127.0.0.1:{srv.address[1]}/",
        ]
        dom = subprocess.run(cmd, capture_output=True, text=True, timeout=90).stdout
    finally:
        srv.stop()
    assert ">fly0<" in dom, dom[:500]
    assert "&lt;img src=x" in dom and '<img src="x"' not in dom and "<img src=x" not in dom


def test_source_state_and_last_frame_age(tmp_path):
    cap = SimpleNamespace(_done=False, reconnects=0, captured=0)
    source = SimpleNamespace(path=Path("tcp:/cam"), capture=cap, fps=25.0, stopped_by=None)
    clock = SimpleNamespace(latencies=SimpleNamespace(summary=dict))
    board = StatusBoard(clock, source, tmp_path, label="tcp://cam")  # type: ignore[arg-type]
    assert board.status()["source"] == "tcp://cam"
    assert board.status()["last_frame_age_s"] is None
    board.write(0, __import__("numpy").zeros((4, 4, 3), "uint8"), None)
    s = board.status()
    assert s["source_state"] == "open" and 0 <= s["last_frame_age_s"] < 2
    board.last_frame = time.monotonic() - 5.0  # five seconds without a frame: an outage
    s = board.status()
    assert s["source_state"] == "reconnecting" and s["last_frame_age_s"] >= 5
    cap._done = True
    assert board.status()["source_state"] == "ended"
