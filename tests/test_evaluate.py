"""steptrack eval: evaluate_arrays by hand, ground-truth frame mapping, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from steptrack.analysis import eval_files as F
from steptrack.analysis import evaluation as E
from steptrack.cli import main
from steptrack.cli.eval import parse_frames, parse_targets
from steptrack.errors import InputError, ParameterError
from steptrack.geometry import box_from_keypoints
from steptrack.io.tracks import BASE_COLUMNS, header

NAN = np.nan
FLIES = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "flies"
SLP = FLIES / "20190128_113421.120s.predictions.slp"


def _two_targets():
    """3 frames, 2 ground-truth targets, 2 keypoints; track ids reversed vs ground truth."""
    gk = np.zeros((3, 2, 2, 2))
    gk[:, 0] = [[0.0, 0.0], [10.0, 10.0]]
    gk[:, 1] = [[100.0, 0.0], [110.0, 10.0]]
    gb = np.zeros((3, 2, 4))
    gb[:, 0] = [0, 0, 10, 10]
    gb[:, 1] = [100, 0, 110, 10]
    pk = gk[:, ::-1].copy()  # track 0 follows gt 1, track 1 follows gt 0
    pb = gb[:, ::-1].copy()
    pk[1, 1, 0] = [3.0, 4.0]  # gt0/kp0 off by 5 px on frame 1
    pk[2, 0] = NAN  # track 0 has no keypoints on frame 2
    pb[2, 1] = [0, 0, 10, 5]  # IoU 0.5 on frame 2
    return pb, pk, gb, gk


def test_evaluate_arrays_by_hand():
    pb, pk, gb, gk = _two_targets()
    res = E.evaluate_arrays(
        pb, pk, gb, gk, keypoint_names=["a", "b"], target_ids=["t0", "t1"], gt_ids=["g0", "g1"]
    )
    assert res["matching"] == {"t0": "g1", "t1": "g0"}
    t0, t1 = res["targets"]
    assert (t0["target"], t0["gt"], t0["frames"]) == ("t0", "g1", 3)
    # t0: exact where present, 2 keypoints missing on frame 2
    assert t0["mse"] == 0.0
    assert t0["pdj@0.05"] == pytest.approx(4 / 6)
    assert t0["missing_keypoints"] == 2
    # t1: one keypoint 5 px off -> MSE 25 / 6; diagonal 14.14 -> 0.05 * d = 0.71 px: miss
    assert t1["mse"] == pytest.approx(25 / 6)
    assert t1["pdj@0.05"] == pytest.approx(5 / 6)
    assert t1["mean_iou"] == pytest.approx(2.5 / 3)
    assert t1["op@0.50"] == pytest.approx(2 / 3)  # IoU must exceed 0.5
    assert t1["per_keypoint"]["a"]["mean_px"] == pytest.approx(5 / 3)
    assert t1["per_keypoint"]["a"]["median_px"] == 0.0
    # OKS of t1 frame 1 with s^2 = 100, k = 2 * sigma
    k2 = (2 * 0.067) ** 2
    oks1 = (math.exp(-25 / (2 * 100 * k2)) + 1) / 2
    assert t1["oks"] == pytest.approx((1 + oks1 + 1) / 3)
    assert t0["oks"] == pytest.approx((1 + 1 + 0) / 3)
    ov = res["overall"]
    assert ov["frames"] == 6
    assert ov["mse"] == pytest.approx(25 / 10)  # 10 scored keypoints
    assert ov["pdj@0.05"] == pytest.approx(9 / 12)
    assert ov["swap_frames"] == 0 and ov["lost_frames"] == 0
    assert len(ov["op_curve"]) == len(res["op_thresholds"])


def test_evaluate_arrays_swaps_lost_and_explicit_assignment():
    pb, pk, gb, gk = _two_targets()
    lost = np.zeros((3, 2), bool)
    lost[2, 0] = True
    # the wrong pairing: every frame with overlap is a swap
    res = E.evaluate_arrays(pb, pk, gb, gk, assignment=[0, 1], lost=lost)
    assert res["targets"][0]["swap_frames"] == 3
    assert res["targets"][1]["swap_frames"] == 3
    assert res["overall"]["lost_frames"] == 1
    assert res["targets"][0]["mean_iou"] == 0.0
    # a ground-truth target unlabelled on a frame is not evaluated there
    gb2 = gb.copy()
    gb2[0, 0] = NAN
    res = E.evaluate_arrays(pb, pk, gb2, gk)
    assert res["targets"][1]["frames"] == 2
    # an unmatched track
    res = E.evaluate_arrays(pb, pk, gb, gk, assignment=[1, -1])
    assert len(res["targets"]) == 1 and res["unmatched_gt"] == ["0"]


def _write_tracks(path: Path, names, rows) -> Path:
    """rows: (frame, target, box4, lost, kps (K, 2))."""
    lines = [",".join(header(names))]
    for fr, tid, box, lost, kp in rows:
        flags = ["1", *["0"] * (len(BASE_COLUMNS) - 9)]  # memory_update, then the 0 flags
        vals = [str(fr), tid, *(f"{v:.3f}" for v in box), "0.9", str(lost), *flags]
        for x, y in kp:
            vals += ["nan" if np.isnan(x) else f"{x:.3f}", "nan" if np.isnan(y) else f"{y:.3f}"]
            vals.append("0.9")
        lines.append(",".join(vals))
    path.write_text("\n".join(lines) + "\n")
    return path


def _dlc_folder(root: Path) -> Path:
    """Single-animal DLC labels on img0001 and img0003 of a 5-image folder."""
    folder = root / "labeled-data" / "seq"
    folder.mkdir(parents=True)
    for i in range(5):
        (folder / f"img{i:04d}.png").write_bytes(b"x")
    rows = [
        ["scorer", "me", "me", "me", "me"],
        ["bodyparts", "nose", "nose", "tail", "tail"],
        ["coords", "x", "y", "x", "y"],
        ["labeled-data/seq/img0001.png", "10", "10", "50", "30"],
        ["labeled-data/seq/img0003.png", "20", "10", "60", "30"],
    ]
    p = folder / "CollectedData_me.csv"
    p.write_text("\n".join(",".join(r) for r in rows) + "\n")
    return p


def test_files_image_folder_frames_by_position(tmp_path: Path):
    gt = _dlc_folder(tmp_path)
    kp1 = np.array([[10.0, 10.0], [50.0, 30.0]])
    kp3 = np.array([[23.0, 14.0], [60.0, 30.0]])  # nose 5 px off
    rows = [
        (f, "animal_0", box_from_keypoints(k), 0, k)
        for f, k in [(0, kp1), (1, kp1), (2, kp1), (3, kp3), (4, kp3)]
    ]
    # extra keypoint column not in the ground truth is ignored
    names = ["nose", "tail"]
    tr = _write_tracks(tmp_path / "t.csv", names, rows)
    res = F.evaluate_files(tr, gt)
    assert res["frames_evaluated"] == 2
    assert (res["first_frame"], res["last_frame"]) == (1, 3)
    d = res["targets"][0]
    assert (d["target"], d["gt"]) == ("animal_0", "animal")  # untracked single animal
    assert d["mse"] == pytest.approx(25 / 4)
    assert d["per_keypoint"]["nose"]["mean_px"] == pytest.approx(2.5)
    # --frames 2: keeps frame 3 only
    res = F.evaluate_files(tr, gt, frames=(2, None))
    assert res["frames_evaluated"] == 1 and res["first_frame"] == 3


def test_files_model_sigmas_and_box_rule(tmp_path: Path):
    from steptrack.model.spec import CropGeometry, ModelSpec

    gt = _dlc_folder(tmp_path)
    bundle = tmp_path / "bundle"
    bundle.mkdir()
    spec = ModelSpec(
        name="m",
        keypoints=("tail", "nose"),
        oks_sigmas=(0.2, 0.1),
        geometry=CropGeometry(pad_frac=0.0, min_pad_px=1.0),
    )
    (bundle / "model.json").write_text(spec.to_json())
    kp = np.array([[10.0, 10.0], [50.0, 30.0]])
    tr = _write_tracks(tmp_path / "t.csv", ["nose", "tail"], [(1, "a", [9, 9, 51, 31], 0, kp)])
    res = F.evaluate_files(tr, gt, model=str(bundle))
    assert res["sigmas"] == [0.1, 0.2]  # matched by name
    assert res["overall"]["mean_iou"] == pytest.approx(1.0)  # gt box: extent + 1 px


def test_files_errors(tmp_path: Path):
    gt = _dlc_folder(tmp_path)
    kp = np.array([[10.0, 10.0], [50.0, 30.0]])
    tr = _write_tracks(tmp_path / "t.csv", ["snout", "tailbase"], [(1, "a", [0, 0, 9, 9], 0, kp)])
    with pytest.raises(InputError, match="no keypoint names in common"):
        F.evaluate_files(tr, gt)
    tr = _write_tracks(tmp_path / "u.csv", ["nose", "tail"], [(1, "a", [0, 0, 9, 9], 0, kp)])
    # errors about a parameter's value name the parameter, never a command-line option
    with pytest.raises(ParameterError, match="^targets: no ground-truth track") as e:
        F.evaluate_files(tr, gt, targets={"a": "nobody"})
    assert e.value.parameter == "targets"
    assert e.value.named("--targets").startswith("--targets: no ground-truth track")
    with pytest.raises(ParameterError, match="^targets: no track 'b'"):
        F.evaluate_files(tr, gt, targets={"b": "animal"})
    with pytest.raises(ParameterError, match="no labelled frame .* and frames 2:None$") as e:
        F.evaluate_files(tr, gt, frames=(2, None))
    assert e.value.parameter == "frames"
    with pytest.raises(ParameterError, match="matches source 'zzz'") as e:
        F.evaluate_files(tr, gt, source="zzz")
    assert e.value.parameter == "source"
    with pytest.raises(InputError, match="--targets"):
        parse_targets("track_0:fly0")
    with pytest.raises(InputError, match="--frames"):
        parse_frames("12")
    assert parse_frames("5:") == (5, None)
    assert parse_targets("a=b, c=d") == {"a": "b", "c": "d"}


@pytest.mark.usefixtures("shared_data")
def test_cli_on_sleap_labels(tmp_path: Path, capsys):
    from steptrack.labels.readers import read_slp

    pose = read_slp(SLP)
    names = list(pose.keypoint_names)
    rows = []
    lab = {lf.frame_index: lf for lf in pose.frames}
    for f in range(2400, 2410):
        by = {i.track: i.keypoints for i in lab[f].instances}
        for tid, g in (("track_0", "track_1"), ("track_1", "track_0")):  # ids swapped
            kp = by[g] + 1.0
            rows.append((f, tid, box_from_keypoints(kp), int(f == 2405), kp))
    tr = _write_tracks(tmp_path / "t.csv", names, rows)
    out = tmp_path / "sub" / "eval.json"
    assert main(["eval", str(tr), str(SLP), "--json", str(out), "--frames", "2401:"]) == 0
    text = capsys.readouterr().out
    assert "track_0" in text and "PDJ" in text and "per-keypoint" in text
    res = json.loads(out.read_text())
    assert res["matching"] == {"track_0": "track_1", "track_1": "track_0"}
    assert res["overall"]["frames"] == 18
    assert res["overall"]["pdj@0.05"] == pytest.approx(1.0)
    assert res["overall"]["mse"] == pytest.approx(2.0, rel=1e-3)  # CSV has 3 decimals
    assert res["overall"]["lost_frames"] == 2
    assert res["overall"]["swap_frames"] == 0
    # forcing the wrong pairing shows swaps
    wrong = "track_0=track_0,track_1=track_1"
    assert main(["eval", str(tr), str(SLP), "--targets", wrong, "--json", str(out)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err  # an existing output (issue 23)
    assert (
        main(["eval", str(tr), str(SLP), "--targets", wrong, "--json", str(out), "--overwrite"])
        == 0
    )
    res = json.loads(out.read_text())
    assert res["overall"]["swap_frames"] == 20 and res["overall"]["mean_iou"] < 0.1
    assert main(["eval", str(tr), str(SLP), "--targets", "track_0=nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("steptrack: error: --targets: no ground-truth track 'nope'"), err
    assert main(["eval", str(tr), str(SLP), "--frames", "900:1000"]) == 2
    err = capsys.readouterr().err
    assert err.rstrip().endswith("and --frames 900:1000") and len(err.splitlines()) == 1, err
    assert main(["eval", str(tr), str(SLP), "--source", "zzz"]) == 2
    err = capsys.readouterr().err
    assert "no labelled video or image folder matches --source 'zzz'" in err, err
