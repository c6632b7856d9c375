"""The library job under every front end, and the tracker settings declared once.

One job run three ways (``steptrack track``, ``steptrack.track(...)``, a batch worker)
writes byte-identical CSVs with the shipped bundle; ``steptrack batch --static-camera``
tracks as ``steptrack track --static-camera`` does; a bundle's ``tracker`` block reaches
the API, the command line and the run record.
"""

from __future__ import annotations

import json
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import steptrack
from steptrack import cli
from steptrack.errors import BundleError, ParameterError
from steptrack.tracker_config import TrackerConfig, settings

ROOT = Path(__file__).resolve().parents[1]
FRAMES = 8


@pytest.fixture(scope="module")
def demo() -> tuple[Path, Path]:
    data = resources.files("steptrack.data")
    return Path(str(data / "demo_flies.mp4")), Path(str(data / "demo_flies_boxes.json"))


def _batch_worker(video: Path, boxes: Path, out: Path, static_camera: bool = False) -> Path:
    from steptrack.batch.tasks import Formats, make_tasks
    from steptrack.batch.videos import Entry
    from steptrack.batch.worker import run_task
    from steptrack.model.session import RunnerCache

    entry = Entry(video=video, boxes=boxes, max_frames=FRAMES)
    (task,) = make_tasks([entry], out, Formats(), 1, static_camera)
    (out / ".batch").mkdir(parents=True, exist_ok=True)
    assert isinstance(task.job, steptrack.TrackJob)
    assert run_task(task, RunnerCache())["status"] == "done"
    return task.tracks


def test_one_job_three_front_ends_byte_identical(demo, tmp_path):
    video, boxes = demo
    a, b = tmp_path / "cli.csv", tmp_path / "api.csv"
    assert cli.main(["track", str(video), "--boxes", str(boxes), "--max-frames", str(FRAMES),
                     "--threads", "1", "--out", str(a), "--quiet"]) == 0  # fmt: skip
    summary = steptrack.track(video, boxes, max_frames=FRAMES, threads=1, out=b)
    assert summary.status == "done" and summary.frames == FRAMES and summary.targets == 2
    assert summary.written == (b,)
    c = _batch_worker(video, boxes, tmp_path / "batch")
    text = a.read_bytes()
    assert len(text.splitlines()) == 1 + 2 * FRAMES
    assert b.read_bytes() == text and c.read_bytes() == text


def test_api_takes_boxes_in_code_and_names_bad_values(demo, tmp_path):
    video, boxes = demo
    given = {b["id"]: b["box"] for b in json.loads(boxes.read_text())}
    out = tmp_path / "d.csv"
    s = steptrack.run(steptrack.TrackJob(video, given, max_frames=3, out=out, quiet=True,
                                         threads=1))  # fmt: skip
    assert s.frames == 3 and out.read_text().splitlines()[1].split(",")[1] == "fly0"
    for kwargs, words in [({"tau": 1.5}, "tau must be between 0 and 1"),
                          ({"max_frames": 0}, "max_frames must be an integer >= 1"),
                          ({"taux": 0.5}, "unknown tracker setting taux")]:  # fmt: skip
        with pytest.raises(ParameterError, match=words):
            steptrack.track(video, given, out=tmp_path / "x.csv", **kwargs)
    with pytest.raises(ParameterError, match="targets N"):
        steptrack.TrackJob(video)
    assert not (tmp_path / "x.csv").exists()


