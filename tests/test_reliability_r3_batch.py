"""Issue 23, the batch end to end: a quiet shutdown, ``--overwrite``, and the summary after Ctrl-C.

Real ``steptrack batch`` runs on a real Dask ``LocalCluster`` (the default flies model,
barcode clips of 128x96) in a child process. Each test but the plain quiet case (a race of
about 1 in 15 runs) was run against the code before its fix and failed there:

- defect 15, "one successful batch printed a distributed CommClosedError traceback under
  --quiet": a worker that closed while its heartbeat was on the wire logged it (1 of 15
  plain runs here). With a scheduler that answers heartbeats 2 s late a heartbeat is in
  flight at nearly every shutdown: the ``heartbeat_in_flight`` case failed in 3 of 3 runs
  on 0ccc81c, and 15 of 15 plain runs after the fix were silent;
- ``--overwrite``: refused without it with nothing touched, and with it only the batch's
  own outputs are replaced (a user's file and the input videos in the output folder stay).
  On 0ccc81c the refused rerun deleted the first batch's attempt logs in ``.batch/``;
- defect 15, "after Ctrl-C a batch summary marked a completed video 'failed: interrupted'":
  the main process is stopped (SIGSTOP) while the first video is tracked, so the worker
  finishes it and writes its record before the main process hears of the result; the
  workers are then stopped too and SIGINT lands in exactly that window (3 of 3 failed with
  11820ca's fix reverted). Stopping the workers makes it deterministic (issue 30, item 12).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from .reliability_support import child_env, write_clip

pytestmark = [pytest.mark.usefixtures("alarm")]
BOX = [{"id": "0", "box": [10, 20, 30, 24]}]


@pytest.fixture(autouse=True)
def _distributed() -> None:
    pytest.importorskip("distributed")


def boxes_file(tmp_path: Path) -> Path:
    b = tmp_path / "b.json"
    b.write_text(json.dumps(BOX))
    return b


def batch_argv(manifest: Path, out: Path, boxes: Path, *extra: str) -> list[str]:
    return ["batch", str(manifest), "--boxes", str(boxes), "--out", str(out),
            "--threads-per-worker", "1", "--quiet", *extra]  # fmt: skip


def run_child(
    argv: list[str], *, slow_heartbeats: float = 0.0, timeout: float = 180
) -> subprocess.CompletedProcess:
    """``steptrack ARGV`` in a child process (optionally with late heartbeat answers)."""
    code = "import sys\n"
    if slow_heartbeats:
        code += "from tests.reliability_support import slow_heartbeats\n"
        code += f"slow_heartbeats({slow_heartbeats})\n"
    code += f"from steptrack import cli\nsys.exit(cli.main({argv!r}))\n"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, env=child_env())  # fmt: skip


def snapshot(folder: Path) -> dict[str, tuple[int, int, bytes]]:
    """Every file under ``folder``: (inode, mtime_ns, bytes)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            st = p.stat()
            out[str(p.relative_to(folder))] = (st.st_ino, st.st_mtime_ns, p.read_bytes())
    return out


def read_summary(out: Path) -> dict[str, dict[str, str]]:
    with open(out / "summary.csv", newline="", encoding="utf-8") as f:
        return {Path(r["video"]).stem: r for r in csv.DictReader(f)}


# -- a successful batch under --quiet is silent ----------------------------------------------


@pytest.mark.parametrize("late", [0.0, 2.0], ids=["plain", "heartbeat_in_flight"])
def test_d15_a_successful_quiet_batch_prints_nothing(late, tmp_path):
    vx = tmp_path / "vx"
    vx.mkdir()
    for n in ("a", "b"):
        write_clip(vx / f"{n}.avi", 4)
    boxes = boxes_file(tmp_path)
    for i in range(2):  # the race is timing: two shutdowns per case
        out = tmp_path / f"o{i}"
        r = run_child(batch_argv(vx, out, boxes, "--workers", "2"), slow_heartbeats=late)
        assert r.returncode == 0, r.stderr
        assert "Traceback" not in r.stderr and "CommClosedError" not in r.stderr, r.stderr
        assert "ERROR" not in r.stderr, r.stderr
        assert [row["status"] for row in read_summary(out).values()] == ["done", "done"]


