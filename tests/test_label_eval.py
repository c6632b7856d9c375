"""``steptrack eval LABELS --model BUNDLE`` (by source name), ``steptrack boxes``, the
tracks-CSV source check, image folders (auto-init, natural order, mixed sizes) and the
single-animal DLC layout. No torch: the shipped openfield bundle is the model."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from .support import OPENFIELD, ROOT

M4S1 = OPENFIELD / "labeled-data" / "m4s1"
TEST = ["img0000.png", "img0010.png", "img0020.png"]
OTHER = ["img0001.png", "img0055.png"]


def _cli(*argv, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "steptrack.cli", *map(str, argv)],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        timeout=600,
    )


def _copy_labels(tmp_path: Path, names: list[str], seed: int = 0) -> Path:
    """The labels of ``names`` in shuffled rows, images linked into another folder."""
    folder = tmp_path / "copy" / "m4s1"
    folder.mkdir(parents=True)
    lines = (M4S1 / "CollectedData_Pranav.csv").read_text().splitlines()
    rows = {Path(r.split(",")[0]).name: r for r in lines[3:]}
    body = []
    for n in names:
        shutil.copy(M4S1 / n, folder / n)  # a real copy (links resolve to the originals)
        body.append(str(folder / n) + "," + rows[n].split(",", 1)[1])
    body = [body[i] for i in np.random.default_rng(seed).permutation(len(body))]
    csv = folder / "CollectedData_copy.csv"
    csv.write_text("\n".join(lines[:3] + body) + "\n")
    return csv


def _split_file(tmp_path: Path) -> Path:
    p = tmp_path / "split.json"
    p.write_text(
        json.dumps(
            {
                "rule": "by_image",
                "seed": 0,
                "train": [{"source": n, "frame": 0} for n in OTHER],
                "test": [{"source": n, "frame": 0} for n in TEST],
            }
        )
    )
    return p


@pytest.mark.usefixtures("shared_data")
def test_eval_matches_by_source_name(tmp_path):
    """The project's labels and a shuffled copy in another folder give the same numbers."""
    from steptrack.analysis.label_eval import evaluate_labels

    split = _split_file(tmp_path)
    a = evaluate_labels(
        OPENFIELD, "openfield", split="all", split_file=split, sequence_frames=3, threads=1
    )
    b = evaluate_labels(
        _copy_labels(tmp_path, OTHER + TEST),
        "openfield",
        split="all",
        split_file=split,
        sequence_frames=3,
        threads=1,
    )
    assert set(a["results"]) == {"train", "test"}
    assert a["results"]["test"]["frames"] == 3 and a["results"]["train"]["frames"] == 2
    for side in ("train", "test"):
        for setting in ("top_down", "step"):
            x, y = a["results"][side][setting], b["results"][side][setting]
            assert x["per_keypoint"] == y["per_keypoint"]
            assert x["oks"] == pytest.approx(y["oks"]) and x["instances"] == y["instances"]
    td = a["results"]["test"]["top_down"]
    assert list(td["per_keypoint"]) == ["snout", "leftear", "rightear", "tailbase"]
    assert {"mean_px", "median_px", "rmse_px", "pdj@0.05"} <= set(td["per_keypoint"]["snout"])
    assert td["pdj@0.05"] > 0.5  # the shipped bundle on labelled images (it trained on 2 of 3)
    assert a["results"]["test"]["step"]["instances"] == 3 * 2


@pytest.mark.usefixtures("shared_data")
def test_eval_cli_images_json_and_errors(tmp_path):
    out = tmp_path / "drawn"
    r = _cli(
        "eval",
        OPENFIELD,
        "--model",
        "openfield",
        "--split-file",
        _split_file(tmp_path),
        "--images",
        out,
        "--json",
        tmp_path / "e.json",
        "--no-sequences",
        "--threads",
        "1",
    )
    assert r.returncode == 0, r.stderr
    assert "per-keypoint error, test, top-down" in r.stdout and "RMSE" in r.stdout
    assert "keypoint score against PDJ@0.05 hits, all targets: AUROC" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == sorted(
        n.replace(".png", "") + ".png" for n in TEST
    )
    d = json.loads((tmp_path / "e.json").read_text())
    assert d["results"]["test"]["images"][0]["source"] in TEST
    rel = d["results"]["test"]["top_down"]["score_reliability"]
    assert rel["keypoints"] == sum(b["count"] for b in rel["bins"]) > 0
    r = _cli("eval", OPENFIELD, "--model", "openfield")  # the shipped bundle records no split
    assert r.returncode == 2 and "--split all" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.usefixtures("shared_data")
