"""``steptrack track`` end to end: bad inputs fail cleanly, good runs and --resume.

Two layers: in-process runs with a small fake tracker (put in through the command's
``steptrack.job.execute.make_tracker`` seam) on a synthetic video, and subprocess runs of the real CLI on the fly
video with the shipped 'flies' bundle.
"""

from __future__ import annotations

import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import steptrack.cli.track as track_cmd
import steptrack.job.execute
import steptrack.model.bundle
from steptrack import cli
from steptrack.geometry import xywh_to_xyxy
from steptrack.io.tracks import last_complete_frame, partial_path
from steptrack.io.tracks_read import read_tracks
from steptrack.job.plan import Plan
from steptrack.model.spec import ModelSpec
from steptrack.results import FrameResult, TargetResult

FLY_DIR = Path("/work/shared/data/flies")
FLY_VIDEO = FLY_DIR / "20190128_113421.120s.mp4"
FLY_SLP = FLY_DIR / "20190128_113421.120s.predictions.slp"


# -- a fake tracker: stateful, deterministic, so a wrong replay shows up ---------------------


class FakeTracker:
    """Moves each box by the frame's mean level; keypoints at box corners."""

    def __init__(self, job: Plan) -> None:
        self.job = job
        self.k = len(job.bundle.spec.keypoints)
        self.calls: list[tuple[str, int]] = []

    def _result(self) -> FrameResult:
        out = []
        for i, tid in enumerate(self.ids):
            b = self.boxes[i]
            kp = np.array(
                [
                    [b[0] + j, b[1] + 2 * j, 0.1 + 0.8 * ((self.n + j + i) % 5) / 4]
                    for j in range(self.k)
                ]
            )
            out.append(
                TargetResult(
                    tid, b.copy(), 0.5 + 0.05 * (self.n % 10), kp, self.n % 3 == 0, self.n % 7 == 6
                )
            )
        return FrameResult(self.n, tuple(out))

    def init(self, frame, boxes, ids=None):
        self.ids = list(ids)
        self.boxes = xywh_to_xyxy(np.asarray(boxes, float))
        self.n = 0
        self.calls.append(("init", int(frame.mean())))
        return self._result()

    def step(self, frame):
        self.n += 1
        self.boxes = self.boxes + frame.mean() / 100.0 + 0.01 * self.n
        self.calls.append(("step", int(frame.mean())))
        return self._result()

    def reinit(self, frame, boxes):
        for tid, b in boxes.items():
            self.boxes[self.ids.index(tid)] = xywh_to_xyxy(np.asarray(b, float))
        self.calls.append(("reinit", int(frame.mean())))


@pytest.fixture()
def fake(monkeypatch, tmp_path):
    """A fake bundle, and a fake tracker through ``make_tracker``; the trackers made."""
    spec = ModelSpec(name="fake", keypoints=("a", "b", "c"), skeleton=((0, 1), (1, 2)))
    bundle = steptrack.model.bundle.Bundle(path=tmp_path, spec=spec)
    made: list[FakeTracker] = []

    def load(name):
        if name != "fake":
            raise steptrack.model.bundle.BundleError(f"unknown model {name!r}")
        return bundle

    def make_tracker(plan: Plan, runners=None) -> FakeTracker:
        made.append(FakeTracker(plan))
        return made[-1]

    monkeypatch.setattr(steptrack.model.bundle, "load", load)
    monkeypatch.setattr(steptrack.job.execute, "make_tracker", make_tracker)
    monkeypatch.chdir(tmp_path)
    return made


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("v") / "syn.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 25, (160, 120))
    for i in range(20):
        f = np.full((120, 160, 3), 40 + 5 * i, np.uint8)
        w.write(f)
    w.release()
    return p


def _track(*args: str) -> int:
    return cli.main(["track", *map(str, args)])


