"""Tests of the label readers on the real samples in ../shared/data and on small written files."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from steptrack.errors import InputError
from steptrack.labels.readers import (
    Instance,
    LabeledFrame,
    PoseData,
    read_coco,
    read_dlc,
    read_labels,
    read_slp,
)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
if not DATA.exists():
    DATA = Path("/work/shared/data")
FLY_SLP = DATA / "flies" / "20190128_113421.120s.predictions.slp"
OPENFIELD = DATA / "openfield"
OF_CSV = OPENFIELD / "labeled-data" / "m4s1" / "CollectedData_Pranav.csv"
OF_H5 = OPENFIELD / "labeled-data" / "m4s1" / "CollectedData_Pranav.h5"

needs_data = pytest.mark.usefixtures("shared_data")  # missing data fails, never skips


@pytest.fixture(scope="module")
def flies() -> PoseData:
    pytest.importorskip("sleap_io")
    return read_slp(FLY_SLP)


@needs_data
def test_fly_slp_structure(flies: PoseData) -> None:
    assert len(flies.frames) == 3000
    assert flies.is_video
    assert len(flies.keypoint_names) == 13
    assert flies.keypoint_names[:3] == ("head", "thorax", "abdomen")
    assert set(flies.tracks) == {"track_0", "track_1"}
    video = str((FLY_SLP.parent / "20190128_113421.120s.mp4").resolve())
    assert all(f.source == video for f in flies.frames)
    assert [f.frame_index for f in flies.frames] == list(range(3000))
    k = len(flies.keypoint_names)
    assert all(0 <= a < k and 0 <= b < k for a, b in flies.skeleton) and flies.skeleton
    inst = flies.frames[0].instances[0]
    assert isinstance(inst, Instance) and inst.keypoints.shape == (13, 2)
    assert inst.keypoints.dtype == np.float64 and inst.box_xyxy is None
    n_nan = sum(
        int(np.isnan(i.keypoints).any(axis=1).sum()) for f in flies.frames for i in f.instances
    )
    assert 0 < n_nan < 0.1 * 6000 * 13  # about 2% of points missing


@needs_data
def test_fly_slp_coordinates_match_raw_h5(flies: PoseData) -> None:
    h5py = pytest.importorskip("h5py")
    with h5py.File(FLY_SLP, "r") as f:
        frames = f["frames"][:]
        insts = f["instances"][:]
        pts = f["pred_points"][:]
        tracks = [json.loads(t)[1] for t in f["tracks_json"][:]]  # [spawned_on, name]
    checked = 0
    for fid in (0, 1234, 2999):
        row = frames[frames["frame_idx"] == fid][0]
        ours = {i.track: i.keypoints for i in flies.frames[fid].instances}
        for inst in insts[row["instance_id_start"] : row["instance_id_end"]]:
            p = pts[inst["point_id_start"] : inst["point_id_end"]]
            xy = np.stack([p["x"], p["y"]], axis=1)
            xy[~p["visible"]] = np.nan
            np.testing.assert_allclose(ours[tracks[inst["track"]]], xy, equal_nan=True)
            checked += 1
    assert checked == 6
    assert np.allclose(flies.frames[0].instances[0].keypoints[0], [756.8067627, 240.48591614])


@needs_data
def test_openfield_csv_h5_identical() -> None:
    a = read_dlc(OF_CSV)
    pytest.importorskip("tables")
    b = read_dlc(OF_H5)
    for d in (a, b):
        assert d.keypoint_names == ("snout", "leftear", "rightear", "tailbase")
        assert len(d.frames) == 116 and not d.is_video
        assert d.skeleton == ()
    ka = np.stack([f.instances[0].keypoints for f in a.frames])
    kb = np.stack([f.instances[0].keypoints for f in b.frames])
    assert ka.shape == (116, 4, 2)
    np.testing.assert_array_equal(np.isnan(ka), np.isnan(kb))
    np.testing.assert_allclose(ka, kb, equal_nan=True)
    np.testing.assert_allclose(ka[0, 0], [21.521, 265.428])
    assert [f.source for f in a.frames] == [f.source for f in b.frames]
    first = OPENFIELD / "labeled-data" / "m4s1" / "img0000.png"
    assert a.frames[0].source == str(first.resolve())
    assert all(os.path.exists(f.source) for f in a.frames)
    assert all(f.instances[0].track is None for f in a.frames)


@needs_data
def test_openfield_folder_and_dispatch() -> None:
    for p in (OPENFIELD, OF_CSV.parent, OF_CSV):
        d = read_labels(p)
        assert len(d.frames) == 116
        np.testing.assert_allclose(d.frames[0].instances[0].keypoints[0], [21.521, 265.428])


COCO_SAMPLES = {
    "ap10k/test_ap10k.json": (17, False),
    "crowdpose/test_crowdpose.json": (14, False),
    "animalpose/test_animalpose.json": (20, False),
    "macaque/test_macaque.json": (17, False),
    "posetrack18/annotations/test_posetrack18_val.json": (17, True),
    "posetrack18/annotations/val/003418_mpii_test.json": (17, True),
    "posetrack18/annotations/val/009473_mpii_test.json": (17, True),
    "posetrack18/annotations/val/012834_mpii_test.json": (17, True),
}


@needs_data
@pytest.mark.parametrize("rel", sorted(COCO_SAMPLES))
def test_coco_samples(rel: str) -> None:
    k, video = COCO_SAMPLES[rel]
    d = read_labels(DATA / "formats" / rel)
    assert len(d.keypoint_names) == k and d.is_video == video
    assert all(0 <= a < k and 0 <= b < k for a, b in d.skeleton)
    insts = [i for f in d.frames for i in f.instances]
    assert insts
    for f in d.frames:
        assert isinstance(f, LabeledFrame)
        assert os.path.isabs(f.source) and os.path.exists(f.source), f.source
    for i in insts:
        assert i.keypoints.shape == (k, 2)
        assert i.box_xyxy is not None and np.all(i.box_xyxy[2:] > i.box_xyxy[:2])
        assert (i.track is not None) == video


@needs_data
def test_coco_visibility_and_skeleton() -> None:
    d = read_coco(DATA / "formats" / "ap10k" / "test_ap10k.json")
    f = next(f for f in d.frames if f.source.endswith("000000037516.jpg"))
    kp = f.instances[0].keypoints
    np.testing.assert_allclose(kp[0], [134, 415])
    assert np.all(np.isnan(kp[1]))  # v == 0
    np.testing.assert_allclose(f.instances[0].box_xyxy, [66, 192, 66 + 1092, 192 + 512])
    assert d.skeleton[0] == (0, 1)  # 1-based [1, 2] -> 0-based


@needs_data
def test_posetrack_frames_and_tracks() -> None:
    d = read_coco(
        DATA / "formats" / "posetrack18" / "annotations" / "val" / "012834_mpii_test.json"
    )
    assert len(d.frames) == 1 and d.frames[0].frame_index == 0
    assert "images/val/012834_mpii_test/000000.jpg" in d.frames[0].source
    tracks = [i.track for i in d.frames[0].instances]
    assert len(tracks) == 11 and len(set(tracks)) == 11


def test_coco_image_root(tmp_path: Path) -> None:
    (tmp_path / "imgs").mkdir()
    (tmp_path / "imgs" / "a.jpg").write_bytes(b"x")
    ann = tmp_path / "ann"
    ann.mkdir()
    coco = {
        "images": [{"id": 1, "file_name": "a.jpg"}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "bbox": [1, 2, 3, 4],
                "keypoints": [5, 6, 2, 0, 0, 0],
            }
        ],
        "categories": [{"id": 1, "name": "x", "keypoints": ["a", "b"], "skeleton": [[1, 2]]}],
    }
    (ann / "k.json").write_text(json.dumps(coco))
    d = read_coco(ann / "k.json", image_root=tmp_path / "imgs")
    assert d.frames[0].source == str((tmp_path / "imgs" / "a.jpg").resolve())
    assert d.skeleton == ((0, 1),)
    np.testing.assert_allclose(d.frames[0].instances[0].box_xyxy, [1, 2, 4, 6])


def _write_ma_csv(root: Path) -> Path:
    folder = root / "labeled-data" / "vid1"
    folder.mkdir(parents=True)
    for n in ("img001.png", "img002.png"):
        (folder / n).write_bytes(b"x")
    inds = ["mus1"] * 4 + ["mus2"] * 4 + ["single"] * 2
    bps = ["nose", "nose", "tail", "tail"] * 2 + ["corner", "corner"]
    rows = [
        ["scorer"] + ["me"] * 10,
        ["individuals"] + inds,
        ["bodyparts"] + bps,
        ["coords"] + ["x", "y"] * 5,
        ["labeled-data/vid1/img001.png", "1", "2", "3", "4", "5", "6", "", "", "9", "10"],
        ["labeled-data/vid1/img002.png", "11", "12", "13", "14", "", "", "", "", "", ""],
    ]
    path = folder / "CollectedData_me.csv"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    (root / "config.yaml").write_text(
        "Task: t\nmultianimalproject: true\nskeleton:\n- - nose\n  - tail\n- - tail\n  - nowhere\n"
        "skeleton_color: black\n"
    )
    return path


def test_multi_animal_dlc_csv(tmp_path: Path) -> None:
    path = _write_ma_csv(tmp_path)
    d = read_dlc(path)
    assert d.keypoint_names == ("nose", "tail", "corner")
    assert d.skeleton == ((0, 1),)
    assert len(d.frames) == 2
    f0 = d.frames[0]
    assert f0.source == str((path.parent / "img001.png").resolve())
    by = {i.track: i.keypoints for i in f0.instances}
    assert set(by) == {"mus1", "mus2", "single"}
    np.testing.assert_allclose(by["mus1"], [[1, 2], [3, 4], [np.nan, np.nan]])
    np.testing.assert_allclose(by["mus2"], [[5, 6], [np.nan, np.nan], [np.nan, np.nan]])
    np.testing.assert_allclose(by["single"], [[np.nan, np.nan], [np.nan, np.nan], [9, 10]])
    # frame 2: only mus1 is labelled -> the empty individuals are dropped
    assert [i.track for i in d.frames[1].instances] == ["mus1"]
    assert len(read_dlc(tmp_path).frames) == 2  # the project folder


def test_three_level_index_csv(tmp_path: Path) -> None:
    folder = tmp_path / "labeled-data" / "v"
    folder.mkdir(parents=True)
    (folder / "a.png").write_bytes(b"x")
    rows = [
        ["scorer", "", "", "me", "me"],
        ["bodyparts", "", "", "nose", "nose"],
        ["coords", "", "", "x", "y"],
        ["labeled-data", "v", "a.png", "1.5", "2.5"],
    ]
    (folder / "CollectedData_me.csv").write_text("\n".join(",".join(r) for r in rows))
    d = read_dlc(folder)
    assert d.frames[0].source == str((folder / "a.png").resolve())
    np.testing.assert_allclose(d.frames[0].instances[0].keypoints, [[1.5, 2.5]])


def test_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        read_labels(tmp_path / "missing.slp")
    bad = tmp_path / "CollectedData_x.csv"
    bad.write_text("this,is\nnot,dlc\n")
    with pytest.raises(InputError, match=str(bad.name)):
        read_dlc(bad)
    bad_num = tmp_path / "n" / "CollectedData_x.csv"
    bad_num.parent.mkdir()
    bad_num.write_text("scorer,me,me\nbodyparts,a,a\ncoords,x,y\nimg.png,abc,1\n")
    with pytest.raises(InputError, match="bad number"):
        read_dlc(bad_num)
    js = tmp_path / "broken.json"
    js.write_text("{not json")
    with pytest.raises(InputError, match="broken.json"):
        read_coco(js)
    (tmp_path / "list.json").write_text("[]")
    with pytest.raises(InputError, match="not a COCO"):
        read_labels(tmp_path / "list.json")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(InputError, match="unknown label format"):
        read_labels(tmp_path / "x.txt")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no DeepLabCut"):
        read_dlc(empty)
