"""Issue 30 (reliability round 4), items 1, 2, 4, 7, 13 and 14: what a command may claim.

- Lock and temp names: every command that writes outputs (track, batch, demo, live, boxes,
  eval --json, analyze) finds a symbolic link to a user file, or a user's own file, at each
  lock / temp name it uses; both survive untouched, and the command refuses in one line
  naming the name, or runs without following them (property-style, over every command).
- A command recovers only what its own record lists: ``live --resume`` never adopts a
  ``track`` run's ``.partial``; ``track --resume`` never certifies a CSV its record did not
  finish.
- A failed or stopped ``live`` start leaves the folder as it found it, and a ``live.json``
  without a snapshot is taken over by the next start.
- ``live --out`` is claimed like every other output.
- Sizes are bounded (targets, ``--segment``, ``--queue``); API arguments are StepErrors.

Refusals come before any work; the live runs track a 4-frame clip of the demo video.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import steptrack
import steptrack.model.bundle
from steptrack import cli
from steptrack.errors import InputError, OutputError, ParameterError

from .live_support import BOXES, CLIP, ROOT
from .reliability_support import child_env, run_child, write_clip
from .support import FLY_SLP

REAL_LOAD = steptrack.model.bundle.load
BOX = "10,20,30,24"
USER = b"the user's own bytes\n"
pytestmark = pytest.mark.usefixtures("alarm")


def one_line(capsys, rc: int) -> str:
    """The one error line of a refused command (exit status 2, no traceback)."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("steptrack: error: "), err
    return lines[0]


@pytest.fixture(scope="module")
def short_clip(tmp_path_factory) -> Path:
    """The demo clip's first 4 frames (MJPG): a live run that ends by itself in seconds."""
    import cv2

    path = tmp_path_factory.mktemp("short") / "short.avi"
    cap = cv2.VideoCapture(str(CLIP))
    frames = [cap.read()[1] for _ in range(4)]
    cap.release()
    h, w = frames[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (w, h))
    for f in frames:
        out.write(f)
    out.release()
    return path


@pytest.fixture(scope="module")
def one_box(tmp_path_factory) -> Path:
    """The demo boxes cut to their first box (fly0)."""
    p = tmp_path_factory.mktemp("boxes") / "one.json"
    p.write_text(json.dumps(json.loads(BOXES.read_text())[:1]))
    return p


def live_argv(source: Path | str, out: Path, *extra: str, boxes: Path | None = None) -> list[str]:
    argv = ["live", str(source), "--out", str(out), "--drop", "none", "--quiet", *extra]
    return argv + (["--boxes", str(boxes)] if boxes is not None else [])


# -- the property test: planted links and user files at every lock / temp name ------------


def plant(path: Path, kind: str) -> object:
    """A symlink to a user file, or a user file, at ``path``; what must not change."""
    if kind == "symlink":
        target = path.with_name(path.name.lstrip(".") + ".user-target")
        target.write_bytes(USER)
        path.symlink_to(target)
        return ("link", os.readlink(path), target, USER)
    path.write_bytes(USER)
    return ("file", os.lstat(path).st_ino, USER)


def unchanged(path: Path, before: object) -> bool:
    """Whether the planted thing at ``path`` is exactly as planted."""
    if before[0] == "link":
        _, link, target, data = before  # type: ignore[misc]
        return (path.is_symlink() and os.readlink(path) == link
                and Path(target).read_bytes() == data)  # fmt: skip
    _, ino, data = before  # type: ignore[misc]
    return (not path.is_symlink() and os.lstat(path).st_ino == ino
            and path.read_bytes() == data)  # fmt: skip