def test_fake_run_writes_all_outputs(fake, video, tmp_path):
    pytest.importorskip("pandas")
    pytest.importorskip("sleap_io")
    rc = _track(
        video,
        "--model",
        "fake",
        "--box",
        "10,10,30,20",
        "--box",
        "80,60,20,20",
        "--max-frames",
        "12",
        "--dlc",
        "o.h5",
        "--slp",
        "o.slp",
        "--video-out",
        "o.mp4",
        "--pcutoff",
        "0.3",
        "--quiet",
    )
    assert rc == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "o.h5",
        "o.mp4",
        "o.slp",
        "syn.tracks.csv",
        "syn.tracks.csv.run.json",  # the run record a finished CSV keeps (issue 23)
    ]
    t = read_tracks(tmp_path / "syn.tracks.csv")
    assert t.frames.tolist() == list(range(12)) and t.target_ids == ["0", "1"]
    assert t.keypoint_names == ("a", "b", "c")
    low = t.keypoints[..., 2] < 0.3
    assert low.any() and np.isnan(t.keypoints[..., :2][low]).all()
    cap = cv2.VideoCapture(str(tmp_path / "o.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 12


def test_job_carries_the_options(fake, video, tmp_path):
    rc = _track(
        video, "--model", "fake", "--box", "10,10,30,20", "--box", "80,60,20,20",
        "--start-frame", "2", "--max-frames", "3", "--threads", "3", "--tau", "0.4",
        "--min-update-interval", "2", "--pcutoff", "0.2", "--out", "j.csv", "--quiet",
    )  # fmt: skip
    assert rc == 0
    plan = fake[0].job
    assert isinstance(plan, Plan) and isinstance(plan.job, steptrack.TrackJob)
    cfg = plan.config
    assert (plan.start, plan.job.max_frames, plan.threads, cfg.tau) == (2, 3, 3, 0.4)
    assert plan.record["threads"] == 3 and "threads" not in plan.record["tracker"]
    assert (cfg.min_update_interval, cfg.pcutoff, plan.precision) == (2, 0.2, "fp32")
    assert plan.targets == ("0", "1")
    assert plan.boxes.tolist() == [[10, 10, 30, 20], [80, 60, 20, 20]]
    assert plan.outputs.tracks == Path("j.csv") and plan.outputs.overlay is None
    assert plan.resume_after is None and plan.job.quiet
    assert plan.record["tracker"] == cfg.values() and plan.record["start"] == 2
    with pytest.raises(AttributeError):
        plan.start = 0  # frozen
    assert read_tracks(tmp_path / "j.csv").frames.tolist() == [2, 3, 4]


def test_fake_bad_boxes_and_reinit_are_one_line_errors(fake, video, tmp_path, capsys):
    (tmp_path / "r.json").write_text(json.dumps([{"id": "9", "frame": 6, "box": [5, 5, 9, 9]}]))
    (tmp_path / "s.json").write_text(json.dumps([{"id": "0", "frame": 6, "box": [500, 5, 9, 9]}]))
    cases = {
        ("--box", "500,10,30,20"): "target '0' on frame 0: box 500,10,30,20 lies outside the 160x120 frame",
        ("--box", "10,10,-3,20"): "target '0' on frame 0: box 10,10,-3,20 must have a positive",
        ("--box", "10,10,30,20", "--reinit", "r.json"): "r.json: unknown target id '9' (targets: 0)",
        ("--box", "10,10,30,20", "--reinit", "s.json"): "target '0' on frame 6: box 500,5,9,9 lies outside",
        ("--box", "10,10,30,20", "--precision", "int8"): "bundle 'fake' has no 'int8' precision",
    }  # fmt: skip
    for args, msg in cases.items():
        assert _track(video, "--model", "fake", *args, "--quiet") == 2, args
        err = capsys.readouterr().err
        assert err.startswith("steptrack: error: ") and len(err.splitlines()) == 1, err
        assert msg in err, err
    assert fake == [] and not list(tmp_path.glob("*.csv*"))  # no tracker made, no file


def test_fake_boxes_file_frame_and_reinit(fake, video, tmp_path):
    (tmp_path / "b.json").write_text(
        json.dumps(
            [
                {"id": "m", "box": [10, 10, 30, 20], "frame": 3},
                {"id": "f", "box": [80, 60, 20, 20], "frame": 3},
            ]
        )
    )
    (tmp_path / "r.json").write_text(json.dumps([{"id": "f", "frame": 6, "box": [5, 5, 9, 9]}]))
    assert (
        _track(
            video,
            "--model",
            "fake",
            "--boxes",
            "b.json",
            "--reinit",
            "r.json",
            "--max-frames",
            "5",
            "--out",
            "x.csv",
            "--quiet",
        )
        == 0
    )
    t = read_tracks(tmp_path / "x.csv")
    assert t.frames.tolist() == [3, 4, 5, 6, 7] and t.target_ids == ["m", "f"]
    assert [c[0] for c in fake[0].calls] == ["init", "step", "step", "reinit", "step", "step"]
    np.testing.assert_allclose(t.boxes[3, 1, :2], [5.75, 5.75], atol=0.1)  # box + one step


def test_fake_boxes_csv(fake, video, tmp_path):
    (tmp_path / "b.csv").write_text("id,x,y,w,h\nmale,10,10,30,20\nfemale,80,60,20,20\n")
    assert (
        _track(
            video,
            "--model",
            "fake",
            "--boxes",
            "b.csv",
            "--max-frames",
            "3",
            "--out",
            "x.csv",
            "--quiet",
        )
        == 0
    )
    assert read_tracks(tmp_path / "x.csv").target_ids == ["male", "female"]


def write_run_record(*argv: object) -> None:
    """The run record a ``steptrack track`` with ``argv`` would write (built by its checks)."""
    import argparse

    from steptrack.io.video import VideoReader
    from steptrack.job.checks import given_boxes, resolve_start_frame
    from steptrack.job.plan import build_plan
    from steptrack.job.record import record_path

    parser = argparse.ArgumentParser()
    track_cmd.add_arguments(parser)
    job = track_cmd.job_from_args(parser.parse_args([str(a) for a in argv]))
    specs = given_boxes(job)
    start = resolve_start_frame(job, specs)
    with VideoReader(job.source, start_frame=start, max_frames=job.max_frames) as reader:
        plan = build_plan(job, specs, start, reader)
    record_path(plan.outputs.tracks).write_text(json.dumps(plan.record))


def test_fake_resume_equals_uninterrupted(fake, video, tmp_path):
    common = ["--model", "fake", "--box", "10,10,30,20", "--box", "80,60,20,20", "--quiet"]
    assert _track(video, *common, "--out", "full.csv") == 0
    full = (tmp_path / "full.csv").read_text()
    lines = full.splitlines(keepends=True)
    part = partial_path(tmp_path / "res.csv")
    part.write_text("".join(lines[: 1 + 2 * 9 + 1]) + lines[20][:11])  # killed in frame 9
    write_run_record(video, *common, "--out", "res.csv")
    assert _track(video, *common, "--out", "res.csv", "--resume") == 0
    assert (tmp_path / "res.csv").read_text() == full
    assert not part.exists()
    # replay went through the tracker for every frame, once
    assert len(fake[-1].calls) == 20


def test_fake_interrupt_leaves_partial(fake, video, tmp_path, monkeypatch):
    orig = FakeTracker.step

    def boom(self, frame):
        if self.n == 14:
            raise KeyboardInterrupt
        return orig(self, frame)

    monkeypatch.setattr(FakeTracker, "step", boom)
    rc = _track(video, "--model", "fake", "--box", "10,10,30,20", "--out", "k.csv", "--quiet")
    assert rc == 130
    assert not (tmp_path / "k.csv").exists()
    part = partial_path(tmp_path / "k.csv")
    assert last_complete_frame(part, 1) == 14


def test_fake_decode_failure_rows(fake, video, tmp_path):
    data = bytearray(video.read_bytes())
    import re

    soi = [m.start() for m in re.finditer(b"\xff\xd8\xff", bytes(data))]
    data[soi[5] + 100 : soi[5] + 200] = b"\x55" * 100
    bad = tmp_path / "bad.avi"
    bad.write_bytes(bytes(data))
    assert (
        _track(bad, "--model", "fake", "--box", "10,10,30,20", "--max-frames", "10", "--quiet") == 0
    )
    t = read_tracks(tmp_path / "bad.tracks.csv")
    assert t.frames.tolist() == list(range(10))
    assert t.decode_failed[:, 0].tolist() == [i == 5 for i in range(10)]
    assert [c[0] for c in fake[0].calls].count("step") == 8  # not stepped on frame 5


def _image_folder(d: Path, names: list[str]) -> Path:
    d.mkdir()
    for i, n in enumerate(names):
        cv2.imwrite(str(d / n), np.full((120, 160, 3), 40 + 5 * i, np.uint8))
    return d


def test_fake_image_folder_run_records_each_frames_file(fake, tmp_path, monkeypatch):
    """The frame record names each frame's file, is written only with the finished CSV,
    and a resumed run writes the same one as an uninterrupted run."""
    from steptrack.io.frame_record import read_frame_record, record_path

    folder = _image_folder(tmp_path / "imgs", ["b10.png", "a2.png", "b2.png", "a10.png", "c1.jpg"])
    order = ("a2.png", "a10.png", "b2.png", "b10.png", "c1.jpg")  # natural order
    common = [folder, "--model", "fake", "--box", "10,10,30,20", "--quiet"]
    assert _track(*common, "--out", "full.csv") == 0
    rec = read_frame_record(tmp_path / "full.csv")
    assert rec is not None and rec.kind == "images" and rec.files == order
    assert rec.video == str(folder.resolve())
    assert read_tracks(tmp_path / "full.csv").frames.tolist() == [0, 1, 2, 3, 4]

    orig = FakeTracker.step

    def boom(self, frame):
        if self.n == 2:
            raise KeyboardInterrupt
        return orig(self, frame)

    (tmp_path / "r.frames.json").write_text("stale")  # not a run's: never replaced (issue 23)
    assert _track(*common, "--out", "r.csv") == 2
    assert (tmp_path / "r.frames.json").read_text() == "stale"
    (tmp_path / "r.frames.json").unlink()
    monkeypatch.setattr(FakeTracker, "step", boom)
    assert _track(*common, "--out", "r.csv") == 130
    assert partial_path(tmp_path / "r.csv").exists()
    assert not (tmp_path / "r.frames.json").exists()  # only with a finished CSV
    monkeypatch.setattr(FakeTracker, "step", orig)
    assert _track(*common, "--out", "r.csv", "--resume") == 0
    assert (tmp_path / "r.csv").read_bytes() == (tmp_path / "full.csv").read_bytes()
    assert (
        record_path(tmp_path / "r.csv").read_bytes()
        == record_path(tmp_path / "full.csv").read_bytes()
    )
    assert not list(tmp_path.glob(".*"))  # no temp file left


def test_fake_frame_record_is_reserved_and_absent_for_a_video(fake, video, tmp_path, capsys):
    folder = _image_folder(tmp_path / "imgs", ["1.png", "2.png"])
    (tmp_path / "x.frames.json").write_text(json.dumps([{"id": "m", "box": [10, 10, 30, 20]}]))
    assert _track(folder, "--model", "fake", "--boxes", "x.frames.json", "--out", "x.csv",
                  "--quiet") == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "the tracks CSV's frame record would overwrite the boxes file" in err, err
    assert _track(video, "--model", "fake", "--boxes", "x.frames.json", "--out", "x.csv",
                  "--max-frames", "2", "--quiet") == 0  # fmt: skip
    assert json.loads((tmp_path / "x.frames.json").read_text())[0]["id"] == "m"  # untouched


def _fake_bundle_with(monkeypatch, tmp_path, provenance) -> None:
    spec = ModelSpec(name="fake", keypoints=("a", "b", "c"), provenance=provenance)
    bundle = steptrack.model.bundle.Bundle(path=tmp_path, spec=spec)
    monkeypatch.setattr(steptrack.model.bundle, "load", lambda name: bundle)


@pytest.mark.parametrize("where", ["provenance", "config"])
def test_fake_pcutoff_defaults_to_the_bundles(where, fake, video, tmp_path, monkeypatch, caplog):
    prov = {"pcutoff": 0.6} if where == "provenance" else {"config": {"data": {"pcutoff": 0.6}}}
    _fake_bundle_with(monkeypatch, tmp_path, prov)
    args = [video, "--model", "fake", "--box", "10,10,30,20", "--max-frames", "6"]
    with caplog.at_level(logging.INFO, logger="steptrack"):
        assert _track(*args, "--out", "d.csv") == 0
    job = fake[-1].job
    assert job.config.pcutoff == 0.6 and job.record["tracker"]["pcutoff"] == 0.6
    assert "below 0.6 are written as NaN: the pcutoff model 'fake' recorded" in caplog.text
    kp = read_tracks(tmp_path / "d.csv").keypoints
    low = kp[..., 2] < 0.6
    assert low.any() and (~low).any()
    assert np.isnan(kp[..., :2][low]).all() and np.isfinite(kp[..., :2][~low]).all()
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="steptrack"):
        assert _track(*args, "--pcutoff", "0.2", "--out", "e.csv") == 0  # the flag wins
    assert fake[-1].job.config.pcutoff == 0.2 and "recorded" not in caplog.text
    assert np.isfinite(read_tracks(tmp_path / "e.csv").keypoints[..., :2]).sum() > (~low).sum() * 2


def test_fake_pcutoff_without_a_recorded_one_and_a_bad_one(
    fake, video, tmp_path, monkeypatch, capsys
):
    args = [video, "--model", "fake", "--box", "10,10,30,20", "--max-frames", "3", "--quiet"]
    assert _track(*args, "--out", "n.csv") == 0
    assert fake[-1].job.config.pcutoff is None
    assert np.isfinite(read_tracks(tmp_path / "n.csv").keypoints).all()
    _fake_bundle_with(monkeypatch, tmp_path, {"pcutoff": 4})
    assert _track(*args, "--out", "b.csv") == 2
    err = capsys.readouterr().err
    assert "model 'fake': recorded pcutoff 4 is not a number between 0 and 1" in err, err
    assert _track(*args, "--out", "b.csv", "--pcutoff", "0.3") == 0  # the flag wins


# -- the real CLI on the fly video ---------------------------------------------------------


@pytest.fixture(scope="module")
def fly_boxes(shared_data) -> list[list[float]]:
    """xywh boxes of the two flies on frame 0, from the SLEAP labels."""
    sio = pytest.importorskip("sleap_io")
    from steptrack.geometry import box_from_keypoints, xyxy_to_xywh

    labels = sio.load_slp(str(FLY_SLP))
    lf = next(lf for lf in labels.labeled_frames if lf.frame_idx == 0)
    insts = sorted(lf.instances, key=lambda i: i.track.name)
    return [xyxy_to_xywh(box_from_keypoints(i.numpy())).round(1).tolist() for i in insts]


def _cli(*args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "steptrack.cli", "track", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )


def _box_args(boxes) -> list[str]:
    out = []
    for b in boxes:
        out += ["--box", ",".join(f"{v:g}" for v in b)]
    return out


def _assert_clean_error(r: subprocess.CompletedProcess, cwd: Path, before: set[str]) -> None:
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("steptrack: error:"), r.stderr
    assert "Traceback" not in r.stderr
    assert {p.name for p in cwd.iterdir()} == before  # no output file created


def _bad_cases(tmp: Path, boxes) -> dict[str, list[str]]:
    good = _box_args(boxes)
    (tmp / "notvideo.mp4").write_text("this is a text file\n")
    (tmp / "bad.json").write_text('[{"id": "a", "box": [1, 2, 3]')
    (tmp / "bad.csv").write_text("id,x,y\na,1,2\n")
    (tmp / "notbundle").mkdir()
    (tmp / "afile").write_text("x")
    return {
        "missing_video": [tmp / "missing.mp4", *good],
        "not_a_video": [tmp / "notvideo.mp4", *good],
        "box_outside": [FLY_VIDEO, "--box", "2000,2000,50,50"],
        "zero_size_box": [FLY_VIDEO, "--box", "700,200,0,100"],
        "malformed_json": [FLY_VIDEO, "--boxes", tmp / "bad.json"],
        "malformed_csv": [FLY_VIDEO, "--boxes", tmp / "bad.csv"],
        "unknown_model": [FLY_VIDEO, *good, "--model", "no_such_model"],
        "not_a_bundle": [FLY_VIDEO, *good, "--model", tmp / "notbundle"],
        "unwritable_out": [FLY_VIDEO, *good, "--out", tmp / "afile" / "t.csv"],
        "missing_out_dir": [FLY_VIDEO, *good, "--out", tmp / "nodir" / "t.csv"],
    }


@pytest.mark.parametrize(
    "case",
    [
        "missing_video",
        "not_a_video",
        "box_outside",
        "zero_size_box",
        "malformed_json",
        "malformed_csv",
        "unknown_model",
        "not_a_bundle",
        "unwritable_out",
        "missing_out_dir",
    ],
)
def test_bad_input_fails_cleanly(case, tmp_path, fly_boxes):
    args = _bad_cases(tmp_path, fly_boxes)[case]
    before = {p.name for p in tmp_path.iterdir()}
    r = _cli(*args, "--max-frames", "30", cwd=tmp_path)
    _assert_clean_error(r, tmp_path, before)


@pytest.fixture(scope="module")
def fly_run(tmp_path_factory, fly_boxes) -> tuple[Path, str]:
    d = tmp_path_factory.mktemp("fly")
    r = _cli(
        FLY_VIDEO,
        *_box_args(fly_boxes),
        "--max-frames",
        "30",
        "--threads",
        "2",
        "--quiet",
        "--dlc",
        d / "dlc.h5",
        "--slp",
        d / "out.slp",
        cwd=d,
    )
    assert r.returncode == 0, r.stderr
    out = d / "20190128_113421.120s.tracks.csv"
    return out, out.read_text()


def test_good_run(fly_run, fly_boxes):
    out, _ = fly_run
    t = read_tracks(out)
    assert t.frames.tolist() == list(range(30)) and t.target_ids == ["0", "1"]
    assert t.keypoints.shape == (30, 2, 13, 3)
    frames = [int(line.split(",", 1)[0]) for line in out.read_text().splitlines()[1:]]
    assert frames == [f for f in range(30) for _ in range(2)]  # rows in frame order
    assert not t.decode_failed.any()
    # Values are present and sane (tracking accuracy is the evaluation's job, not this test's).
    assert np.isfinite(t.boxes).all() and np.isfinite(t.box_score).all()
    assert ((t.box_score >= 0) & (t.box_score <= 1)).all()
    assert np.isfinite(t.keypoints[..., 2]).all()
    np.testing.assert_allclose(t.boxes[0, :, :2], np.array(fly_boxes)[:, :2], atol=0.06)


def test_resume_equals_uninterrupted(fly_run, fly_boxes, tmp_path):
    _, full = fly_run
    lines = full.splitlines(keepends=True)
    out = tmp_path / "20190128_113421.120s.tracks.csv"
    # A run killed in frame 17: whole frames 0-16, one row of 17, a torn line.
    partial_path(out).write_text("".join(lines[: 1 + 2 * 17 + 1]) + lines[36][:25])
    write_run_record(FLY_VIDEO, *_box_args(fly_boxes), "--max-frames", "30", "--threads", "2",
                     "--out", out)  # fmt: skip
    r = _cli(
        FLY_VIDEO,
        *_box_args(fly_boxes),
        "--max-frames",
        "30",
        "--threads",
        "2",
        "--quiet",
        "--resume",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert out.read_text() == full
    assert not partial_path(out).exists()


def test_real_run_dlc_and_slp_read_back(fly_run):
    """The DLC .h5 has DLC's multi-animal layout and the .slp the CSV's coordinates."""
    pd = pytest.importorskip("pandas")
    sio = pytest.importorskip("sleap_io")
    out, _ = fly_run
    t = read_tracks(out)
    df = pd.read_hdf(out.parent / "dlc.h5")
    assert list(df.columns.names) == ["scorer", "individuals", "bodyparts", "coords"]
    assert list(df.columns.get_level_values("individuals").unique()) == t.target_ids
    assert list(df.columns.get_level_values("coords").unique()) == ["x", "y", "likelihood"]
    assert df.index.tolist() == t.frames.tolist()
    scorer = df.columns.get_level_values("scorer")[0]
    for ti, tid in enumerate(t.target_ids):
        for ki, kp in enumerate(t.keypoint_names):
            for ci, coord in enumerate(("x", "y", "likelihood")):
                np.testing.assert_allclose(
                    df[(scorer, tid, kp, coord)].to_numpy(), t.keypoints[:, ti, ki, ci], atol=1e-3
                )
    labels = sio.load_slp(str(out.parent / "out.slp"))
    assert [n.name for n in labels.skeleton.nodes] == list(t.keypoint_names)
    pts = labels.numpy()[t.frames]  # (video frames, tracks, nodes, 2) -> the tracked frames
    assert len(labels.labeled_frames) == len(t.frames)
    names = [tr.name for tr in labels.tracks]
    for ti, tid in enumerate(t.target_ids):
        np.testing.assert_allclose(pts[:, names.index(tid)], t.keypoints[:, ti, :, :2], atol=1e-3)


def test_resume_after_a_real_kill(fly_boxes, tmp_path):
    """SIGKILL a run mid-way, resume it, and get exactly the uninterrupted CSV."""
    import signal
    import time

    args = [FLY_VIDEO, *_box_args(fly_boxes), "--max-frames", "80", "--threads", "1", "--quiet"]
    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    assert _cli(*args, cwd=ref_dir).returncode == 0
    ref = (ref_dir / "20190128_113421.120s.tracks.csv").read_text()
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    out = run_dir / "20190128_113421.120s.tracks.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "steptrack.cli", "track", *map(str, args)],
        cwd=run_dir,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 300
    while time.time() < deadline:  # stop, look, then kill or go on: the run cannot finish
        proc.send_signal(signal.SIGSTOP)  # between the look and the kill, whatever the load
        p = partial_path(out)
        if p.exists() and p.read_text().count("\n") > 2 * 30:
            break
        proc.send_signal(signal.SIGCONT)
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert partial_path(out).exists() and not out.exists()
    assert _cli(*args, "--resume", cwd=run_dir).returncode == 0
    assert out.read_text() == ref


def test_models_and_info(fake, monkeypatch, capsys):
    monkeypatch.setattr(steptrack.model.bundle, "list_bundles", lambda: ["fake"])
    assert cli.main(["models"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("fake") and "3 keypoints" in out and "fp32" in out
    assert cli.main(["info", "fake"]) == 0
    out = capsys.readouterr().out
    assert "keypoints:     3: a, b, c" in out and "a-b, b-c" in out
    assert "precisions:    fp32 (default)" in out and "search area:   2 x" in out
    assert cli.main(["info", "nope"]) == 2
    assert capsys.readouterr().err.startswith("steptrack: error: unknown model")


@pytest.mark.usefixtures("shared_data")
def test_image_subset_run_is_evaluated_by_file_name(tmp_path):
    """Three labelled images tracked from a folder of their own: ``steptrack eval`` against
    the project's labels matches rows by the frame record's names (CSV frame 1 is img0050,
    not the project's second image), with the numbers of a by-position match against labels
    of that folder alone."""
    from steptrack.analysis.eval_files import evaluate_files

    m4s1 = Path("/work/shared/data/openfield/labeled-data/m4s1")
    labels = m4s1 / "CollectedData_Pranav.csv"
    names = ["img0010.png", "img0050.png", "img0100.png"]
    folder = tmp_path / "subset"
    folder.mkdir()
    for n in names:
        shutil.copy(m4s1 / n, folder / n)
    r = subprocess.run([sys.executable, "-m", "steptrack.cli", "boxes", labels, "--image",
                        names[0], "--model", "openfield"], capture_output=True, text=True,
                       timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr
    boxes = [{k: v for k, v in b.items() if k != "frame"} for b in json.loads(r.stdout)]
    (tmp_path / "b.json").write_text(json.dumps(boxes))  # frame 0 of the subset folder
    csv = tmp_path / "t.csv"
    r = _cli(folder, "--model", "openfield", "--boxes", tmp_path / "b.json", "--out", csv,
             "--threads", "1", "--quiet", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rec = json.loads((tmp_path / "t.frames.json").read_text())
    assert rec["kind"] == "images" and rec["files"] == names
    r = subprocess.run([sys.executable, "-m", "steptrack.cli", "eval", csv, labels],
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "has no frame record" not in r.stderr, r.stderr
    by_name = evaluate_files(csv, labels)
    assert by_name["frames_evaluated"] == 3
    # The same frames by position: labels of the subset folder only, a CSV without a record.
    rows = {Path(line.split(",")[0]).name: line for line in labels.read_text().splitlines()[3:]}
    head = labels.read_text().splitlines()[:3]
    own = folder / "CollectedData_subset.csv"
    own.write_text("\n".join(head + [str(folder / n) + "," + rows[n].split(",", 1)[1]
                                      for n in names]) + "\n")  # fmt: skip
    shutil.copy(csv, tmp_path / "p.csv")
    by_position = evaluate_files(tmp_path / "p.csv", own)
    assert by_position["frames_evaluated"] == 3
    same = [json.dumps(d["overall"], sort_keys=True, default=float) for d in (by_position, by_name)]
    assert same[0] == same[1]
