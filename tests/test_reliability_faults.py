"""Issue 13, fault injection: real processes killed at random frames, two runs on one output,
stale locks, and a full disk for every kind of output.

The runs are child processes of the real ``steptrack track`` with the fake tracker of
:mod:`tests.reliability_support` (no network: each run takes about a second).
"""

from __future__ import annotations

import os
import random
import subprocess
import time
from pathlib import Path

import cv2
import pytest
from steptrack.io.tracks import partial_path
from steptrack.io.tracks_read import read_tracks

from .reliability_support import (
    child_command,
    child_env,
    fill_disk,
    mount_tmpfs,
    run_child,
    unmount,
    write_clip,
)

BOXES = ["--box", "10,20,30,24", "--box", "70,40,20,20"]
N = 40


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    return write_clip(tmp_path_factory.mktemp("fclip") / "clip.avi", N)


@pytest.fixture(scope="module")
def reference(clip, tmp_path_factory) -> dict[str, bytes]:
    """An uninterrupted run: the tracks CSV and the DLC CSV."""
    d = tmp_path_factory.mktemp("ref")
    r = run_child(clip, "--model", "fake", *BOXES, "--out", "t.csv", "--dlc", "d.csv",
                  "--quiet", cwd=d)  # fmt: skip
    assert r.returncode == 0, r.stderr
    return {"t.csv": (d / "t.csv").read_bytes(), "d.csv": (d / "d.csv").read_bytes()}


def assert_one_line_error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("steptrack: error: "), r.stderr
    return lines[0]


# -- kill at random frames, then --resume ----------------------------------------------------