# -- --overwrite end to end ------------------------------------------------------------------


def test_batch_overwrite_replaces_only_its_own_outputs(tmp_path):
    d = tmp_path / "D"
    d.mkdir()
    for n in ("a", "b"):
        write_clip(d / f"{n}.avi", 4)  # the input videos live in the output folder
    (d / "notes.txt").write_text("the user's own file\n")
    manifest = tmp_path / "m.csv"
    manifest.write_text("video\n" + "".join(f"{d / n}.avi\n" for n in ("a", "b")))
    boxes = boxes_file(tmp_path)
    argv = batch_argv(manifest, d, boxes, "--workers", "1", "--video-out")
    r = run_child(argv)
    assert r.returncode == 0, r.stderr
    first = snapshot(d)
    ours = {f"{n}{s}" for n in ("a", "b")
            for s in (".tracks.csv", ".tracks.csv.run.json", ".overlay.mp4")} | {
        "summary.csv", ".batch/a.json", ".batch/b.json"}  # fmt: skip
    assert ours <= set(first)

    r = run_child(argv)  # again, without --overwrite
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("steptrack: error: ") and "--overwrite" in lines[0], r.stderr
    assert snapshot(d) == first  # bytes, mtimes and inodes

    # D itself as the manifest: the first run's a.overlay.mp4 is now an input video and
    # still a.avi's output; --overwrite never replaces an input
    r = run_child(batch_argv(d, d, boxes, "--workers", "1", "--video-out", "--overwrite"))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "would overwrite the input video" in lines[0], r.stderr
    assert snapshot(d) == first

    r = run_child([*argv, "--overwrite"])
    assert r.returncode == 0, r.stderr
    after = snapshot(d)
    for name in ("a.avi", "b.avi", "notes.txt"):  # the inputs and the user's file untouched
        assert after[name] == first[name], name
    for name in sorted(ours):  # each of the batch's outputs is a new file
        ino, mtime, _ = after[name]
        assert ino != first[name][0] and mtime > first[name][1], name
    for n in ("a", "b"):  # the same run again: the same rows; a new record of this run
        assert after[f"{n}.tracks.csv"][2] == first[f"{n}.tracks.csv"][2]
        assert json.loads(after[f".batch/{n}.json"][2])["frames"] == 4
    rows = read_summary(d)
    assert [(rows[n]["status"], rows[n]["attempts"]) for n in ("a", "b")] == [("done", "1")] * 2
    assert set(after) == set(first)  # nothing else made, nothing removed


# -- Ctrl-C: a video finished before the interrupt is done -----------------------------------


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 150) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, f"the batch ended before {path.name} appeared"
        assert time.monotonic() < deadline, f"no {path} after {timeout} s"
        time.sleep(0.01)


def _signal_tree(pid: int, sig: int) -> list[int]:
    """Send ``sig`` to every process below ``pid`` (the Dask workers and their helpers)."""
    import psutil

    kids = [c.pid for c in psutil.Process(pid).children(recursive=True)]
    for k in kids:
        try:
            os.kill(k, sig)
        except ProcessLookupError:
            pass
    return kids


def _wait_for_summary(
    out: Path, name: str, status: str, proc: subprocess.Popen, timeout: float = 120
) -> None:
    deadline = time.monotonic() + timeout
    while True:
        path = out / "summary.csv"
        rows = read_summary(out) if path.exists() else {}
        if rows.get(name, {}).get("status") == status:
            return
        assert proc.poll() is None, f"the batch ended before {name} was {status}"
        assert time.monotonic() < deadline, f"{name} not {status} after {timeout} s: {rows}"
        time.sleep(0.01)


