"""Issue 30 item 3: the DLC / SLEAP writer child never inherits another thread's lock (it
is a fresh process, not a fork), dies with its parent, and --resume writes the extras a
run did not finish."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from .live_support import BOXES, CLIP, ROOT

# A thread holds a lock; the h5 writer takes it. A forked child inherits it held: it waits
# forever (as sleap-io's video reader left OpenCV's mutex in the field).
HELD_LOCK = textwrap.dedent("""
    import sys, threading
    import numpy as np
    import steptrack.io.dlc as dlc
    held, ready = threading.Lock(), threading.Event()
    def holder():
        with held:
            ready.set()
            threading.Event().wait()
    threading.Thread(target=holder, daemon=True).start()
    ready.wait()
    real = dlc._write_h5
    def locked(*a, **k):
        with held:
            return real(*a, **k)
    dlc._write_h5 = locked
    kp = np.random.default_rng(0).random((5, 1, 2, 3))
    dlc.write_dlc(sys.argv[1], np.arange(5), kp, ["a"], ["k1", "k2"], "sc")
    print("written")
""")


def run_bounded(cmd: list[str], timeout: float) -> subprocess.CompletedProcess:
    """Run ``cmd`` in its own session; on a timeout kill the whole session and fail."""
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)  # fmt: skip
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"{cmd[1:3]} did not finish in {timeout} s (a writer deadlocked)")
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


def test_writer_does_not_inherit_a_lock_held_by_another_thread(tmp_path):
    out = tmp_path / "x.h5"
    p = run_bounded([sys.executable, "-c", HELD_LOCK, str(out)], timeout=120)
    assert p.returncode == 0 and "written" in p.stdout, p.stderr
    assert out.is_file()


def gone(pid: int) -> bool:
    """Whether process ``pid`` has exited (a zombie counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_writer_child_ends_with_its_parent(tmp_path, sig):
    pid_file = tmp_path / "child.pid"
    code = textwrap.dedent(f"""
        import functools
        from steptrack.files.isolated import isolated
        from tests.r4_writers import block
        isolated(functools.partial(block, {str(pid_file)!r}), {str(tmp_path / "x.h5")!r})
    """)
    parent = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stderr=subprocess.PIPE,
                              start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not pid_file.exists() or not pid_file.read_text():
            assert parent.poll() is None, parent.communicate()[1]
            assert time.monotonic() < deadline, "the writer child never started"
            time.sleep(0.05)
        child = int(pid_file.read_text())
        parent.send_signal(sig)
        parent.wait(30)
        deadline = time.monotonic() + 30
        while not gone(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert gone(child), "the writer child outlived its parent"
    finally:
        with contextlib.suppress(ProcessLookupError):  # what is left of the session
            os.killpg(parent.pid, signal.SIGKILL)
        parent.wait(10)


def live(out: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "steptrack.cli", "live", str(CLIP), "--boxes", str(BOXES),
           "--out", str(out), "--quiet", "--dlc", "csv", "--slp", "--segment", "1s",
           "--drop", "none", *extra]  # fmt: skip
    return run_bounded(cmd, timeout=400)


def test_resume_writes_the_missing_extras_of_finished_segments(tmp_path):
    out = tmp_path / "run"
    p = live(out, "--duration", "2s")
    assert p.returncode == 0, p.stderr
    segs = sorted(out.glob("*.tracks.csv"))
    assert len(segs) >= 2, segs
    first = segs[0].name[: -len(".tracks.csv")]
    for name in (f"{first}.slp", f"{first}.dlc.csv"):  # as a run stopped before writing them
        (out / name).unlink()
    p = live(out, "--resume", "--duration", "1s")
    assert p.returncode == 0, p.stderr
    assert (out / f"{first}.slp").is_file() and (out / f"{first}.dlc.csv").is_file()
    for seg in out.glob("*.tracks.csv"):
        stem = seg.name[: -len(".tracks.csv")]
        assert (out / f"{stem}.slp").is_file() and (out / f"{stem}.dlc.csv").is_file(), stem