def _tracks_csv(tmp_path: Path, clip: Path) -> Path:
    out = tmp_path / "in.tracks.csv"
    assert (
        cli.main(
            [
                "track",
                str(clip),
                "--model",
                "fake",
                "--box",
                BOX,
                "--max-frames",
                "4",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    return out


def _fly_tracks(path: Path) -> Path:
    """Three frames of one target with the flies model's keypoints (an eval input)."""
    from steptrack.io.tracks import TracksWriter
    from steptrack.results import FrameResult, TargetResult

    keypoints = REAL_LOAD("flies").spec.keypoints
    with TracksWriter(path, keypoints) as w:
        for f in range(3):
            kp = np.column_stack(
                [
                    np.arange(len(keypoints)) + 600.0,
                    np.full(len(keypoints), 200.0),
                    np.full(len(keypoints), 0.9),
                ]
            )
            box = np.array([600, 180, 700, 260.0])
            w.write(f, FrameResult(f, (TargetResult("0", box, 0.9, kp, False, False),)), ["0"])
    return path


def _case(command: str, tmp_path: Path, clip: Path) -> tuple[list[str], list[Path]]:
    """(argv, the lock / temp names it uses) of a command writing into ``tmp_path / "o"``."""
    o = tmp_path / "o"
    if command == "track":
        t = o / "t.csv"
        argv = [
            "track",
            str(clip),
            "--model",
            "fake",
            "--box",
            BOX,
            "--max-frames",
            "3",
            "--out",
            str(t),
            "--video-out",
            str(o / "ov.mp4"),
            "--quiet",
        ]
        return argv, [
            o / "t.csv.lock",
            o / "ov.mp4.lock",
            o / "t.csv.partial",
            o / "t.csv.partial.json",
            o / "t.csv.run.json",
        ]
    if command == "batch":
        videos = tmp_path / "videos"
        videos.mkdir()
        write_clip(videos / "v.avi", 3)
        boxes = tmp_path / "b.json"
        boxes.write_text('[{"id": "0", "box": [10, 20, 30, 24]}]')
        return (
            ["batch", str(videos), "--boxes", str(boxes), "--out", str(o), "--quiet"],
            [o / "summary.csv.lock"],
        )
    if command == "demo":
        return (
            ["demo", "--out", str(o), "--quiet"],
            [
                o / "demo.tracks.csv.lock",
                o / "demo.overlay.mp4.lock",
                o / "demo.tracks.csv.partial",
            ],
        )
    if command == "live":
        return (
            live_argv(clip, o, "--box", BOX),
            [o / "live.lock", o / "live.json", o / "state.npz"],
        )
    if command == "boxes":
        return (
            ["boxes", str(FLY_SLP), "--frame", "2400", "--out", str(o / "b.json")],
            [o / "b.json.lock"],
        )
    if command == "eval":
        t = _fly_tracks(tmp_path / "fly.tracks.csv")
        return (
            ["eval", str(t), str(FLY_SLP), "--frames", "0:3", "--json", str(o / "e.json")],
            [o / "e.json.lock"],
        )
    if command == "analyze":
        return (
            ["analyze", str(_tracks_csv(tmp_path, clip)), "--fps", "25", "--out", str(o)],
            [o / "speed.csv.lock", o / "summary.csv.lock"],
        )
    raise AssertionError(command)


COMMANDS = ["track", "batch", "demo", "live", "boxes", "eval", "analyze"]


@pytest.mark.parametrize("kind", ["symlink", "user_file"])
@pytest.mark.parametrize("command", COMMANDS)
def test_planted_links_and_files_at_lock_and_temp_names_survive(
    command, kind, fake, clip, tmp_path, capsys, monkeypatch
):
    if command == "batch":
        pytest.importorskip("distributed")
    if command == "demo":
        monkeypatch.setattr(steptrack.model.bundle, "load", REAL_LOAD)
    argv, names = _case(command, tmp_path, clip)
    (tmp_path / "o").mkdir()
    for name in names:
        before = {name: plant(name, kind)}
        capsys.readouterr()
        rc = cli.main(argv)
        err = capsys.readouterr().err
        assert unchanged(name, before[name]), (name, err)
        assert "Traceback" not in err, err
        if rc == 2:  # refused: one line naming the planted name
            lines = err.strip().splitlines()
            assert len(lines) == 1 and name.name in lines[0], err
        else:  # proceeded (a name this command does not use): without following it
            assert rc == 0, err
        # nothing else beside it was removed: clean up for the next name, leaving the rest
        name.unlink()
        for p in (tmp_path / "o").iterdir():
            if p.is_symlink() or p.suffix == ".user-target":
                continue
            if p.is_dir():
                import shutil

                shutil.rmtree(p)
            else:
                p.unlink()


# -- 1. lock files never follow links nor replace user files ---------------------------------


def test_1_a_symlinked_lock_is_refused_and_its_target_kept(fake, clip, tmp_path, capsys):
    precious = tmp_path / "p.txt"
    precious.write_text("precious\n")
    (tmp_path / "t1.csv.lock").symlink_to(precious)
    rc = cli.main(
        [
            "track",
            str(clip),
            "--model",
            "fake",
            "--box",
            BOX,
            "--max-frames",
            "3",
            "--out",
            str(tmp_path / "t1.csv"),
            "--quiet",
        ]
    )
    line = one_line(capsys, rc)
    assert "t1.csv.lock" in line and "symbolic link" in line, line
    assert precious.read_text() == "precious\n" and (tmp_path / "t1.csv.lock").is_symlink()
    assert not (tmp_path / "t1.csv").exists()


def test_1_a_user_file_at_a_lock_name_is_refused_and_kept(fake, clip, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "live.lock").write_bytes(USER)
    rc = cli.main(live_argv(clip, out, "--box", BOX))
    line = one_line(capsys, rc)
    assert "live.lock" in line and "not a steptrack lock" in line, line
    assert (out / "live.lock").read_bytes() == USER


def test_1_a_stale_steptrack_lock_is_taken_over(fake, clip, tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    (tmp_path / "t.csv.lock").write_text(f"{dead.pid}\n")
    assert (
        cli.main(
            [
                "track",
                str(clip),
                "--model",
                "fake",
                "--box",
                BOX,
                "--max-frames",
                "3",
                "--out",
                str(tmp_path / "t.csv"),
                "--quiet",
            ]
        )
        == 0
    )
    assert (tmp_path / "t.csv").is_file() and not (tmp_path / "t.csv.lock").exists()


def test_1_the_lock_api_refuses_links_and_foreign_content(tmp_path):
    from steptrack.files.locks import OutputLock, parse_lock

    (tmp_path / "a.lock").symlink_to(tmp_path / "nowhere")  # dangling: O_CREAT would make it
    with pytest.raises(OutputError, match="symbolic link"):
        OutputLock(tmp_path / "a").acquire()
    assert not (tmp_path / "nowhere").exists()
    os.mkfifo(tmp_path / "f.lock")
    with pytest.raises(OutputError, match="FIFO"):
        OutputLock(tmp_path / "f").acquire()
    assert parse_lock("123\n.o.123-0123abcd.tmp.mp4\n", "o.mp4") == (
        123,
        [".o.123-0123abcd.tmp.mp4"],
    )
    for text in ("", "123", "precious\n", "123\n../etc/passwd\n", "0\n"):
        assert parse_lock(text, "o.mp4") is None, text


# -- 2. a command recovers only what its own record lists --------------------------------------


def test_2_live_resume_leaves_a_track_runs_partial_alone(
    short_clip, one_box, clip, tmp_path, capsys
):
    out = tmp_path / "rp"
    assert cli.main(live_argv(short_clip, out, boxes=one_box)) == 0
    # A track run into the live folder, killed (-9) at frame 10 of 30 (fake tracker).
    r = run_child(
        clip,
        "--model",
        "fake",
        "--box",
        BOX,
        "--out",
        str(out / "exp.tracks.csv"),
        "--quiet",
        kill_at=10,
        flush=1,
        cwd=tmp_path,
    )
    assert r.returncode == -signal.SIGKILL, r.stderr
    part = out / "exp.tracks.csv.partial"
    kept = part.read_bytes()
    segments = json.loads((out / "live.json").read_text())["segments"]
    assert cli.main(live_argv(short_clip, out, "--resume")) == 0
    assert part.read_bytes() == kept and not (out / "exp.tracks.csv").exists()
    assert "exp.tracks.csv" not in json.loads((out / "live.json").read_text())["segments"]
    assert len(json.loads((out / "live.json").read_text())["segments"]) == len(segments) + 1


def test_2_live_resume_recovers_its_own_open_segment(short_clip, one_box, tmp_path):
    out = tmp_path / "rp"
    assert cli.main(live_argv(short_clip, out, boxes=one_box)) == 0
    rec = json.loads((out / "live.json").read_text())
    # As a kill -9 leaves it: the segment still open, listed by the record as open.
    seg = rec["segments"].pop()
    os.replace(out / seg, out / (seg + ".partial"))
    rec["open"] = [seg]
    (out / "live.json").write_text(json.dumps(rec))
    assert cli.main(live_argv(short_clip, out, "--resume")) == 0
    assert (out / seg).is_file() and seg in json.loads((out / "live.json").read_text())["segments"]


def test_2_track_resume_refuses_a_csv_its_record_did_not_finish(clip, tmp_path, capsys):
    out = tmp_path / "exp.tracks.csv"
    r = run_child(
        clip,
        "--model",
        "fake",
        "--box",
        BOX,
        "--out",
        str(out),
        "--quiet",
        kill_at=10,
        flush=1,
        cwd=tmp_path,
    )
    assert r.returncode == -signal.SIGKILL, r.stderr
    os.replace(tmp_path / "exp.tracks.csv.partial", out)  # what the old live --resume did
    truncated = out.read_bytes()
    r = run_child(
        clip,
        "--model",
        "fake",
        "--box",
        BOX,
        "--out",
        str(out),
        "--resume",
        "--quiet",
        cwd=tmp_path,
    )
    assert r.returncode == 2 and "not the CSV its run record" in r.stderr, r.stderr
    assert not (tmp_path / "exp.tracks.csv.run.json").exists() and out.read_bytes() == truncated


def test_2_track_resume_still_writes_the_extras_of_its_own_finished_csv(fake, clip, tmp_path):
    from steptrack.job.record import finished_record, read_record, record_path

    out = tmp_path / "t.csv"
    base = ["track", str(clip), "--model", "fake", "--box", BOX, "--out", str(out), "--quiet"]
    assert cli.main(base) == 0
    # A run whose DLC file failed after the CSV was finished: its record names the CSV.
    done = json.loads((tmp_path / "t.csv.run.json").read_text())
    rec = {k: v for k, v in done.items() if k not in ("outputs", "max_frames")}
    record_path(out).write_text(json.dumps(finished_record(rec, out)))
    (tmp_path / "t.csv.run.json").unlink()
    assert read_record(record_path(out))["finished"]["size"] == out.stat().st_size
    assert cli.main([*base, "--resume"]) == 0
    assert (tmp_path / "t.csv.run.json").is_file() and not record_path(out).exists()


# -- 4. a failed or stopped start leaves the folder as it found it ---------------------------


@pytest.fixture()
def busy_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    yield s.getsockname()[1]
    s.close()


def test_4_a_serve_that_cannot_bind_leaves_nothing(
    short_clip, one_box, tmp_path, capsys, busy_port
):
    new, empty = tmp_path / "new", tmp_path / "empty"
    empty.mkdir()
    for out in (new, empty):
        for serve in (str(busy_port), "1.2.3.4:1"):
            line = one_line(
                capsys, cli.main(live_argv(short_clip, out, "--serve", serve, boxes=one_box))
            )
            assert "--serve" in line, line
    assert not new.exists() and list(empty.iterdir()) == []
    assert cli.main(live_argv(short_clip, empty, boxes=one_box)) == 0  # the next start works


def test_4_a_live_json_without_a_snapshot_is_taken_over(short_clip, one_box, tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(live_argv(short_clip, out, boxes=one_box)) == 0
    rec = json.loads((out / "live.json").read_text())
    for p in out.iterdir():  # as a start killed after writing live.json left it
        p.unlink()
    rec["segments"] = []
    (out / "live.json").write_text(json.dumps(rec))
    assert cli.main(live_argv(short_clip, out, boxes=one_box)) == 0  # a fresh start takes it
    assert (out / "state.npz").is_file()
    assert len(json.loads((out / "live.json").read_text())["segments"]) == 1


def test_4_resume_of_a_live_json_without_a_snapshot_starts_from_its_boxes(
    short_clip, one_box, tmp_path, capsys
):
    out = tmp_path / "run"
    assert cli.main(live_argv(short_clip, out, boxes=one_box)) == 0
    rec = json.loads((out / "live.json").read_text())
    for p in out.iterdir():  # as a start killed after writing live.json left it
        p.unlink()
    rec["segments"] = []
    (out / "live.json").write_text(json.dumps(rec))
    assert cli.main(live_argv(short_clip, out, "--resume")) == 0  # (a service restarts it)
    assert (out / "state.npz").is_file()
    rec["ids"], rec["boxes"] = [], []  # --init auto killed before it found its targets
    for p in out.iterdir():
        p.unlink()
    (out / "live.json").write_text(json.dumps(rec))
    rc = cli.main(live_argv(short_clip, out, "--resume"))
    assert "never tracked a frame" in one_line(capsys, rc)


class Gate:
    """A processor whose construction (during a live start) says so in $R4_GATE.started,
    then waits until $R4_GATE.go exists or 60 s pass: the start is held at a known point."""

    def __init__(self) -> None:
        gate = Path(os.environ["R4_GATE"])
        gate.with_suffix(".started").write_text("1")
        deadline = time.monotonic() + 60
        while not gate.with_suffix(".go").exists() and time.monotonic() < deadline:
            time.sleep(0.02)

    def process(self, result, frame) -> None:
        pass

    def close(self) -> None:
        pass


def test_4_sigterm_during_the_start_leaves_the_folder_as_it_was(short_clip, one_box, tmp_path):
    out = tmp_path / "run"
    gate = tmp_path / "gate"
    env = {**child_env(), "R4_GATE": str(gate)}
    argv = live_argv(short_clip, out, "--processor", f"{__name__}:Gate", boxes=one_box)
    p = subprocess.Popen(
        [sys.executable, "-m", "steptrack.cli", *argv],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not gate.with_suffix(".started").exists():  # held in the start, lock taken
            assert p.poll() is None and time.monotonic() < deadline, p.communicate()
            time.sleep(0.02)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130 and "Traceback" not in err, err
    assert not out.exists()  # made by this start: removed, lock and all


# -- 7. live --out is claimed like other outputs --------------------------------------------


@pytest.mark.parametrize(
    "case",
    ["file", "fifo", "devnull", "dangling", "dir_link", "user_state", "user_record", "proc", "sys"],
)
def test_7_live_out_is_claimed(case, tmp_path, capsys):
    out: Path | str = tmp_path / "out"
    real = tmp_path / "real"
    if case == "file":
        Path(out).write_bytes(USER)
    elif case == "fifo":
        os.mkfifo(out)
    elif case == "devnull":
        out = "/dev/null"
    elif case == "dangling":
        Path(out).symlink_to(tmp_path / "nowhere")
    elif case == "dir_link":
        real.mkdir()
        Path(out).symlink_to(real)
    elif case in ("user_state", "user_record"):
        Path(out).mkdir()
        (Path(out) / ("state.npz" if case == "user_state" else "live.json")).write_bytes(USER)
    else:
        out = f"/{case}/x"
    rc = cli.main(live_argv(CLIP, Path(out), "--box", "455,36,128,84"))
    line = one_line(capsys, rc)
    assert str(out) in line, line
    if case in ("user_state", "user_record"):
        name = "state.npz" if case == "user_state" else "live.json"
        assert (Path(out) / name).read_bytes() == USER
        assert sorted(p.name for p in Path(out).iterdir()) == [name]
    if case == "dir_link":
        assert list(real.iterdir()) == []
    assert not (tmp_path / "nowhere").exists()


# -- 13. sizes are bounded ----------------------------------------------------------------------


def test_13_too_many_targets_are_refused_before_loading(fake, clip, tmp_path, capsys):
    boxes = tmp_path / "many.json"
    boxes.write_text(json.dumps([{"id": str(i), "box": [1, 1, 10, 10]} for i in range(100)]))
    out = tmp_path / "t.csv"
    rc = cli.main(
        [
            "track",
            str(clip),
            "--model",
            "fake",
            "--boxes",
            str(boxes),
            "--out",
            str(out),
            "--max-frames",
            "2",
            "--quiet",
        ]
    )
    assert "at most 64" in one_line(capsys, rc) and not out.exists()
    rc = cli.main(live_argv("/no/such.mp4", tmp_path / "l", boxes=boxes))
    assert "at most 64" in one_line(capsys, rc) and not (tmp_path / "l").exists()
    rc = cli.main(live_argv("/no/such.mp4", tmp_path / "l", "--init", "auto", "--targets", "100"))
    assert "at most 64" in one_line(capsys, rc)
    with pytest.raises(InputError, match="at most 64"):
        steptrack.track(str(clip), np.tile([1.0, 1, 10, 10], (100, 1)), out=str(out))


@pytest.mark.parametrize("extra, message", [
    (["--segment", "0.001"], "--segment 0.001: segments are at least 1 s"),
    (["--queue", "1000000"], "--queue must be between 1 and 64"),
    (["--duration", ""], "--duration"),
])  # fmt: skip
def test_13_14_segment_queue_and_duration_bounds(extra, message, tmp_path, capsys):
    out = tmp_path / "l"
    rc = cli.main(live_argv("/no/such.mp4", out, "--box", BOX, *extra))
    assert message in one_line(capsys, rc) and not out.exists()


# -- 14. API and options ------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, name", [
    ({"video": 3}, "video"), ({"video": None}, "video"), ({}, "source"), ({"source": 3}, "source"),
    ({"source": "v.mp4", "boxes": {"a": [1, 1, 9, 9]}, "out": 5}, "out"),
])  # fmt: skip
def test_14_track_arguments_are_parameter_errors(kwargs, name):
    with pytest.raises(ParameterError) as e:
        steptrack.track(**kwargs)
    assert e.value.parameter == name and name in str(e.value)


def test_14_tracker_ids_are_strings_or_integers():
    from steptrack.tracking.tracker import target_ids

    assert target_ids([1, "b"], 2) == ["1", "b"] and target_ids(None, 2) == ["0", "1"]
    for bad in ([1, None], [1.5, 2], "ab", ["", "x"]):
        with pytest.raises(ParameterError, match="ids"):
            target_ids(bad, 2)


def test_14_a_failed_start_removes_only_a_folder_it_made(tmp_path, capsys):
    made = tmp_path / "a" / "b"
    rc = cli.main(live_argv("/no/such.mp4", made, "--box", BOX))
    assert "cannot open" in one_line(capsys, rc)
    assert not (tmp_path / "a").exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    assert cli.main(live_argv("/no/such.mp4", mine, "--box", BOX)) == 2
    assert mine.is_dir() and list(mine.iterdir()) == []


def test_14_the_busy_lock_message_names_the_real_lock_file(tmp_path, capsys):
    from steptrack.files.locks import OutputLock

    out = tmp_path / "run"
    out.mkdir()
    with OutputLock(out / "live", subject=f"{out} (a live run)"):
        line = one_line(capsys, cli.main(live_argv(CLIP, out, "--box", BOX)))
    assert f"lock file {out / 'live.lock'}" in line and f"{out / 'live'} is" not in line, line
    assert f"PID {os.getpid()}" in line


def test_14_opencv_prints_nothing_of_its_own_on_a_failed_open(tmp_path, capfd):
    with socket.socket() as s:  # a port with nobody listening: connection refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = cli.main(live_argv(f"tcp://127.0.0.1:{port}", tmp_path / "l", "--box", BOX))
    err = capfd.readouterr().err
    assert rc == 2 and "cannot open" in err, err
    assert "WARN" not in err and "[tcp @" not in err, err


# -- the rules: nothing secret is echoed --------------------------------------------------------


def test_a_url_password_is_never_printed(tmp_path, capfd):
    from steptrack.io.redact import redact

    assert redact("rtsp://admin:hunter2@cam:554/s x") == "rtsp://***:***@cam:554/s x"
    assert redact("http://host/a@b") == "http://host/a@b"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = cli.main(
        live_argv(f"rtsp://admin:hunter2@127.0.0.1:{port}/x", tmp_path / "l", "--box", BOX)
    )
    err = capfd.readouterr().err
    assert rc == 2 and "cannot open" in err and "hunter2" not in err, err
    assert "rtsp://***:***@127.0.0.1" in err
