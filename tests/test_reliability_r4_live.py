"""Issue 30 items 6 and 8 on the demo clip: a target whose first box holds no animal is
reported as lost at start (log, /status, live.json); a processor that raises ends the run
with one line, finished segments and the error in live.json."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from .live_support import BOXES, CLIP, ROOT

PROC = "tests/live_processors.py"


def live(out: Path, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "steptrack.cli", "live", str(CLIP), "--boxes", str(BOXES),
           "--out", str(out), "--quiet", "--drop", "none", "--segment", "1s", *extra]  # fmt: skip
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("cls, what", [("FailAt", "process() on frame 19 raised RuntimeError: "
                                        "processor failed on purpose"),
                                       ("FailClose", "close() raised ValueError: close failed "
                                        "on purpose")])  # fmt: skip
def test_processor_error_is_one_line_and_the_run_is_finished(tmp_path, cls, what):
    out = tmp_path / "run"
    extra = ["--duration", "1s"] if cls == "FailClose" else []
    p = live(out, "--processor", f"{PROC}:{cls}", *extra)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert lines == [f"steptrack: error: --processor {PROC}:{cls}: {what}"], p.stderr
    assert not [f for f in os.listdir(out) if f.endswith(".partial") or ".tmp" in f]
    record = json.loads((out / "live.json").read_text())
    run = record["runs"][-1]
    assert run["ended_utc"] >= run["started_utc"] and what in run["error"]
    segs = sorted(out.glob("*.tracks.csv"))
    assert segs and record["segments"] == [s.name for s in segs]
    if cls == "FailAt":  # every frame before the failing one has its rows
        rows = sum(len(s.read_text().splitlines()) - 1 for s in segs)
        assert rows == 19 * 2 and record["last_frame"] == 18


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_target_whose_first_box_holds_no_fly_is_lost_at_start(tmp_path):
    boxes = json.loads(BOXES.read_text())[:1]  # fly0, and a box on empty floor
    boxes.append({"id": "ghost", "box": [5.0, 5.0, 60.0, 60.0]})
    (tmp_path / "boxes.json").write_text(json.dumps(boxes))
    out, port = tmp_path / "run", free_port()
    # (--no-box-check: the ghost box is refused on the first frame otherwise)
    cmd = [sys.executable, "-m", "steptrack.cli", "live", str(CLIP), "--boxes",
           str(tmp_path / "boxes.json"), "--out", str(out), "--quiet", "--drop", "none",
           "--loop", "--serve", str(port), "--no-box-check"]  # fmt: skip
    p = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        deadline, targets = time.monotonic() + 120, []
        while time.monotonic() < deadline:
            assert p.poll() is None, p.communicate()[1]
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=5) as r:
                    targets = json.loads(r.read())["targets"]
            except OSError:
                targets = []
            if any(t["lost_at_start"] for t in targets):
                break
            time.sleep(0.2)
        assert {t["id"]: t["lost_at_start"] for t in targets} == {"fly0": False, "ghost": True}
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            _, err = p.communicate(timeout=120)
        finally:
            p.kill()
    assert p.returncode == 0, err
    warned = [line for line in err.splitlines() if "lost at start" in line]
    assert len(warned) == 1 and "target ghost lost at start" in warned[0], err
    run = json.loads((out / "live.json").read_text())["runs"][-1]
    assert list(run["lost_at_start"]) == ["ghost"]