def test_boxes_round_trip_into_track(tmp_path):
    r = _cli("boxes", OPENFIELD, "--image", "img0005.png", "--out", tmp_path / "b.json")
    assert r.returncode == 0, r.stderr
    (entry,) = json.loads((tmp_path / "b.json").read_text())
    assert entry["frame"] == 5 and entry["source"] == "img0005.png"
    r = _cli(
        "track",
        M4S1,
        "--boxes",
        tmp_path / "b.json",
        "--model",
        "openfield",
        "--max-frames",
        "1",
        "--out",
        tmp_path / "t.csv",
        "--quiet",
        "--threads",
        "1",
    )
    assert r.returncode == 0, r.stderr
    row = (tmp_path / "t.csv").read_text().splitlines()[1].split(",")
    x, y, w, h = entry["box"]
    assert int(row[0]) == 5
    np.testing.assert_allclose([float(v) for v in row[2:6]], [x, y, x + w, y + h], atol=0.01)


@pytest.mark.usefixtures("shared_data")
def test_boxes_clipped_to_the_image_with_a_warning(tmp_path, caplog):
    from steptrack.labels.label_boxes import label_boxes
    from steptrack.labels.readers import Instance, LabeledFrame, PoseData

    kp = np.array([[1.0, 2.0], [40.0, 30.0], [20.0, 10.0], [30.0, 5.0]])
    pose = PoseData(
        ("a", "b", "c", "d"),
        (),
        [LabeledFrame(str(M4S1 / "img0003.png"), 0, (Instance(kp),))],
        False,
    )
    (b,) = label_boxes(pose)
    np.testing.assert_allclose(b.box_xywh, [0, 0, 48, 38])  # (-7, -6, 55, 44) clipped
    assert b.frame == 3 and "clipped to the 640x480 image" in caplog.text
    r = _cli("boxes", _copy_labels(tmp_path, ["img0003.png"]))
    assert r.returncode == 0 and json.loads(r.stdout)[0]["frame"] == 0  # its own folder


@pytest.mark.usefixtures("shared_data")
def test_tracks_csv_from_other_images_is_refused(tmp_path):
    from steptrack.analysis.eval_files import evaluate_files
    from steptrack.errors import InputError
    from steptrack.io.frame_record import write_frame_record
    from steptrack.io.video import list_images

    labels = _copy_labels(tmp_path, OTHER + TEST)
    folder = labels.parent
    r = _cli("boxes", labels, "--frame", "0", "--out", tmp_path / "b.json")
    assert r.returncode == 0, r.stderr
    csv = tmp_path / "t.csv"
    r = _cli(
        "track",
        folder,
        "--boxes",
        tmp_path / "b.json",
        "--model",
        "openfield",
        "--out",
        csv,
        "--quiet",
        "--threads",
        "1",
    )
    assert r.returncode == 0, r.stderr
    write_frame_record(csv, M4S1, [M4S1 / f"img{i:04d}.png" for i in range(90, 95)])
    with pytest.raises(InputError, match="different sources"):
        evaluate_files(csv, labels)
    write_frame_record(csv, folder, list_images(folder))
    res = evaluate_files(csv, labels)
    assert res["frames_evaluated"] == 5
    assert "pdj@0.05" in res["overall"]["per_keypoint"]["snout"]


@pytest.mark.usefixtures("shared_data")
def test_auto_init_on_an_image_folder():
    from steptrack.autoinit.targets import find_targets
    from steptrack.geometry import box_from_keypoints, box_iou, xywh_to_xyxy
    from steptrack.labels.readers import read_labels

    (box,) = find_targets(str(M4S1), 1, init_frame=0)
    lab = box_from_keypoints(read_labels(OPENFIELD).frames[0].instances[0].keypoints)
    assert box_iou(xywh_to_xyxy(box), lab) > 0.3


def test_natural_order_is_the_same_in_training_and_tracking(tmp_path):
    import cv2
    from steptrack.export.frame_cache import FrameStore
    from steptrack.io.video import VideoReader

    for i in (10, 2, 1):
        cv2.imwrite(str(tmp_path / f"img{i}.png"), np.full((8, 8, 3), i, np.uint8))
    store = FrameStore()
    reader = VideoReader(tmp_path, prefetch=0)
    assert [p.name for p in reader.files] == ["img1.png", "img2.png", "img10.png"]
    for index, frame in reader:
        assert np.array_equal(store.get(str(tmp_path), index), frame)