def _interrupt_a_thread(pid: int) -> None:
    """SIGINT to one of ``pid``'s threads other than its main thread (tgkill), as the kernel
    may pick any thread that does not block the signal."""
    import ctypes

    tids = sorted(int(t) for t in os.listdir(f"/proc/{pid}/task") if int(t) != pid)
    assert tids, "the batch runs Dask's threads"
    libc = ctypes.CDLL(None, use_errno=True)
    sys_tgkill = 234  # x86-64
    assert libc.syscall(sys_tgkill, pid, tids[0], int(signal.SIGINT)) == 0, ctypes.get_errno()


@pytest.mark.parametrize("to", ["process", "thread"])
def test_d15_after_ctrl_c_a_finished_video_is_done_in_the_summary(tmp_path, to):
    """The states are reached, not timed: the main process is stopped while s is tracked,
    the worker finishes s (its record appears) and is then stopped too, so l1 and l2 cannot
    finish whatever the machine's load; SIGINT lands while nothing can progress but the main
    process, which must act on it at once. On 3549c65 the test sent SIGINT while the worker
    ran on, so a fast worker could finish the batch first (``assert 0 == 130`` in a CI run).
    The "thread" case gives the signal to one of Dask's threads in the main process, as the
    kernel may: it is acted on as well (it passed on 3549c65 too; it guards that)."""
    v = tmp_path / "v"
    v.mkdir()
    write_clip(v / "s.avi", 6)  # tracked first; the two long ones are far from done
    for n in ("l1", "l2"):
        write_clip(v / f"{n}.avi", 300)
    manifest = v / "m.csv"
    manifest.write_text("video\ns.avi\nl1.avi\nl2.avi\n")
    out = tmp_path / "o"
    argv = batch_argv(manifest, out, boxes_file(tmp_path), "--workers", "1")
    proc = subprocess.Popen([sys.executable, "-m", "steptrack.cli", *argv], env=child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    stopped: list[int] = []
    try:
        _wait_for(out / ".batch" / "s.attempts", proc)  # s is being tracked
        os.kill(proc.pid, signal.SIGSTOP)  # the main process hears of no result from now on
        _wait_for(out / ".batch" / "s.json", proc)  # the worker finished s: its record
        stopped = _signal_tree(proc.pid, signal.SIGSTOP)  # l1 and l2 make no progress
        if to == "process":
            os.kill(proc.pid, signal.SIGINT)  # pending until the process runs again
            os.kill(proc.pid, signal.SIGCONT)
        else:
            os.kill(proc.pid, signal.SIGCONT)
            _interrupt_a_thread(proc.pid)
        _wait_for_summary(out, "l1", "failed", proc)  # the interrupt was acted on
        for k in stopped:
            os.kill(k, signal.SIGCONT)
        _, stderr = proc.communicate(timeout=150)
    finally:
        for k in stopped:
            try:
                os.kill(k, signal.SIGCONT)
            except ProcessLookupError:
                pass
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr  # the interrupted status (steptrack.cli.main)
    assert "steptrack: interrupted" in stderr.splitlines(), stderr
    assert "Traceback" not in stderr, stderr
    rows = read_summary(out)
    assert list(rows) == ["s", "l1", "l2"]
    s = rows["s"]
    assert (s["status"], s["frames"], s["targets"], s["error"]) == ("done", "6", "1", ""), s
    for n in ("l1", "l2"):
        assert (rows[n]["status"], rows[n]["error"]) == ("failed", "the batch was interrupted")
    files = {p.name for p in out.iterdir() if p.is_file()}
    assert {"s.tracks.csv", "s.tracks.csv.run.json", "summary.csv"} <= files
    for n in ("l1", "l2"):  # no final output of an unfinished video; its .partial may stay
        assert not (out / f"{n}.tracks.csv").exists(), n
    leftovers = files - {"s.tracks.csv", "s.tracks.csv.run.json", "summary.csv"}
    assert all(".partial" in f or f.endswith(".tracks.csv.lock") for f in leftovers), leftovers
    assert not [f for f in files if ".tmp" in f], files
    with open(out / "s.tracks.csv", newline="", encoding="utf-8") as f:
        assert len({row[0] for row in list(csv.reader(f))[1:]}) == 6  # every frame of s