@pytest.mark.parametrize("seed", range(10))
def test_kill_at_a_random_frame_then_resume_is_byte_identical(seed, clip, reference, tmp_path):
    rng = random.Random(seed)
    kill_at, flush = rng.randint(1, N - 1), rng.choice([1, 2, 3, 7, 25])
    args = [clip, "--model", "fake", *BOXES, "--out", "t.csv", "--dlc", "d.csv",
            "--video-out", "o.avi", "--quiet"]  # fmt: skip
    r = run_child(*args, cwd=tmp_path, kill_at=kill_at, flush=flush)
    assert r.returncode == -9, r.stderr  # SIGKILL: no cleanup ran
    assert not (tmp_path / "t.csv").exists() and not (tmp_path / "o.avi").exists()
    part = partial_path(tmp_path / "t.csv")
    if rng.random() < 0.5 and part.stat().st_size > 200:  # a torn last line as well
        with open(part, "r+b") as f:
            f.truncate(part.stat().st_size - rng.randint(1, 60))
    r = run_child(*args, "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "t.csv").read_bytes() == reference["t.csv"]
    assert (tmp_path / "d.csv").read_bytes() == reference["d.csv"]
    cap = cv2.VideoCapture(str(tmp_path / "o.avi"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == N
    cap.release()
    left = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".fake"))
    assert left == ["d.csv", "o.avi", "t.csv", "t.csv.run.json"]  # no temp, lock or .partial
    # record left; the finished CSV keeps its run record (issue 23)


# -- 3. two runs on one output ---------------------------------------------------------------


def test_d3_two_concurrent_runs_on_one_output(clip, reference, tmp_path):
    args = [clip, "--model", "fake", *BOXES, "--out", "t.csv", "--dlc", "d.csv", "--quiet"]
    gate = tmp_path.parent / f"{tmp_path.name}.gate"  # the first run waits at frame 2 for it
    first = subprocess.Popen(child_command(*args, gate=gate), cwd=tmp_path, env=child_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.time() + 60
        while not partial_path(tmp_path / "t.csv").exists() and time.time() < deadline:
            assert first.poll() is None, first.communicate()
            time.sleep(0.02)
        second = run_child(*args, cwd=tmp_path)  # the first holds the lock, whatever the load
    finally:
        gate.touch()
    out, err = first.communicate(timeout=120)
    assert first.returncode == 0, err
    msg = assert_one_line_error(second)
    assert "t.csv" in msg and f"PID {first.pid}" in msg, msg
    assert (tmp_path / "t.csv").read_bytes() == reference["t.csv"]
    assert (tmp_path / "d.csv").read_bytes() == reference["d.csv"]


def test_d3_a_stale_lock_of_a_dead_process_is_taken_over(clip, reference, tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    (tmp_path / "t.csv.lock").write_text(f"{dead.pid}\n")
    r = run_child(clip, "--model", "fake", *BOXES, "--out", "t.csv", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "t.csv").read_bytes() == reference["t.csv"]
    assert not (tmp_path / "t.csv.lock").exists()


def test_d3_a_live_lock_holder_is_named(clip, tmp_path):
    from steptrack.files.locks import OutputLock

    with OutputLock(tmp_path / "t.csv"):
        r = run_child(clip, "--model", "fake", *BOXES, "--out", "t.csv", "--quiet", cwd=tmp_path)
    msg = assert_one_line_error(r)
    assert f"PID {os.getpid()}" in msg and "another steptrack run" in msg, msg
    assert not (tmp_path / "t.csv").exists() and not partial_path(tmp_path / "t.csv").exists()


# -- 6. a full disk, for every kind of output ------------------------------------------------


@pytest.fixture()
def small_disk(tmp_path):
    """A 2 MiB tmpfs (skipped only where mounting one is not permitted)."""
    d = tmp_path / "disk"
    reason = mount_tmpfs(d, "2m")
    if reason:
        pytest.skip(reason)
    yield d
    unmount(d)


# kind -> (output options with DISK for the full disk, bytes left free, the final path)
FULL_DISK = {
    "tracks_csv": (["--out", "DISK/t.csv"], 8192, "DISK/t.csv"),
    "dlc_h5": (["--out", "t.csv", "--dlc", "DISK/d.h5"], 16384, "DISK/d.h5"),
    "dlc_csv": (["--out", "t.csv", "--dlc", "DISK/d.csv"], 4096, "DISK/d.csv"),
    "slp": (["--out", "t.csv", "--slp", "DISK/s.slp"], 16384, "DISK/s.slp"),
    "overlay_mp4": (["--out", "t.csv", "--video-out", "DISK/o.mp4"], 16384, "DISK/o.mp4"),
    "overlay_avi": (["--out", "t.csv", "--video-out", "DISK/o.avi"], 16384, "DISK/o.avi"),
}


@pytest.mark.parametrize("kind", list(FULL_DISK))
def test_d6_a_full_disk_is_a_one_line_error_and_no_final_file(kind, clip, small_disk, tmp_path):
    if kind == "dlc_h5":
        pytest.importorskip("tables")
    if kind == "slp":
        pytest.importorskip("sleap_io")
    opts, leave, final = FULL_DISK[kind]
    opts = [o.replace("DISK", str(small_disk)) for o in opts]
    final_path = Path(final.replace("DISK", str(small_disk)))
    filler = fill_disk(small_disk, leave)
    r = run_child(clip, "--model", "fake", *BOXES, *opts, "--quiet", cwd=tmp_path)
    msg = assert_one_line_error(r)
    assert "wrote" not in r.stdout + r.stderr
    assert str(final_path) in msg or final_path.name in msg, msg
    assert not final_path.exists()
    left = sorted(p.name for p in small_disk.iterdir() if p != filler)
    assert left == (["t.csv.partial", "t.csv.partial.json"] if kind == "tracks_csv" else []), left
    # Space freed: --resume finishes the run (the extras from the finished CSV, the rest by
    # replaying the .partial).
    assert "--resume" in msg
    filler.unlink()
    r = run_child(clip, "--model", "fake", *BOXES, *opts, "--quiet", "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert final_path.exists()
    tracks = final_path if kind == "tracks_csv" else tmp_path / "t.csv"
    assert read_tracks(tracks).frames.tolist() == list(range(N))
    assert [p.name for p in final_path.parent.glob("t.csv.*")] == (  # only its run record
        ["t.csv.run.json"] if kind == "tracks_csv" else []
    )
    assert not list(tmp_path.glob("t.csv.partial*")) and not list(small_disk.glob(".*"))
