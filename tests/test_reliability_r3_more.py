"""Issue 23 (reliability round 3), defects 9 and 11 to 15: resume checks, manifest columns,
concurrent batches, analyze input, one-line errors and the library API's errors (10 and
the checkpoint half of 14 need the trained run of ``test_reliability_r3.py``, so are there).

Each was run against the code of 17a363b first and failed there (see the issue's note).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from steptrack import cli
from steptrack.errors import BundleError, InputError, ParameterError, StepError

from .reliability_support import KEYPOINTS, fake_bundle, write_clip
from .support import OPENFIELD
from .test_reliability_r3 import BOX, one_line

pytestmark = pytest.mark.usefixtures("alarm")


# -- 9. track --resume on a finished output ------------------------------------------------


def test_d9_resume_on_a_finished_output_checks_its_record(fake, clip, tmp_path, capsys):
    base = [
        "track",
        str(clip),
        "--model",
        "fake",
        "--out",
        "t.csv",
        "--max-frames",
        "10",
        "--quiet",
    ]
    assert cli.main([*base, "--box", BOX]) == 0
    done = (tmp_path / "t.csv").read_bytes()
    for change, words in (
        (["--box", "12,20,30,24"], "other boxes"),
        (["--box", BOX, "--tau", "0.5"], "--tau"),
        (["--box", BOX, "--pcutoff", "0.4"], "--pcutoff"),
        (["--box", BOX, "--max-frames", "1000"], "--max-frames"),
    ):
        line = one_line(capsys, cli.main([*base, *change, "--resume"]))
        assert words in line and "drop --resume" in line, line
    other = write_clip(tmp_path / "other.avi", 30)
    line = one_line(capsys, cli.main(["track", str(other), *base[2:], "--box", BOX, "--resume"]))
    assert "another video" in line
    assert (tmp_path / "t.csv").read_bytes() == done
    assert cli.main([*base, "--box", BOX, "--resume"]) == 0  # the same run: complete
    assert (tmp_path / "t.csv").read_bytes() == done


# -- 11. duplicate manifest columns --------------------------------------------------------


def test_d11_a_duplicate_manifest_column_is_refused(tmp_path):
    from steptrack.batch.videos import load_entries

    a, b = write_clip(tmp_path / "a.avi", 2), write_clip(tmp_path / "b.avi", 2)
    m = tmp_path / "m.csv"
    m.write_text(f"video,video,init,targets\n{a},{b},auto,1\n")  # valid but for the column
    with pytest.raises(InputError, match="'video' appears more than once"):
        load_entries(m)


# -- 12. two batches on one --out ----------------------------------------------------------


def test_d12_a_second_batch_on_one_out_is_refused(tmp_path, capsys):
    pytest.importorskip("distributed")
    from steptrack.files.locks import OutputLock

    vx = tmp_path / "vx"
    vx.mkdir()
    write_clip(vx / "a.avi", 4)
    boxes = tmp_path / "b.json"
    boxes.write_text(json.dumps([{"id": "0", "box": [10, 20, 30, 24]}]))
    out = tmp_path / "o"
    out.mkdir()
    with OutputLock(out / "summary.csv"):  # a batch that is running there
        rc = cli.main(["batch", str(vx), "--boxes", str(boxes), "--out", str(out), "--quiet"])
    assert "being written by another steptrack run" in one_line(capsys, rc)
    assert sorted(p.name for p in out.iterdir()) == []


# -- 13. analyze input ---------------------------------------------------------------------


def _tracks(tmp_path: Path, video: Path) -> Path:
    out = tmp_path / "t.csv"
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
                "8",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    return out


def test_d13_analyze_refuses_duplicate_rows_negative_frames_and_nan(fake, clip, tmp_path, capsys):
    t = _tracks(tmp_path, clip)
    lines = t.read_text().splitlines(keepends=True)
    dup = tmp_path / "dup.csv"
    moved = lines[3].split(",")
    moved[2] = str(float(moved[2]) + 500)  # the same (frame, target), another position
    dup.write_text("".join(lines) + ",".join(moved))
    neg = tmp_path / "neg.csv"
    neg.write_text(lines[0] + "-5" + lines[1][lines[1].index(",") :] + "".join(lines[2:]))
    for bad, words in ((dup, "has more than one row"), (neg, "frame -5 is negative")):
        for argv in (
            ["analyze", str(bad), "--fps", "25", "--out", str(tmp_path / "a")],
            ["eval", str(bad), str(t)],
        ):
            assert words in one_line(capsys, cli.main(argv))
    line = one_line(
        capsys,
        cli.main(
            [
                "analyze",
                str(t),
                "--fps",
                "25",
                "--moving-threshold",
                "nan",
                "--out",
                str(tmp_path / "a"),
            ]
        ),
    )
    assert "--moving-threshold" in line
    assert not (tmp_path / "a").exists()


# -- 14. tracebacks instead of one-line errors ---------------------------------------------


def test_d14_deeply_nested_json_is_a_one_line_error(fake, clip, tmp_path, capsys):
    from steptrack.labels.readers import read_labels

    deep = "[" * 100_000 + "]" * 100_000
    for opt in ("--boxes", "--reinit"):
        p = tmp_path / f"deep{opt[2:]}.json"
        p.write_text(deep)
        args = [] if opt == "--boxes" else ["--box", BOX]
        rc = cli.main(["track", str(clip), "--model", "fake", *args, opt, str(p), "--quiet"])
        assert "nested" in one_line(capsys, rc)
    coco = tmp_path / "coco.json"
    coco.write_text('{"images": ' + deep + "}")
    with pytest.raises(InputError, match="nested"):
        read_labels(coco)
    b = tmp_path / "bundle"
    fake_bundle(b)
    (b / "model.json").write_text('{"name": ' + deep + "}")
    from steptrack.model.manifest import read_manifest

    with pytest.raises(BundleError, match="nested"):
        read_manifest(b / "model.json")


# -- 15. minor ones ------------------------------------------------------------------------


def test_d15_time_budget_zero_is_refused(tmp_path, capsys):
    pytest.importorskip("torch")
    line = one_line(
        capsys,
        cli.main(
            ["train", str(OPENFIELD), "--out", str(tmp_path / "r"), "--time-budget", "0", "--quiet"]
        ),
    )
    assert "--time-budget" in line and not (tmp_path / "r").exists()


def test_d15_api_errors_are_step_errors():
    from steptrack.checks import max_threads, validate_boxes
    from steptrack.model.bundle import load
    from steptrack.model.spec import ModelSpec
    from steptrack.tracking.tracker import Tracker

    class Runner:
        spec = ModelSpec(name="r", keypoints=KEYPOINTS, skeleton=((0, 1),))

    with pytest.raises(ParameterError, match="threads"):
        Tracker(load("flies"), threads=1000 + max_threads())
    for bad in (0, 1.7):
        with pytest.raises(ParameterError, match="min_update_interval"):
            Tracker(Runner(), min_update_interval=bad)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="bundle or a runner"):
        Tracker()  # type: ignore[call-arg]
    with pytest.raises(InputError, match="numbers"):
        validate_boxes([[1, 2, 3, 4], [1, 2]], 100, 100)
    with pytest.raises(BundleError, match="None"):
        load(None)  # type: ignore[arg-type]

    tr = Tracker(runner=Runner())  # type: ignore[arg-type]
    tr._size = (96, 128)  # as after init()
    with pytest.raises(InputError, match="frame size"):
        tr.rescale(float("nan"), 96)
    assert issubclass(ParameterError, StepError)
    np.testing.assert_equal(tr._size, (96, 128))


def test_d15_demo_has_the_resume_its_interrupt_message_names(capsys):
    from steptrack.cli import build_parser

    args = build_parser(["demo"]).parse_args(["demo", "--resume"])
    assert args.resume is True
