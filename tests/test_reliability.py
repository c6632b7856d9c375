"""Issue 13: no lost or silently wrong output under hostile input (in-process, fake tracker).

One test (or parametrised family) per numbered defect of the issue, each first written
against the defect; the fault-injection, concurrency and disk-full tests that need child
processes are in ``test_reliability_faults.py``, the model.json checks in
``test_manifest.py``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from steptrack import cli
from steptrack.io.tracks import partial_path
from steptrack.io.tracks_read import read_tracks

from .reliability_support import (
    CLIP_SIZE,
    barcode,
    barcode_frame,
    drop_packets,
    write_clip,
)

BOX = "10,20,30,24"
BOX2 = "70,40,20,20"


# The fake tracker (`fake`) and the 30-frame clip (`clip`) are fixtures of conftest.py.


def track(*args: object) -> int:
    return cli.main(["track", *map(str, args)])


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("steptrack: error: "), err
    assert "Traceback" not in err
    return lines[0]


def files_in(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if not p.name.startswith(".bundles"))


def frame_numbers_seen(t) -> list[int]:
    """The barcode the fake tracker saw on each row's frame (-1: a decode failure)."""
    x = t.keypoints[:, 0, 0, 0]
    return [-1 if np.isnan(v) else int(v) for v in x]


# -- 1. the input video destroyed by the overlay's temporary name --------------------------


