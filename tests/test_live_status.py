"""The status page in a real headless browser (Debian's chromium): the page's script fills
in the numbers from ``/status`` and shows the latest overlay frame; ``/status`` is JSON.
Skipped where no chromium is installed, except in CI (``.ci/install-system-deps`` installs it there)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

from .live_support import BOXES, CLIP, ROOT

CHROMIUM = (
    shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def browser(*args: str) -> subprocess.CompletedProcess:
    assert CHROMIUM
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--hide-scrollbars",
        "--virtual-time-budget=4000",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=90)


def get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.read()


@pytest.mark.skipif(
    CHROMIUM is None and not os.environ.get("CI"),  # CI installs it: fail there
    reason="no chromium (.ci/install-system-deps)",
)
def test_status_page_in_headless_chromium(tmp_path):
    port = free_port()
    cmd = [sys.executable, "-m", "steptrack.cli", "live", str(CLIP), "--realtime", "--loop",
           "--boxes", str(BOXES), "--out", str(tmp_path / "run"), "--quiet", "--serve",
           str(port), "--duration", "120s"]  # fmt: skip
    p = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline, status = time.monotonic() + 90, {}
        while time.monotonic() < deadline:
            assert p.poll() is None, p.communicate()[1]
            try:
                status = json.loads(get(base + "/status"))
                if status["tracked"] >= 3 and get(base + "/frame.jpg")[:2] == b"\xff\xd8":
                    break
            except OSError:
                pass
            time.sleep(0.3)
        for key in (
            "fps",
            "pose_p50_ms",
            "pose_p95_ms",
            "pose_p99_ms",
            "dropped",
            "disk_free_gb",
            "uptime_s",
            "segment",
        ):
            assert key in status, key
        assert [t["id"] for t in status["targets"]] == ["fly0", "fly1"]
        assert status["segment"].endswith(".tracks.csv")
        dom = browser("--dump-dom", base + "/").stdout
        assert 'id="v-frames"' in dom, dom[:500]  # the script ran and filled the table
        frames = int(dom.split('id="v-frames">')[1].split("<")[0])
        assert frames >= status["frames"]
        assert ">fly0<" in dom and ">fly1<" in dom
        assert 'src="/frame.jpg?t=' in dom
        shot = tmp_path / "status.png"
        browser("--window-size=1280,800", f"--screenshot={shot}", base + "/")
        data = shot.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000  # not a blank page
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(60)
        finally:
            p.kill()
    assert p.returncode == 0
