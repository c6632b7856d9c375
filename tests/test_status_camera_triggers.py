"""The status page shows what a field station checks at a glance: the frames a GenICam
camera lost, what the camera is set to (read back), and each trigger rule's firings and
each output's sends and errors. A real :class:`TriggerSink` fires a real serial port (one
end of a pseudo-terminal pair); the page is rendered by a real headless chromium."""

from __future__ import annotations

import json
import os
import select
import shutil
import subprocess
import time
import urllib.request
from types import SimpleNamespace

import numpy as np
import pytest
from steptrack.live.status import StatusBoard, StatusServer
from steptrack.live.triggers import make_trigger_sink
from steptrack.results import FrameResult, TargetResult

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CAMERA = "Aravis Fake, serial ST42, Mono8 128x96+0+0, 40 fps, exposure 2000 us, gain 0"

RULES = """
[outputs.arduino]
serial = "{tty}"

[[rules]]
name = "zone"
point = "fly0:head"
inside = {{ rect = [0, 0, 100, 100] }}
fire = "hold"
outputs = ["arduino"]
payload = "Z\\n"
"""


def _frame(i: int, x: float) -> FrameResult:
    kps = np.array([[x, 50.0, 1.0], [x + 5, 50.0, 1.0]])
    box = np.array([x - 10, 40.0, x + 10, 60.0])
    return FrameResult(i, (TargetResult("fly0", box, 1.0, kps, False, False),))


@pytest.fixture()
def board(tmp_path):
    """A board whose capture lost 7 frame ids, with a trigger sink that fired 3 times."""
    master, slave = os.openpty()
    rules = tmp_path / "rules.toml"
    rules.write_text(RULES.format(tty=os.ttyname(slave)))
    clock = SimpleNamespace(stamp=None, trigger="", clock=SimpleNamespace(monotonic=time.monotonic),
                            latencies=SimpleNamespace(summary=dict))  # fmt: skip
    sink = make_trigger_sink(rules, clock, ["fly0"], ["head", "thorax"], None)
    for i, x in enumerate([50.0, 60.0, 150.0, 70.0]):  # frame 2: the head is outside
        clock.stamp = SimpleNamespace(mono=time.monotonic(), utc=time.time())
        sink.write(i, None, _frame(i, x))
    got, deadline = b"", time.monotonic() + 30
    while got.count(b"\n") < 3 and time.monotonic() < deadline:
        if select.select([master], [], [], 1.0)[0]:
            got += os.read(master, 64)
    assert got == b"Z\nZ\nZ\n"
    cap = SimpleNamespace(_done=False, reconnects=0, captured=40, lost=7, camera=CAMERA)
    source = SimpleNamespace(path="genicam:serial=ST42", capture=cap, fps=40.0, stopped_by=None)
    b = StatusBoard(clock, source, tmp_path, label="genicam:serial=ST42")  # type: ignore[arg-type]
    b.triggers = sink
    b.keepup = SimpleNamespace(status=lambda: {"recent_frames": 250, "recent_dropped_pct": 3.2,
                                               "tracking_ms": 41.5})  # fmt: skip
    yield b
    sink.close()
    os.close(master)
    os.close(slave)


def test_status_json_has_camera_and_trigger_counters(board):
    s = board.status()
    assert s["camera_lost"] == 7 and s["camera"] == CAMERA
    assert (s["recent_dropped_pct"], s["tracking_ms"]) == (3.2, 41.5)
    assert s["triggers"]["rules"] == {"zone": {"fired": 3, "suppressed": 0}}
    out = s["triggers"]["outputs"]["arduino"]
    assert out["sent"] == 3 and out["errors"] == 0 and out["sent_p95_ms"] >= 0
    json.dumps(s)  # what /status serves


def test_a_run_without_camera_or_triggers_shows_neither(tmp_path):
    cap = SimpleNamespace(_done=False, reconnects=0, captured=0)
    source = SimpleNamespace(path="clip.mp4", capture=cap, fps=25.0, stopped_by=None)
    clock = SimpleNamespace(latencies=SimpleNamespace(summary=dict))
    s = StatusBoard(clock, source, tmp_path).status()  # type: ignore[arg-type]
    assert s["camera"] is None and s["camera_lost"] == 0 and "triggers" not in s


@pytest.mark.skipif(
    CHROMIUM is None and not os.environ.get("CI"),  # CI installs it: fail there
    reason="no chromium (.ci/install-system-deps)",
)
def test_the_page_shows_camera_and_triggers(board):
    srv = StatusServer(board, "127.0.0.1", 0)
    try:
        url = f"http://127.0.0.1:{srv.address[1]}/"
        assert (
            json.loads(urllib.request.urlopen(url + "status", timeout=5).read())["camera_lost"] == 7
        )
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
               "--virtual-time-budget=4000", "--dump-dom", url]  # fmt: skip
        dom = subprocess.run(cmd, capture_output=True, text=True, timeout=90).stdout
    finally:
        srv.stop()
    assert 'id="v-camera_lost">7<' in dom, dom[:800]
    assert f'id="v-camera">{CAMERA}<' in dom
    assert 'id="r-zone">fired 3<' in dom
    assert 'id="o-arduino">sent 3<' in dom and ">errors 0<" in dom
    assert 'id="v-recent_dropped_pct">3.2<' in dom and 'id="v-tracking_ms">41.5<' in dom