def test_d1_input_named_like_the_overlay_temp_survives(fake, tmp_path):
    video = write_clip(tmp_path / "rec.partial.mp4", 30, fourcc="mp4v")
    before = video.read_bytes()
    rc = track(video, "--model", "fake", "--box", BOX, "--max-frames", 20, "--video-out",
               "rec.mp4", "--out", "rec.csv", "--quiet")  # fmt: skip
    assert rc == 0
    assert video.read_bytes() == before
    assert read_tracks(tmp_path / "rec.csv").frames.tolist() == list(range(20))
    cap = cv2.VideoCapture(str(tmp_path / "rec.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 20
    cap.release()
    assert files_in(tmp_path) == ["rec.csv", "rec.csv.run.json", "rec.mp4", "rec.partial.mp4"]


# -- 2. one output's temporary name equal to another output --------------------------------


def test_d2_tracks_named_like_the_dlc_temp(fake, clip, tmp_path):
    rc = track(clip, "--model", "fake", "--box", BOX, "--max-frames", 12, "--out",
               "x.partial.csv", "--dlc", "x.csv", "--quiet")  # fmt: skip
    assert rc == 0
    assert read_tracks(tmp_path / "x.partial.csv").frames.tolist() == list(range(12))
    assert (tmp_path / "x.csv").read_text().startswith("scorer,")
    assert files_in(tmp_path) == ["x.csv", "x.partial.csv", "x.partial.csv.run.json"]


def _collision_cases(tmp: Path, clip: Path) -> dict[str, tuple[list[object], str]]:
    shutil.copy(clip, tmp / "t.csv.partial")
    shutil.copy(clip, tmp / "t.csv.lock")
    (tmp / "b.csv").write_text(f"id,x,y,w,h\nm,{BOX}\n")
    os.link(tmp / "b.csv", tmp / "hard.csv")
    (tmp / "t.csv.partial.json").write_text(json.dumps([{"id": "m", "box": [10, 20, 30, 24]}]))
    return {
        "video_is_the_partial": (
            [tmp / "t.csv.partial", "--box", BOX, "--out", "t.csv"],
            "tracks CSV's .partial would overwrite the input video",
        ),
        "video_is_the_lock": (
            [tmp / "t.csv.lock", "--box", BOX, "--out", "t.csv"],
            "would overwrite the input video",
        ),
        "boxes_is_the_dlc": (
            [clip, "--boxes", "b.csv", "--dlc", "b.csv"],
            "DeepLabCut output would overwrite the boxes file",
        ),
        "boxes_hard_link_is_the_out": (
            [clip, "--boxes", "b.csv", "--out", "hard.csv"],
            "tracks CSV would overwrite the boxes file",
        ),
        "boxes_is_the_run_record": (
            [clip, "--boxes", "t.csv.partial.json", "--out", "t.csv"],
            "run record would overwrite the boxes file",
        ),
        "two_outputs_equal": (
            [clip, "--box", BOX, "--out", "d.csv", "--dlc", "d.csv"],
            "DeepLabCut output would overwrite the tracks CSV",
        ),
    }


@pytest.mark.parametrize(
    "case",
    ["video_is_the_partial", "video_is_the_lock", "boxes_is_the_dlc",
     "boxes_hard_link_is_the_out", "boxes_is_the_run_record", "two_outputs_equal"],
)  # fmt: skip
def test_d2_an_output_equal_to_an_input_or_output_is_refused(case, fake, clip, tmp_path, capsys):
    args, msg = _collision_cases(tmp_path, clip)[case]
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert track(*args, "--model", "fake", "--max-frames", 5, "--quiet") == 2
    assert msg in one_line_error(capsys)
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert after == before and fake == []


# -- 4. --resume accepts another run's options and splices the results ----------------------


def _interrupted(tmp: Path, clip: Path, monkeypatch, args: list[object], at: int) -> Path:
    """Run until frame ``at`` and stop there as Ctrl-C would; the .partial it leaves."""
    from .reliability_support import FakeTracker

    orig = FakeTracker.step

    def step(self, frame):
        if self.n + 1 == at:
            raise KeyboardInterrupt
        return orig(self, frame)

    monkeypatch.setattr(FakeTracker, "step", step)
    assert track(clip, *args, "--quiet") == 130
    monkeypatch.setattr(FakeTracker, "step", orig)
    return partial_path(tmp / "r.csv")


RESUME_BASE = ["--model", "fake", "--box", BOX, "--box", BOX2, "--out", "r.csv",
               "--max-frames", 20, "--tau", 0.5, "--pcutoff", 0.2, "--min-update-interval", 2,
               "--threads", 2]  # fmt: skip


def _changed(name: str, tmp: Path, clip: Path) -> tuple[Path, list[object], str]:
    """(video, arguments, words the refusal must contain) for one changed option."""
    base = [str(a) for a in RESUME_BASE]

    def sub(opt: str, value: object, occurrence: int = 0) -> list[str]:
        out, seen = list(base), 0
        for i, a in enumerate(out):
            if a == opt:
                if seen == occurrence:
                    out[i + 1] = str(value)
                    return out
                seen += 1
        return out + [opt, str(value)]

    other = tmp / "other.avi"
    if name == "video":
        write_clip(other, 30)
        return other, base, "video"
    if name == "video_modified":
        shutil.copy(clip, other)
        return other, base, "video"
    cases = {
        "boxes": (sub("--box", "11,20,30,24"), "boxes"),
        "pcutoff": (sub("--pcutoff", 0.3), "--pcutoff"),
        "precision": (base + ["--precision", "int8"], "--precision"),
        "tau": (sub("--tau", 0.4), "--tau"),
        "min_update_interval": (sub("--min-update-interval", 3), "--min-update-interval"),
        "threads": (sub("--threads", 1), "--threads"),
        "model": (sub("--model", "fake2"), "model"),
        "reinit": (base + ["--reinit", str(tmp / "re.json")], "--reinit"),
        "start_frame": (base + ["--start-frame", 1], "--start-frame"),
    }
    (tmp / "re.json").write_text(json.dumps([{"id": "0", "frame": 15, "box": [5, 5, 9, 9]}]))
    return clip, *cases[name]


@pytest.mark.parametrize(
    "name",
    ["boxes", "pcutoff", "precision", "tau", "min_update_interval", "threads", "model",
     "reinit", "start_frame", "video", "video_modified"],
)  # fmt: skip
def test_d4_resume_refuses_a_changed_option(name, fake, clip, tmp_path, monkeypatch, capsys):
    video = clip
    if name == "video_modified":  # the same path, rewritten since the interrupted run
        video = shutil.copy(clip, tmp_path / "other.avi")
    part = _interrupted(tmp_path, video, monkeypatch, RESUME_BASE, at=9)
    capsys.readouterr()
    kept = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    video2, args, words = _changed(name, tmp_path, clip)
    if name == "video_modified":
        video2 = tmp_path / "other.avi"
        with open(video2, "ab") as f:
            f.write(b"\0" * 16)
        kept["other.avi"] = video2.read_bytes()
    kept.update({p.name: p.read_bytes() for p in tmp_path.iterdir() if p.name in ("re.json",)})
    n_trackers = len(fake)
    assert track(video2, *args, "--resume", "--quiet") == 2
    msg = one_line_error(capsys)
    assert words in msg and "drop --resume" in msg, msg
    assert part.exists() and len(fake) == n_trackers
    now = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    now.pop("other.avi", None) if name == "video" else None
    kept.pop("other.avi", None) if name == "video" else None
    assert now == kept  # the .partial and its run record untouched


@pytest.mark.parametrize("first", [False, True])
def test_d4_resume_refuses_a_changed_static_camera(
    first, fake, clip, tmp_path, monkeypatch, capsys
):
    """--static-camera changes which boxes a lost target is looked for in, so it is part of
    the run record: turning it on or off for the resumed run is refused."""
    flag = ["--static-camera"]
    part = _interrupted(tmp_path, clip, monkeypatch, RESUME_BASE + (flag if first else []), at=9)
    rec = json.loads((tmp_path / "r.csv.partial.json").read_text())
    assert rec["static_camera"] is first
    capsys.readouterr()
    kept = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    n_trackers = len(fake)
    assert track(clip, *RESUME_BASE, *([] if first else flag), "--resume", "--quiet") == 2
    msg = one_line_error(capsys)
    before, now = ("on", "off") if first else ("off", "on")
    assert f"--static-camera {before}; this run --static-camera {now}" in msg, msg
    assert "drop --resume" in msg and len(fake) == n_trackers and part.exists()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == kept
    assert track(clip, *RESUME_BASE, *(flag if first else []), "--resume", "--quiet") == 0


def test_d4_resume_with_the_same_options_equals_an_uninterrupted_run(
    fake, clip, tmp_path, monkeypatch
):
    args = [a if a != "r.csv" else "full.csv" for a in RESUME_BASE]
    assert track(clip, *args, "--quiet") == 0
    part = _interrupted(tmp_path, clip, monkeypatch, RESUME_BASE, at=13)
    assert track(clip, *RESUME_BASE, "--resume", "--quiet") == 0
    assert (tmp_path / "r.csv").read_bytes() == (tmp_path / "full.csv").read_bytes()
    assert not part.exists() and files_in(tmp_path) == [
        "full.csv",
        "full.csv.run.json",
        "r.csv",
        "r.csv.run.json",
    ]


def test_d4_resume_without_a_run_record_is_refused(fake, clip, tmp_path, capsys):
    assert track(clip, "--model", "fake", "--box", BOX, "--out", "r.csv", "--quiet",
                 "--max-frames", 10) == 0  # fmt: skip
    lines = (tmp_path / "r.csv").read_text().splitlines(keepends=True)
    partial_path(tmp_path / "r.csv").write_text("".join(lines[:6]))
    (tmp_path / "r.csv").unlink()
    assert track(clip, "--model", "fake", "--box", BOX, "--out", "r.csv", "--quiet",
                 "--resume") == 2  # fmt: skip
    assert "no run record" in one_line_error(capsys)


# -- 5. frames dropped by the demuxer shift every later frame number ------------------------


@pytest.fixture(scope="module")
def dropped(tmp_path_factory) -> Path:
    """120 MJPG frames in .mkv; the packets of frames 60 and 61 lost in the container."""
    d = tmp_path_factory.mktemp("drop")
    return drop_packets(write_clip(d / "ok.mkv", 120), d / "drop.mkv", [60, 61])


def test_d5_reader_numbers_frames_by_timestamp(dropped):
    from steptrack.io.video import VideoReader

    with VideoReader(dropped) as r:
        got = [(i, None if f is None else barcode(f)) for i, f in r]
    assert [i for i, _ in got] == list(range(120))
    assert [i for i, c in got if c is None] == [60, 61]
    assert all(c == i for i, c in got if c is not None)


@pytest.mark.parametrize("start", [59, 62, 63, 90])
def test_d5_reader_start_frame_agrees_with_a_run_from_zero(dropped, start):
    from steptrack.io.video import VideoReader

    with VideoReader(dropped, start_frame=start, max_frames=8) as r:
        got = [(i, None if f is None else barcode(f)) for i, f in r]
    assert [i for i, _ in got] == list(range(start, start + 8))
    assert all(c == i for i, c in got if c is not None)
    assert [i for i, c in got if c is None] == [i for i in (60, 61) if start <= i < start + 8]


def test_d5_reader_start_on_a_missing_frame_is_refused(dropped):
    from steptrack.errors import InputError
    from steptrack.io.video import VideoReader

    with pytest.raises(InputError, match="start frame 60"):
        VideoReader(dropped, start_frame=60)


def test_d5_cli_rows_keep_their_true_frame_numbers(fake, dropped, tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="steptrack"):
        assert track(dropped, "--model", "fake", "--box", BOX, "--out", "a.csv", "--quiet") == 0
    t = read_tracks(tmp_path / "a.csv")
    assert t.frames.tolist() == list(range(120))
    assert np.flatnonzero(t.decode_failed[:, 0]).tolist() == [60, 61]
    seen = frame_numbers_seen(t)
    assert all(seen[i] == i for i in range(120) if i not in (60, 61))
    assert "60-61" in caplog.text  # the warning names the missing frames
    assert track(dropped, "--model", "fake", "--box", BOX, "--start-frame", 90, "--out",
                 "b.csv", "--quiet") == 0  # fmt: skip
    t90 = read_tracks(tmp_path / "b.csv")
    assert t90.frames.tolist() == list(range(90, 120))
    assert frame_numbers_seen(t90) == list(range(90, 120))


def test_d5_h264_mkv_with_dropped_packets(tmp_path):
    """The issue's case: an h264 .mkv (imageio-ffmpeg's encoder) with lost packets."""
    pytest.importorskip("imageio_ffmpeg")
    from steptrack.io.video import VideoReader

    from .reliability_support import write_h264_mkv

    src = write_h264_mkv(tmp_path / "h.mkv", 120)
    bad = drop_packets(src, tmp_path / "hd.mkv", [70, 71])
    with VideoReader(bad) as r:
        got = [(i, None if f is None else barcode(f)) for i, f in r]
    assert [i for i, _ in got] == list(range(120))
    assert [i for i, c in got if c is None] == [70, 71]
    assert all(c == i for i, c in got if c is not None)


# -- 7. frames of another size tracked in the wrong pixel space ------------------------------


def test_d7_image_of_another_size_rescales_the_tracker(fake, tmp_path, caplog):
    """Issue 12: an image folder may mix sizes; each image is tracked in its own pixels."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(6):
        img = barcode_frame(i)
        if i == 3:
            img = cv2.resize(img, (CLIP_SIZE[0] // 2, CLIP_SIZE[1] // 2))
        cv2.imwrite(str(folder / f"img{i}.png"), img)
    with caplog.at_level(logging.INFO, logger="steptrack"):
        assert track(folder, "--model", "fake", "--box", BOX, "--out", "i.csv") == 0
    t = read_tracks(tmp_path / "i.csv")
    assert t.frames.tolist() == list(range(6)) and not t.decode_failed.any()
    assert [c for c in frame_numbers_seen(t)] == [0, 1, 2, -1, 4, 5]  # -1: too small to read
    assert [c for c in fake[0].calls if c[0] == "rescale"] == [
        ("rescale", (64, 48)),
        ("rescale", (128, 96)),
    ]
    assert "img3.png: 64x48 after 128x96: targets rescaled" in caplog.text
    assert "img4.png: 128x96 after 64x48: targets rescaled" in caplog.text


def test_d7_pipeline_refuses_other_sizes_from_any_source(tmp_path, caplog):
    from steptrack.tracking.pipeline import run

    from .test_pipeline import Sink, Tracker

    frames = [np.full((40, 50, 3), 1, np.uint8), np.full((20, 25, 3), 2, np.uint8),
              np.full((40, 50, 3), 3, np.uint8)]  # fmt: skip

    class Source:
        path = tmp_path / "src"

        def __iter__(self):
            return iter(enumerate(frames))

    sink, tracker = Sink([]), Tracker()
    with caplog.at_level(logging.WARNING, logger="steptrack"):
        stats = run(Source(), tracker, [sink], np.array([[1, 1, 5, 5.0]]), ["a"])
    assert sink.frames == [(0, False, False), (1, True, True), (2, False, False)]
    assert [c[0] for c in tracker.calls] == ["init", "step"] and stats.failed == 1
    assert "25x20" in caplog.text


# -- 10. tracebacks --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, words",
    [
        (["--min-update-interval", "0"], "--min-update-interval must be >= 1"),
        (["--box", "1,1,1e300,1e300"], "larger than"),
        (["--threads", "1000"], "--threads must be between 1 and"),
        (["--threads", "0"], "--threads must be between 1 and"),
        (["--tau", "0"], "--tau must be between 0 and 1"),
        (["--tau", "1.5"], "--tau must be between 0 and 1"),
    ],
)
def test_d10_d13_bad_numbers_are_one_line_errors(args, words, fake, clip, tmp_path, capsys):
    box = [] if "--box" in args else ["--box", BOX]
    assert track(clip, "--model", "fake", *box, *args, "--out", "n.csv", "--quiet") == 2
    assert words in one_line_error(capsys)
    assert files_in(tmp_path) == [] and fake == []


def _small_tracks(path: Path, keypoints) -> Path:
    from steptrack.io.tracks import TracksWriter
    from steptrack.results import FrameResult, TargetResult

    with TracksWriter(path, keypoints) as w:
        for f in range(3):
            kp = np.column_stack([np.arange(len(keypoints)) + 600.0, np.full(len(keypoints), 200.0),
                                  np.full(len(keypoints), 0.9)])  # fmt: skip
            res = FrameResult(f, (TargetResult("0", np.array([600, 180, 700, 260.0]), 0.9, kp,
                                               False, False),))  # fmt: skip
            w.write(f, res, ["0"])
    return path


@pytest.mark.parametrize("what", ["binary", "directory"])
@pytest.mark.parametrize("command", ["eval", "analyze"])
def test_d10_eval_and_analyze_on_a_bad_tracks_file(command, what, tmp_path, capsys,
                                                   shared_data):  # fmt: skip
    bad = tmp_path / "bad.csv"
    if what == "binary":
        bad.write_bytes(bytes(range(256)) * 8)
    else:
        bad.mkdir()
    gt = shared_data / "flies" / "20190128_113421.120s.predictions.slp"
    argv = ([command, str(bad), str(gt)] if command == "eval"
            else [command, str(bad), "--fps", "25", "--out", str(tmp_path / "an")])  # fmt: skip
    assert cli.main(argv) == 2
    assert str(bad) in one_line_error(capsys)


def test_d10_eval_json_to_a_read_only_path(tmp_path, capsys, shared_data):
    from steptrack.model.bundle import load

    tracks = _small_tracks(tmp_path / "t.csv", load("flies").spec.keypoints)
    gt = shared_data / "flies" / "20190128_113421.120s.predictions.slp"
    ro = Path("/proc/steptrack-readonly.json")  # read-only even for root
    rc = cli.main(["eval", str(tracks), str(gt), "--frames", "0:3", "--json", str(ro)])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and str(ro) in err, err


# -- 11. a boxes CSV with a UTF-8 byte-order mark --------------------------------------------


def test_d11_boxes_with_a_bom_are_accepted(fake, clip, tmp_path):
    (tmp_path / "b.csv").write_bytes("\ufeffid,x,y,w,h\nmale,10,20,30,24\n".encode())
    (tmp_path / "b.json").write_bytes(
        "\ufeff".encode() + json.dumps([{"id": "f", "box": [10, 20, 30, 24]}]).encode()
    )
    assert track(clip, "--model", "fake", "--boxes", "b.csv", "--max-frames", 3, "--out",
                 "c.csv", "--quiet") == 0  # fmt: skip
    assert read_tracks(tmp_path / "c.csv").target_ids == ["male"]
    assert track(clip, "--model", "fake", "--boxes", "b.json", "--max-frames", 3, "--out",
                 "j.csv", "--quiet") == 0  # fmt: skip
    assert read_tracks(tmp_path / "j.csv").target_ids == ["f"]


# -- 12. duplicate --reinit entries: the last one won silently ----------------------------


def test_d12_duplicate_reinit_entries_are_refused(fake, clip, tmp_path, capsys):
    (tmp_path / "r.json").write_text(json.dumps([
        {"id": "0", "frame": 6, "box": [5, 5, 9, 9]},
        {"id": "0", "frame": 6, "box": [50, 5, 9, 9]},
    ]))  # fmt: skip
    assert track(clip, "--model", "fake", "--box", BOX, "--reinit", "r.json", "--quiet") == 2
    assert "duplicate reinit entry for target '0' at frame 6" in one_line_error(capsys)


# -- 13. --resume on a finished output re-tracked everything --------------------------------


def test_d13_resume_on_a_finished_output_says_so(fake, clip, tmp_path, caplog):
    args = ["--model", "fake", "--box", BOX, "--max-frames", 10, "--out", "f.csv", "--quiet"]
    assert track(clip, *args) == 0
    before = (tmp_path / "f.csv").read_bytes()
    with caplog.at_level(logging.INFO, logger="steptrack"):
        assert track(clip, *args, "--resume") == 0
    assert "already complete" in caplog.text
    assert len(fake) == 1  # no second tracker: nothing was tracked again
    assert (tmp_path / "f.csv").read_bytes() == before


# -- 7 and 13, the API: other frame sizes, tau and threads out of range ---------------------


def test_d7_api_step_on_a_frame_of_another_size_is_refused():
    from steptrack.errors import InputError
    from steptrack.tracking.tracker import Tracker

    from .scripted import ScriptedRunner

    tr = Tracker(runner=ScriptedRunner())
    frame = np.full((120, 160, 3), 90, np.uint8)
    tr.init(frame, [[40, 40, 40, 40]])
    small = np.full((60, 80, 3), 90, np.uint8)
    with pytest.raises(InputError, match="frame is 80x60, but tracking started on 160x120"):
        tr.step(small)
    with pytest.raises(InputError, match="frame is 80x60"):
        tr.reinit(small, {"0": [10, 10, 20, 20]})
    assert len(tr.step(frame).targets) == 1  # the tracker is unharmed
    tr.reset()
    tr.init(small, [[10, 10, 20, 20]])  # a new start may use another size


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"tau": 5}, "tau must be between 0 and 1"),
        ({"tau": 0.0}, "tau must be between 0 and 1"),
        ({"tau": 1.0}, "tau must be between 0 and 1"),
        ({"threads": -2}, "threads must be between 1 and [0-9]+, got -2"),
        ({"threads": 0}, "threads must be between 1 and [0-9]+, got 0"),
    ],
)
def test_d13_api_tau_and_threads_out_of_range_are_refused(kwargs, words):
    from steptrack.errors import ParameterError
    from steptrack.tracking.tracker import Tracker

    from .scripted import ScriptedRunner

    if "threads" in kwargs:  # the runner's option: checked before a session is made
        import steptrack

        with pytest.raises(ParameterError, match=words):
            Tracker(steptrack.load("flies"), **kwargs)
        with pytest.raises(ParameterError, match="threads goes with a bundle"):
            Tracker(runner=ScriptedRunner(), **kwargs)
        return
    with pytest.raises(ParameterError, match=words):
        Tracker(runner=ScriptedRunner(), **kwargs)


# -- the pieces: temp names, isolated writers, stale temps -----------------------------------


def test_unique_temps_keep_the_suffix_and_skip_reserved_names(tmp_path):
    from steptrack.files.atomic import unique_temp

    final = tmp_path / "out.h5"
    a, b = unique_temp(final), unique_temp(final)
    assert a != b and a.suffix == b.suffix == ".h5" and a.parent == tmp_path
    assert a.exists() and a.name.startswith(".out.") and a != final


def _crash() -> None:
    import signal

    os.kill(os.getpid(), signal.SIGSEGV)


def _fail() -> None:
    raise ValueError("boom\nsecond line")


def _write_one(path) -> None:
    path.write_text("1")


def test_isolated_writer_failures_are_one_line_errors(tmp_path):
    from steptrack.errors import OutputError
    from steptrack.files.isolated import isolated

    with pytest.raises(OutputError, match=r"x\.slp: cannot write \(the writer crashed \(signal"):
        isolated(_crash, tmp_path / "x.slp")
    with pytest.raises(OutputError) as e:
        isolated(_fail, tmp_path / "y.h5")
    assert str(e.value) == f"{tmp_path / 'y.h5'}: cannot write (boom)"
    isolated(_write_one, tmp_path / "ok", (tmp_path / "ok",))
    assert (tmp_path / "ok").read_text() == "1"


def test_temps_of_dead_runs_are_removed_under_the_lock(tmp_path):
    import subprocess

    from steptrack.files.locks import OutputLock

    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".o.{dead.pid}-0123abcd.tmp.avi"
    live = tmp_path / f".o.{os.getppid()}-0123abcd.tmp.mp4"  # a live process's temp stays
    other = tmp_path / f".other.{dead.pid}-0123abcd.tmp.mp4"  # another output's
    for p in (stale, live, other):
        p.write_bytes(b"x")
    lookalike = tmp_path / f".o.{dead.pid}-89abcdef.tmp.mp4"  # named like one, not listed
    lookalike.write_bytes(b"user")
    # The dead run's lock lists the temps it made (issue 23, defect 4: only those go).
    (tmp_path / "o.mp4.lock").write_text(f"{dead.pid}\n{stale.name}\n{live.name}\n")
    with OutputLock(tmp_path / "o.mp4"):
        assert (tmp_path / "o.mp4.lock").read_text() == f"{os.getpid()}\n"
    assert not stale.exists() and live.exists() and other.exists()
    assert lookalike.read_bytes() == b"user"
    assert not (tmp_path / "o.mp4.lock").exists()