def test_batch_static_camera_tracks_as_track_does(demo, tmp_path):
    pytest.importorskip("distributed")
    video, boxes = demo
    single = tmp_path / "single.csv"
    assert cli.main(["track", str(video), "--boxes", str(boxes), "--max-frames", str(FRAMES),
                     "--threads", "1", "--static-camera", "--out", str(single),
                     "--quiet"]) == 0  # fmt: skip
    out = tmp_path / "batch"
    manifest = tmp_path / "m.csv"
    manifest.write_text(f"video,boxes\n{video},{boxes}\n")
    r = subprocess.run(
        [sys.executable, "-m", "steptrack.cli", "batch", str(manifest),
         "--max-frames", str(FRAMES), "--static-camera", "--workers", "1",
         "--threads-per-worker", "1", "--out", str(out), "--quiet"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (out / "demo_flies.tracks.csv").read_bytes() == single.read_bytes()
    record = json.loads((out / ".batch" / "demo_flies.json").read_text())
    assert json.loads(record["fingerprint"])["static_camera"] is True


def test_a_batch_workers_tracker_has_the_blob_proposer(demo, tmp_path, monkeypatch):
    import steptrack.job.execute as execute
    from steptrack.autoinit.proposals import BlobProposer

    made = []
    real = execute.make_tracker

    def spy(plan, runners=None):
        made.append(real(plan, runners))
        return made[-1]

    monkeypatch.setattr(execute, "make_tracker", spy)
    _batch_worker(*demo, tmp_path / "b", static_camera=True)
    assert isinstance(made[0].proposer, BlobProposer)


# -- the settings, declared once --------------------------------------------------------------


def test_a_bundles_tracker_block_reaches_config_cli_and_record(tmp_path, monkeypatch):
    import dataclasses

    import steptrack.model.bundle
    from steptrack.model.spec import ModelSpec

    from .reliability_support import fake_bundle, install_fakes, write_clip

    spec = ModelSpec(
        name="b",
        keypoints=("a",),
        tau=0.7,
        min_update_interval=3,
        tracker={"tau": 0.55, "pcutoff": 0.4, "search_budget": 4},
    )
    cfg = TrackerConfig.from_spec(spec)
    assert (cfg.tau, cfg.min_update_interval, cfg.pcutoff, cfg.search_budget) == (0.55, 3, 0.4, 4)
    assert TrackerConfig.from_spec(spec, tau=0.3, pcutoff=None).tau == 0.3  # the caller wins
    again = ModelSpec.from_dict(json.loads(spec.to_json()))
    assert again.tracker == spec.tracker
    for block, words in [
        ({"tau": 2}, "model.json: tracker.tau must be between 0 and 1"),
        ({"threads": 2}, "tracker.threads is an option of the runner"),
        ({"reacquire": "yes"}, "tracker.reacquire must be true or false"),
    ]:
        with pytest.raises(BundleError, match=words):
            ModelSpec.from_dict({**json.loads(spec.to_json()), "tracker": block})
    # the command line and the run record read the block
    made = install_fakes(monkeypatch.setattr, tmp_path / ".bundles")
    base = fake_bundle(tmp_path / ".bundles" / "blk", "blk")
    bundle = dataclasses.replace(
        base, spec=dataclasses.replace(base.spec, tracker={"pcutoff": 0.4, "tau": 0.55})
    )
    monkeypatch.setattr(steptrack.model.bundle, "load", lambda name: bundle)
    monkeypatch.chdir(tmp_path)
    clip = write_clip(tmp_path / "c.avi", 6)
    common = [
        "track",
        str(clip),
        "--model",
        "blk",
        "--box",
        "10,10,30,20",
        "--max-frames",
        "4",
        "--quiet",
    ]
    assert cli.main([*common, "--out", "t.csv"]) == 0
    plan = made[-1].job
    assert (plan.config.tau, plan.config.pcutoff) == (0.55, 0.4)
    assert plan.record["tracker"]["pcutoff"] == 0.4
    assert cli.main([*common, "--tau", "0.3", "--out", "u.csv"]) == 0
    assert made[-1].job.config.tau == 0.3 and made[-1].job.config.pcutoff == 0.4


def test_every_cli_setting_is_an_option_with_its_help():
    import argparse

    from steptrack.cli import track_args

    parser = argparse.ArgumentParser()
    track_args.add_arguments(parser)
    opts = {a.dest: a for a in parser._actions}
    for name, s in settings().items():
        assert (name in opts) == s.cli, name
        if s.cli:
            flag = "--" + name.replace("_", "-")
            both = [flag, "--no-" + flag[2:]] if s.kind is bool else [flag]  # --reuse/--no-reuse
            assert opts[name].help == s.help and opts[name].option_strings == both
    args = parser.parse_args(["v.mp4", "--box", "1,1,5,5", "--tau", "0.4"])
    assert args.tau == 0.4 and args.pcutoff is None and args.reuse is None
    args = parser.parse_args(["v.mp4", "--box", "1,1,5,5", "--no-reuse", "--reuse-max", "2"])
    assert args.reuse is False and args.reuse_max == 2


def test_argparse_only_in_the_command_layer():
    hits = [
        p for p in (ROOT / "runtime").rglob("*.py") if "argparse" in p.read_text(encoding="utf-8")
    ]
    assert hits and all(p.parent.name == "cli" for p in hits), hits


def test_tracker_takes_a_loaded_runner_and_a_config():
    from .scripted import ScriptedRunner

    runner = ScriptedRunner()
    cfg = TrackerConfig(tau=0.5, min_update_interval=2)
    a, b = steptrack.Tracker(runner, cfg), steptrack.Tracker(runner, cfg)
    assert a.runner is b.runner and a.config is cfg
    assert steptrack.Tracker(runner, cfg, tau=0.7).config.tau == 0.7
    frame = np.zeros((120, 160, 3), np.uint8)
    assert len(a.init(frame, [[10, 10, 30, 30]]).targets) == 1


def test_threads_is_the_runners_option_not_a_tracker_setting(monkeypatch):
    """Issue 31: threads goes to the runner (Tracker, TrackJob), never through TrackerConfig.
    A TrackerConfig given threads is refused in one line naming the new place; the old
    ``TrackJob(settings={"threads": N})`` works for one release, with a DeprecationWarning."""
    from steptrack.job import TrackJob
    from steptrack.model import session

    from .scripted import ScriptedRunner

    assert "threads" not in (ROOT / "runtime" / "tracker_config.py").read_text("utf-8")
    assert "threads" not in settings()
    for make in (
        lambda: TrackerConfig(threads=2),
        lambda: TrackerConfig().replace(threads=2),
        lambda: steptrack.Tracker(steptrack.load("flies"), threads=0),
        lambda: steptrack.Tracker(ScriptedRunner(), threads=2),
    ):
        with pytest.raises(ParameterError, match="threads") as e:
            make()
        assert "\n" not in str(e.value)
    with pytest.raises(ParameterError, match="TrackJob\\(threads=N\\)"):
        TrackerConfig(threads=2)
    with pytest.warns(DeprecationWarning, match="TrackJob\\(threads=N\\)"):
        job = TrackJob("v.mp4", [[1, 1, 5, 5]], settings={"threads": 2, "tau": 0.5})
    assert (job.threads, job.settings) == (2, {"tau": 0.5})
    seen = []
    monkeypatch.setattr(
        session,
        "load_runner",
        lambda bundle, threads=None, precision=None, split=False: (
            seen.append((threads, precision, split)) or ScriptedRunner()
        ),
    )
    bundle = steptrack.load("flies")
    steptrack.Tracker(bundle, threads=3, precision="fp32")
    steptrack.Tracker(bundle, threads=2, split=True)
    assert seen == [(3, "fp32", False), (2, None, True)]
    with pytest.raises(ParameterError, match="split goes with a bundle"):
        steptrack.Tracker(ScriptedRunner(), split=True)
