"""steptrack analyze (steptrack.analysis.behaviour): hand-computed speeds and distances on a tiny tidy CSV, plots, errors."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from steptrack.analysis import behaviour as A
from steptrack.cli import main
from steptrack.errors import InputError, ParameterError
from steptrack.io.tracks_read import read_tracks

HEAD = (
    "frame,target,x1,y1,x2,y2,box_score,lost,memory_update,decode_failed,nose_x,nose_y,nose_score"
)

# target a: box centres (10,10) (13,14) (13,14) lost (16,18) (16,22)
#   steps 5, 0, -, -, 4 -> at 2 fps speeds 10, 0, nan, nan, 8; distance 9
# target b: nose (0,0) (0,1) nan (0,3) (0,4) (0,5) and a decode failure on frame 2
ROWS = """\
0,a,8,8,12,12,0.9,0,1,0,1,1,0.9
0,b,0,0,4,4,0.9,0,1,0,0,0,0.9
1,a,11,12,15,16,0.9,0,1,0,1,1,0.9
1,b,0,0,4,4,0.9,0,1,0,0,1,0.9
2,a,11,12,15,16,0.9,0,1,0,1,1,0.9
2,b,nan,nan,nan,nan,nan,0,0,1,nan,nan,nan
3,a,50,50,54,54,0.2,1,0,0,1,1,0.9
3,b,0,0,4,4,0.9,0,1,0,0,3,0.9
4,a,14,16,18,20,0.9,0,1,0,1,1,0.9
4,b,0,0,4,4,0.9,0,1,0,0,4,0.9
5,a,14,20,18,24,0.9,0,1,0,1,1,0.9
5,b,0,0,4,4,0.9,0,1,0,0,5,0.9
"""


@pytest.fixture()
def tracks_csv(tmp_path: Path) -> Path:
    p = tmp_path / "tracks.csv"
    p.write_text(HEAD + "\n" + ROWS)
    return p


def test_box_centre_speeds_by_hand(tracks_csv: Path):
    series, summary = A.analyze_tracks(read_tracks(tracks_csv), 2.0, moving_threshold=5.0)
    a = series[0]
    np.testing.assert_allclose(a.speed, [np.nan, 10, 0, np.nan, np.nan, 8])
    sa = summary[0]
    assert sa["target"] == "a"
    assert sa["distance"] == pytest.approx(9.0)
    assert sa["frames_with_position"] == 5
    assert sa["fraction_moving"] == pytest.approx(2 / 3)
    assert (sa["speed_q25"], sa["speed_median"], sa["speed_q75"]) == pytest.approx((4, 8, 9))
    assert sa["mean_speed"] == pytest.approx(6.0)
    assert sa["duration_s"] == pytest.approx(3.0)
    # box centre of b never moves: speeds 0 where defined (frame 2 failed to decode)
    np.testing.assert_allclose(series[1].speed, [np.nan, 0, np.nan, np.nan, 0, 0])


def test_keypoint_and_units(tracks_csv: Path):
    tr = read_tracks(tracks_csv)
    series, summary = A.analyze_tracks(tr, 2.0, px_per_unit=2.0, keypoint="nose")
    b = series[1]
    np.testing.assert_allclose(b.speed, [np.nan, 1, np.nan, np.nan, 1, 1])  # 1 px/frame
    assert summary[1]["distance"] == pytest.approx(1.5)  # 3 px / 2
    np.testing.assert_allclose(b.xy[5], [0, 2.5])
    # default threshold: half a body length (4 px boxes -> 2 px = 1 unit) per second
    assert summary[0]["moving_threshold"] == pytest.approx(1.0)
    with pytest.raises(InputError, match="unknown keypoint 'tail'"):
        A.analyze_tracks(tr, 2.0, keypoint="tail")
    with pytest.raises(ParameterError, match="^fps must be a positive number"):
        A.analyze_tracks(tr, 0.0)
    with pytest.raises(ParameterError, match="^px_per_unit must be a positive number") as e:
        A.analyze_tracks(tr, 2.0, px_per_unit=-1.0)
    assert e.value.named("--px-per-unit") == "--px-per-unit must be a positive number, got -1.0"
    with pytest.raises(ParameterError, match="^smooth_frames must be at least 1"):
        A.analyze_tracks(tr, 2.0, smooth_frames=0)
    with pytest.raises(ParameterError, match="^moving_threshold must be >= 0"):
        A.analyze_tracks(tr, 2.0, moving_threshold=-1.0)


def test_smoothing_stays_inside_valid_runs():
    xy = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [np.nan, np.nan], [10, 0], [12, 0]], float)
    frames = np.arange(7)
    s = A.smooth(xy, frames, 3)
    np.testing.assert_allclose(s[:4, 0], [0.5, 1, 2, 2.5])
    assert np.isnan(s[4, 0])
    np.testing.assert_allclose(s[5:, 0], [11, 11])
    np.testing.assert_allclose(A.smooth(xy, frames, 1), xy)
    # a gap in frame numbers (no CSV rows) splits a run and gives no speed across it
    frames = np.array([0, 1, 2, 3, 4, 20, 21])
    xy2 = np.nan_to_num(xy, nan=4.0)
    sp, step = A.speed_series(xy2, frames, 10.0)
    assert np.isnan(sp[5]) and sp[6] == pytest.approx(20.0)
    s2 = A.smooth(xy2, frames, 3)
    np.testing.assert_allclose(s2[5:, 0], [11, 11])


def test_events(tmp_path: Path):
    p = tmp_path / "ev.csv"
    p.write_text("frame,label\n10,on\n30,\n")
    ev = A.read_events(p, 5.0)
    assert [(e.time_s, e.label) for e in ev] == [(2.0, "on"), (6.0, "")]
    p.write_text("time_s\n1.5\n")
    assert A.read_events(p, 5.0)[0].time_s == 1.5
    p.write_text("when,label\n1,x\n")
    with pytest.raises(InputError, match="'frame' or 'time_s'"):
        A.read_events(p, 5.0)
    p.write_text("frame\nsoon\n")
    with pytest.raises(InputError, match="bad event time"):
        A.read_events(p, 5.0)
    with pytest.raises(InputError, match="not found"):
        A.read_events(tmp_path / "none.csv", 5.0)


def test_cli_writes_tables_and_plots(tracks_csv: Path, tmp_path: Path, capsys):
    ev = tmp_path / "ev.csv"
    ev.write_text("time_s,label\n1.0,stimulus\n")
    out = tmp_path / "out"
    args = ["analyze", str(tracks_csv), "--fps", "2", "--px-per-unit", "2", "--unit", "mm"]
    args += ["--moving-threshold", "2.5", "--events", str(ev), "--out", str(out)]
    assert main(args) == 0
    assert "distance (mm)" in capsys.readouterr().out
    for name in ("trajectories.png", "speed.png", "occupancy.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000
    with open(out / "summary.csv", newline="") as f:
        summary = list(csv.DictReader(f))
    assert summary[0]["target"] == "a" and summary[0]["unit"] == "mm"
    assert float(summary[0]["distance"]) == pytest.approx(4.5)
    assert float(summary[0]["fraction_moving"]) == pytest.approx(2 / 3)
    with open(out / "speed.csv", newline="") as f:
        speed = list(csv.DictReader(f))
    assert len(speed) == 12
    r = next(r for r in speed if r["frame"] == "1" and r["target"] == "a")
    assert float(r["speed"]) == pytest.approx(5.0) and r["moving"] == "1"
    assert math.isnan(float(speed[0]["speed"])) and speed[0]["moving"] == ""


def test_cli_bad_inputs(tracks_csv: Path, tmp_path: Path, capsys):
    out = str(tmp_path / "o")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    header_only = tmp_path / "header.csv"
    header_only.write_text(HEAD + "\n")
    cases = [
        (["analyze", str(tracks_csv), "--fps", "0", "--out", out], "--fps must be"),
        (
            ["analyze", str(tracks_csv), "--fps", "2", "--px-per-unit", "-1", "--out", out],
            "--px-per-unit must be",
        ),
        (
            ["analyze", str(tracks_csv), "--fps", "2", "--moving-threshold", "-1", "--out", out],
            "--moving-threshold must be",
        ),
        (["analyze", str(tracks_csv), "--fps", "2", "--keypoint", "x", "--out", out], "keypoint"),
        (["analyze", str(tmp_path / "nope.csv"), "--fps", "2", "--out", out], "no such file"),
        (["analyze", str(empty), "--fps", "2", "--out", out], "empty"),
        (["analyze", str(header_only), "--fps", "2", "--out", out], "no rows"),
        (["analyze", str(tracks_csv), "--fps", "2", "--unit", "mm", "--out", out], "--unit"),
        (
            ["analyze", str(tracks_csv), "--fps", "2", "--smooth", "0", "--out", out],
            "--smooth must",
        ),
    ]
    for argv, msg in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, (argv, err)
