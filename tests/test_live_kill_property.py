"""Issue 30: kill ``steptrack live`` anywhere, ``--resume``, and nothing flushed is lost.

One folder, a chain of runs on the demo clip (one fly, unpaced, ``--drop none``,
``--record-video``, 1 s segments): the first run is stopped at its start-up, then each run
but the last at a point of start-up, segment rotation, recording or shutdown by SIGKILL,
SIGTERM, SIGINT or SIGHUP (a seeded draw of an order), and the next one resumes the folder (``--resume --boxes``: boxes when no run was
recorded yet). The points are states the test sees (a file appears, a log line, a row
count reached), never a time slept. After every kill the rows on disk are noted; after the
last, clean run every noted row is still in a finished segment, no frame number is missing
or doubled, and no ``.partial`` is left: the folder started again after every kill.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from .live_support import BOXES, CLIP, ROOT

SEED = int(os.environ.get("STEPTRACK_KILL_SEED", "30"))  # another seed: other points
POINTS = ("startup", "rotation", "recording", "shutdown")
SIGNALS = (signal.SIGKILL, signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
FINISHED = re.compile(r"segment \S+ finished")


class Run:
    """One ``steptrack live`` process on the folder, its log in a file."""

    def __init__(self, out: Path, boxes: Path, log: Path, *extra: str) -> None:
        self.out, self.log = out, log
        cmd = [sys.executable, "-m", "steptrack.cli", "live", str(CLIP), "--loop", "--out",
               str(out), "--boxes", str(boxes), "--resume", "--drop", "none", "--segment",
               "1s", "--snapshot-every", "0.3s", "--record-video", *extra]  # fmt: skip
        with open(log, "w") as f:
            self.p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=f)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def until(self, what: str, ready, timeout: float = 120.0) -> None:
        """Wait for the state ``ready()`` (checked whenever the process has not ended)."""
        deadline = time.monotonic() + timeout
        while not ready():
            try:
                self.p.wait(0.02)  # returns at once when the process ends
            except subprocess.TimeoutExpired:
                pass
            else:
                raise AssertionError(f"the run ended (rc {self.p.returncode}) before "
                                     f"{what}:\n{self.text()[-3000:]}")  # fmt: skip
            assert time.monotonic() < deadline, f"no {what} after {timeout} s"

    def open_rows(self) -> int:
        return sum(len(rows_of(p)) for p in self.out.glob("*.tracks.csv.partial"))

    def finished(self) -> int:
        return len(FINISHED.findall(self.text()))


def rows_of(path: Path) -> list[str]:
    """The whole rows (newline-terminated, every field) of one segment file."""
    try:
        lines = path.read_text(errors="replace").split("\n")
    except FileNotFoundError:  # renamed meanwhile
        return []
    n = len(lines[0].split(","))
    return [ln for ln in lines[1:-1] if len(ln.split(",")) == n]


def disk_rows(out: Path) -> set[str]:
    return {r for p in out.glob("*.tracks.csv*") for r in rows_of(p)}


def stop_at(run: Run, point: str, sig: signal.Signals, rng: random.Random) -> None:
    """Send ``sig`` at ``point`` (module doc) and wait for the process to end."""
    if point == "startup":  # before the first frame: the run record is being made
        resumed = (run.out / "live.json").exists()
        run.until("start-up", lambda: "resuming" in run.text() if resumed
                  else (run.out / "live.json").exists())  # fmt: skip
    elif point == "rotation":  # the moment a segment is finished and the next one opens
        run.until("a rotation", lambda: run.finished() >= 1)
    elif point == "recording":  # rows and the video of the open segment being written
        k = rng.randint(3, 20)
        run.until(f"{k} rows", lambda: run.open_rows() >= k
                  and any(run.out.glob(".*.partial.mp4")))  # fmt: skip
    else:  # shutdown: a SIGTERM, then the signal while the run finishes its segment
        run.until("rows", lambda: run.open_rows() >= 3)
        n = run.finished()
        run.p.send_signal(signal.SIGTERM)
        run.until("the segment finished", lambda: run.finished() > n, timeout=60)
    run.p.send_signal(sig)
    run.p.wait(60)


def test_kill_anywhere_then_resume_keeps_every_flushed_row(tmp_path):
    rng = random.Random(SEED)
    boxes = tmp_path / "one_box.json"
    boxes.write_text(json.dumps(json.loads(BOXES.read_text())[:1]))  # one fly: faster
    out = tmp_path / "run"
    points, signals = list(POINTS), list(SIGNALS)
    rng.shuffle(points)
    rng.shuffle(signals)
    # the first run is stopped at its start-up too: right after it made the run record
    points, signals = ["startup", *points], [rng.choice(SIGNALS), *signals]
    noted: set[str] = set()
    for k, (point, sig) in enumerate(zip(points, signals, strict=True)):
        run = Run(out, boxes, tmp_path / f"run{k}.log")
        try:
            stop_at(run, point, sig, rng)
        finally:
            run.p.kill()
        rc = run.p.returncode
        if sig != signal.SIGKILL and point in ("rotation", "recording"):  # an orderly stop
            assert rc == 0 and not list(out.glob("*.partial")), (point, sig.name, rc)
        noted |= disk_rows(out)
        assert "Traceback" not in run.text() or sig == signal.SIGINT, run.text()[-3000:]
    last = Run(out, boxes, tmp_path / "last.log", "--duration", "1s")
    assert last.p.wait(120) == 0, last.text()[-3000:]
    assert not list(out.glob("*.partial")) and not list(out.glob(".*.partial.mp4"))
    segments = sorted(out.glob("*.tracks.csv"))
    final = [r for p in segments for r in rows_of(p)]
    assert noted <= set(final), sorted(noted - set(final))[:3]  # every flushed row kept
    frames = sorted(int(r.split(",", 1)[0]) for r in final)
    assert frames == list(range(len(frames))), "a frame number missing or doubled"
    for p in segments:  # each segment's rows in order
        f = [int(r.split(",", 1)[0]) for r in rows_of(p)]
        assert f == sorted(f)
    record = json.loads((out / "live.json").read_text())
    assert sorted(record["segments"]) == [p.name for p in segments]


def test_sighup_mid_run_is_an_orderly_stop(tmp_path):
    """SIGHUP (a closed terminal) ends the run as SIGTERM does: segment finished, exit 0."""
    boxes = tmp_path / "one_box.json"
    boxes.write_text(json.dumps(json.loads(BOXES.read_text())[:1]))
    out = tmp_path / "run"
    run = Run(out, boxes, tmp_path / "run.log")
    try:
        run.until("rows", lambda: run.open_rows() >= 3)
        run.p.send_signal(signal.SIGHUP)
        assert run.p.wait(60) == 0, run.text()[-3000:]  # (before: killed by it, rc -1)
    finally:
        run.p.kill()
    assert not list(out.glob("*.partial")) and len(list(out.glob("*.tracks.csv"))) >= 1
    assert "last_frame" in json.loads((out / "live.json").read_text())