def test_mixed_sizes_drawn_without_stretching():
    from steptrack.io.overlay import letterbox

    tall = np.full((100, 50, 3), 200, np.uint8)
    out = letterbox(tall, (200, 100))
    assert out.shape == (100, 200, 3)
    cols = np.nonzero(out[50, :, 0])[0]
    assert len(cols) == 50 and cols[0] == 75  # 50 px wide, centred: no stretching


def test_single_animal_dlc_layout(tmp_path):
    from steptrack.io.dlc import write_dlc

    kp = np.arange(2 * 1 * 2 * 3, dtype=float).reshape(2, 1, 2, 3)
    write_dlc(tmp_path / "one.csv", [0, 1], kp, ["mouse"], ["snout", "tail"], "sc")
    head = (tmp_path / "one.csv").read_text().splitlines()
    assert [h.split(",")[0] for h in head[:3]] == ["scorer", "bodyparts", "coords"]
    assert head[3].startswith("0,0.000,1.000,2.0000")
    kp2 = np.zeros((2, 2, 2, 3))
    write_dlc(tmp_path / "two.csv", [0, 1], kp2, ["a", "b"], ["snout", "tail"], "sc")
    assert (tmp_path / "two.csv").read_text().splitlines()[1].startswith("individuals")


# ------------------------------------------------ evaluation sequences keep frame 0 whole
def test_evaluation_trajectory_resamples_then_falls_back_to_the_identity():
    from steptrack.trajectory import (
        Motion,
        affine_points,
        evaluation_trajectory,
        points_inside,
        similarity_trajectory,
    )

    c, s, shape = np.array([50.0, 40.0]), np.array([60.0, 50.0]), (80, 100, 3)
    kps = np.array([[[20.0, 15.0], [80.0, 65.0], [np.nan, np.nan]]])
    # a first draw that keeps the points is used as drawn: default_rng(seed)
    still = Motion(0.0, (1.0, 1.0), 0.0)
    first = similarity_trajectory(np.random.default_rng([3, 7]), 9, c, s, still)[0]
    np.testing.assert_array_equal(evaluation_trajectory((3, 7), 9, c, s, kps, shape, still), first)
    # wide motions: redrawn until frame 0 keeps every point that was inside the image
    wide = Motion(20.0, (0.8, 1.25), 0.5)
    redrawn = 0
    for seed in range(20):
        mats = evaluation_trajectory((seed, 1), 9, c, s, kps, shape, wide)
        assert np.all(points_inside(affine_points(mats[0], kps[:, :2]), shape))
        first = similarity_trajectory(np.random.default_rng([seed, 1]), 9, c, s, wide)[0]
        redrawn += not np.array_equal(mats, first)
        np.testing.assert_array_equal(
            mats, evaluation_trajectory((seed, 1), 9, c, s, kps, shape, wide)
        )
    assert redrawn > 0
    # growing >= 1.5x about the centre always pushes points near the corners out: frame 0 is
    # the identity and the path moves on from it
    corners = np.array([[[1.0, 1.0], [98.0, 78.0]]])
    big = Motion(10.0, (1.5, 2.0), 0.2)
    mats = evaluation_trajectory((3, 7), 9, c, s, corners, shape, big)
    np.testing.assert_array_equal(mats[0], np.eye(3))
    assert not np.allclose(mats[-1], np.eye(3))


@pytest.mark.usefixtures("shared_data")
def test_label_view_sequences_start_from_the_labelled_image():
    from steptrack.analysis.label_views import synthetic_sequence
    from steptrack.io.images import read_image
    from steptrack.labels.readers import read_labels
    from steptrack.model.spec import BoxRule

    data = read_labels(M4S1 / "CollectedData_Pranav.csv")
    for lf in data.frames:
        if Path(lf.source).name not in ("img0010.png", "img0050.png"):
            continue
        img = read_image(lf.source)
        kps = np.stack([inst.keypoints for inst in lf.instances])
        frames, skp, sbx = synthetic_sequence(img, kps, [None], Path(lf.source).name, 15, BoxRule())
        assert len(frames) == 15 and frames[0] is img
        np.testing.assert_array_equal(skp[0], kps)
        assert np.all(np.isfinite(sbx[0]))
