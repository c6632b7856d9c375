"""Issue 23 (reliability round 3): one test (or family) per numbered defect.

Each was run against the code of 17a363b first and failed there. The output rule over
every command is in ``test_reliability_r3_outputs.py``. Train and export need a real run:
one tiny run on the openfield project (a 32-wide network, 2 steps) is trained once here.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from steptrack import cli
from steptrack.errors import InputError, OutputError, StepError

from .reliability_support import child_env, write_clip
from .support import FLY_SLP, OPENFIELD, TINY

BOX = "10,20,30,24"
pytestmark = pytest.mark.usefixtures("alarm")  # the defects include hangs


def one_line(capsys, rc: int) -> str:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("steptrack: error: "), err
    return lines[0]


def tree(p: Path) -> dict[str, bytes]:
    return {str(f.relative_to(p)): f.read_bytes() for f in sorted(p.rglob("*")) if f.is_file()}


def dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """The tiny config (a cache folder of its own)."""
    d = tmp_path_factory.mktemp("tiny")
    (d / "tiny.toml").write_text(TINY + f'\n[data]\ncache_dir = "{(d / "cache").as_posix()}"\n')
    return d / "tiny.toml"


@pytest.fixture(scope="module")
def run_dir(tiny, tmp_path_factory) -> Path:
    """A finished tiny train run (2 steps); tests that change it copy it first."""
    pytest.importorskip("torch")
    run = tmp_path_factory.mktemp("run") / "run"
    argv = [
        "train",
        str(OPENFIELD),
        "--out",
        str(run),
        "--config",
        str(tiny),
        "--max-steps",
        "2",
        "--quiet",
    ]
    assert cli.main(argv) == 0
    return run


# -- 1. export deletes the target folder ---------------------------------------------------


def test_d1_export_never_deletes_a_folder_it_did_not_make(run_dir, tmp_path, capsys, monkeypatch):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "thesis.tex").write_text("years of work")
    for target in (user, run_dir):
        before = tree(target)
        line = one_line(capsys, cli.main(["export", str(run_dir), str(target), "--quiet"]))
        assert "is not a steptrack model bundle" in line and tree(target) == before
    monkeypatch.chdir(user)  # `cd scratch; steptrack export RUN .`
    one_line(capsys, cli.main(["export", str(run_dir), ".", "--quiet"]))
    assert (user / "thesis.tex").read_text() == "years of work"


def test_d1_export_overwrite_replaces_only_a_bundle(run_dir, tmp_path, capsys):
    bundle = tmp_path / "b"
    bundle.mkdir()
    (bundle / "model.json").write_text('{"name": "old"}')
    (bundle / "frame.onnx").write_bytes(b"old graph")
    rc = cli.main(["export", str(run_dir), str(bundle), "--quiet"])
    assert "pass --overwrite" in one_line(capsys, rc)
    assert cli.main(["export", str(run_dir), str(bundle), "--quiet", "--overwrite"]) == 0
    assert json.loads((bundle / "model.json").read_text())["export_check"]["max_abs_diff"] < 1e-3
    assert (bundle / "frame.onnx").read_bytes() != b"old graph"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]  # no temp or old copy left


# -- 2. train overwrites folders -----------------------------------------------------------


def test_d2_train_refuses_a_user_folder_and_an_existing_run(run_dir, tiny, tmp_path, capsys):
    user = tmp_path / "userdir"
    user.mkdir()
    (user / "config.toml").write_text("mine = 1\n")
    (user / "split.json").write_text("{}")
    before = tree(user)
    argv = ["--config", str(tiny), "--max-steps", "1", "--quiet"]
    line = one_line(capsys, cli.main(["train", str(OPENFIELD), "--out", str(user), *argv]))
    assert "not a steptrack train run" in line and tree(user) == before
    before = tree(run_dir)
    line = one_line(capsys, cli.main(["train", str(OPENFIELD), "--out", str(run_dir), *argv]))
    assert "--resume" in line and "--overwrite" in line and tree(run_dir) == before


def test_d2_train_overwrite_starts_a_run_again(run_dir, tiny, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    (run / "notes.md").write_text("mine")
    assert (
        cli.main(
            [
                "train",
                str(OPENFIELD),
                "--out",
                str(run),
                "--config",
                str(tiny),
                "--max-steps",
                "1",
                "--overwrite",
                "--quiet",
            ]
        )
        == 0
    )
    assert json.loads((run / "summary.json").read_text())["steps"] == 1
    assert (run / "notes.md").read_text() == "mine"  # only the run's own files go


# -- 10. train --resume with changed inputs ------------------------------------------------


def test_d10_train_resume_refuses_other_labels_or_config(run_dir, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    line = one_line(
        capsys, cli.main(["train", str(FLY_SLP), "--out", str(run), "--resume", "--quiet"])
    )
    assert "not" in line and str(FLY_SLP) in line
    over = tmp_path / "lr.toml"
    over.write_text("[optim]\nlr = 0.5\nbatch_size = 2\n")
    line = one_line(
        capsys,
        cli.main(
            [
                "train",
                str(OPENFIELD),
                "--out",
                str(run),
                "--config",
                str(over),
                "--resume",
                "--quiet",
            ]
        ),
    )
    assert "optim.lr" in line and "0.5" in line
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


# -- 14. tracebacks: checkpoints and existing files (nested JSON: test_reliability_r3_more.py)


def test_d14_garbage_checkpoints_and_existing_files_are_one_line(run_dir, tmp_path, capsys):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x80\x02not a pickle at all" * 10)
    f = tmp_path / "existing_file"
    f.write_text("mine")
    for argv in (
        ["export", str(garbage), str(tmp_path / "B")],
        ["export", str(run_dir), str(f)],
        ["train", str(OPENFIELD), "--out", str(tmp_path / "r"), "--init-from", "/etc/passwd"],
        ["train", str(OPENFIELD), "--out", str(tmp_path / "r"), "--init-from", str(garbage)],
        ["train", str(OPENFIELD), "--out", str(f)],
    ):
        one_line(capsys, cli.main([*argv, "--quiet"]))
    assert f.read_text() == "mine" and not (tmp_path / "r").exists()


# -- 3. batch overwrites an input video ----------------------------------------------------


def test_d3_batch_never_writes_over_an_input_video(tmp_path, capsys):
    pytest.importorskip("distributed")
    vx = tmp_path / "vx"
    vx.mkdir()
    write_clip(vx / "a.avi", 4)
    write_clip(vx / "a.overlay.mp4", 4, fourcc="mp4v")  # the user's own video
    before = tree(vx)
    boxes = tmp_path / "b.json"
    boxes.write_text(json.dumps([{"id": "0", "box": [10, 20, 30, 24]}]))
    rc = cli.main(
        ["batch", str(vx), "--boxes", str(boxes), "--out", str(vx), "--video-out", "--quiet"]
    )
    assert "would overwrite the input video" in one_line(capsys, rc)
    assert tree(vx) == before


# -- 4. the stale-temp sweeper -------------------------------------------------------------


def test_d4_files_named_like_dead_temps_are_never_swept(fake, clip, tmp_path):
    pid = dead_pid()
    video = tmp_path / f".rec.{pid}-deadbeef.tmp.mp4"
    shutil.copy(clip, video)
    boxes = tmp_path / f".t.{pid}-0badf00d.tmp.json"
    boxes.write_text(json.dumps([{"id": "0", "box": [10, 20, 30, 24]}]))
    other = tmp_path / f".t.{pid}-12345678.tmp.txt"
    other.write_text("unrelated")
    kept = {p: p.read_bytes() for p in (video, boxes, other)}
    assert (
        cli.main(
            [
                "track",
                str(video),
                "--model",
                "fake",
                "--box",
                BOX,
                "--max-frames",
                "5",
                "--video-out",
                "rec.mp4",
                "--out",
                "rec.csv",
                "--quiet",
            ]
        )
        == 0
    )
    assert (
        cli.main(
            [
                "track",
                str(clip),
                "--model",
                "fake",
                "--boxes",
                str(boxes),
                "--max-frames",
                "5",
                "--out",
                "t.csv",
                "--quiet",
            ]
        )
        == 0
    )
    assert {p: p.read_bytes() for p in kept} == kept


# -- 5. special output paths (every command: test_reliability_r3_outputs.py) ---------------


def test_d5_writers_refuse_links_fifos_and_devices(tmp_path):
    from steptrack.files.atomic import write_text

    target = tmp_path / "target.json"
    target.write_text("old")
    (tmp_path / "link.json").symlink_to(target)
    os.mkfifo(tmp_path / "fifo.json")
    for name in ("link.json", "fifo.json"):
        with pytest.raises(OutputError, match="regular files"):
            write_text(tmp_path / name, "new")
    assert (tmp_path / "link.json").is_symlink() and target.read_text() == "old"
    assert (tmp_path / "fifo.json").is_fifo()


# -- 6. tiny boxes -------------------------------------------------------------------------


def test_d6_tiny_boxes_are_refused_before_any_allocation(fake, clip, tmp_path, capsys):
    for box in ("1,1,0.001,0.001", "100,10,0.1,0.1"):
        rc = cli.main(["track", str(clip), "--model", "fake", "--box", box, "--quiet"])
        assert "too small" in one_line(capsys, rc)
    reinit = tmp_path / "r.json"
    reinit.write_text(json.dumps([{"id": "0", "frame": 3, "box": [1, 1, 0.001, 0.001]}]))
    rc = cli.main(
        ["track", str(clip), "--model", "fake", "--box", BOX, "--reinit", str(reinit), "--quiet"]
    )
    assert "too small" in one_line(capsys, rc)


def test_d6_the_sweep_grid_is_bounded_for_any_target_size():
    from steptrack.model.spec import CropGeometry
    from steptrack.tracking.reacquire import sweep_centers
    from steptrack.tracking.tracker import TrackerConfig

    cfg, g = TrackerConfig(), CropGeometry()
    for size in (1e-3, 0.1, 2.0):  # a speck: the grid stays a few thousand tiles
        grid = sweep_centers(np.zeros(2), np.array([size, size]), (1920, 1080), g, cfg)
        assert len(grid) <= 5000
    normal = sweep_centers(np.zeros(2), np.array([110.0, 110.0]), (1920, 1080), g, cfg)
    assert len(normal) < 200  # untouched for real animals


# -- 7. train's prefetch thread ------------------------------------------------------------


def test_d7_a_missing_labelled_image_fails_train_in_one_line(run_dir, tiny, tmp_path):
    project = tmp_path / "openfield"
    shutil.copytree(OPENFIELD, project)
    test_side = {e["source"] for e in json.loads((run_dir / "split.json").read_text())["test"]}
    for img in (project / "labeled-data").rglob("img*.png"):
        if img.name not in test_side:  # validation still reads; the batch thread does not
            img.unlink()
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "steptrack.cli",
            "train",
            str(project),
            "--out",
            str(tmp_path / "run"),
            "--config",
            str(tiny),
            "--max-steps",
            "3",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        env=child_env(),
    )
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("steptrack")]
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and len(lines) == 1, r.stderr
    assert "training batch of step 1: image not found" in lines[0], r.stderr


def test_d7_prefetcher_errors_reach_the_main_thread():
    pytest.importorskip("torch")
    from steptrack.export import batches

    class Broken:
        def sample_batch(self, rng, n):
            raise InputError("img7.png: image not found")

    pre = batches.Prefetcher(Broken(), 0, 1, 2, False)
    with pytest.raises(StepError, match="image not found"):
        pre.get()
    pre.close()


# -- 8. --scheduler at something that is not Dask ------------------------------------------


def _server(reply: bytes | None) -> tuple[socket.socket, str]:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            if reply is not None:
                conn.sendall(reply)
            threading.Timer(30, conn.close).start()

    threading.Thread(target=serve, daemon=True).start()
    return srv, f"tcp://127.0.0.1:{srv.getsockname()[1]}"


@pytest.mark.parametrize("reply", [None, b"HTTP/1.0 200 OK\r\nServer: x\r\n\r\nhello"])
def test_d8_a_non_dask_scheduler_is_refused_in_one_line(reply, tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    import steptrack.batch.run as batch_run

    monkeypatch.setattr(batch_run, "HANDSHAKE_TIMEOUT_S", 1.0, raising=False)
    srv, address = _server(reply)
    vx = tmp_path / "vx"
    vx.mkdir()
    write_clip(vx / "a.avi", 4)
    boxes = tmp_path / "b.json"
    boxes.write_text(json.dumps([{"id": "0", "box": [10, 20, 30, 24]}]))
    try:
        rc = cli.main(
            [
                "batch",
                str(vx),
                "--boxes",
                str(boxes),
                "--out",
                str(tmp_path / "o"),
                "--scheduler",
                address,
                "--quiet",
            ]
        )
    finally:
        srv.close()
    assert "not a Dask scheduler" in one_line(capsys, rc)
