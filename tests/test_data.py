"""Tests of the STEP training-sample generator (frame cache, natural and synthetic samples)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
from steptrack.encoding import decode
from steptrack.errors import ConfigError, InputError
from steptrack.export.frame_cache import FrameStore
from steptrack.export.sampler import SamplerConfig, SequenceSampler
from steptrack.export.synthetic import write_synthetic_sequences
from steptrack.geometry import box_from_keypoints, search_crop, xyxy_center_size, xyxy_to_xywh
from steptrack.labels.readers import Instance, LabeledFrame, PoseData, read_dlc

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
if not DATA.exists():
    DATA = Path("/work/shared/data")
FLY_SLP = DATA / "flies" / "20190128_113421.120s.predictions.slp"
FLY_MP4 = DATA / "flies" / "20190128_113421.120s.mp4"
OPENFIELD = DATA / "openfield"
N_FLY = 60  # decoded fly frames (keeps the cache small and the test fast)

needs_data = pytest.mark.usefixtures("shared_data")  # missing data fails, never skips

M, S = 2, 224
H = S // 16
G = 2 * H


def expected_shapes(k: int) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    f32, u8 = np.dtype(np.float32), np.dtype(np.uint8)
    return {
        "mem_crops": ((M, S, S, 3), u8),
        "mem_box": ((M, 4), f32),
        "mem_bom": ((M, 4, H, H), f32),
        "mem_bgm": ((M, H, H), f32),
        "mem_kgmsp": ((M, k, G, G), f32),
        "test_crop": ((S, S, 3), u8),
        "test_box": ((4,), f32),
        "test_bom": ((4, H, H), f32),
        "test_bgm": ((H, H), f32),
        "test_kgm": ((k, H, H), f32),
        "test_kom": ((2 * k, H, H), f32),
        "test_kps": ((k, 2), f32),
        "test_vis": ((k,), np.dtype(bool)),
        "test_kgmsp": ((k, G, G), f32),
    }


def check_sample(x: dict, k: int) -> None:
    exp = expected_shapes(k)
    assert set(x) == set(exp)
    for key, (shape, dtype) in exp.items():
        assert x[key].shape == shape, key
        assert x[key].dtype == dtype, key
    vis = x["test_vis"]
    assert np.all(np.isfinite(x["test_kps"][vis])) and np.all(np.isnan(x["test_kps"][~vis]))
    d = decode(x["test_bgm"], x["test_bom"], x["test_kgm"], x["test_kom"], 16, S)
    np.testing.assert_allclose(d.box_xyxy, x["test_box"], atol=0.5)
    np.testing.assert_allclose(d.keypoints[vis, :2], x["test_kps"][vis], atol=0.5)
    for m in range(M):  # memory box maps decode too
        b = decode(x["mem_bgm"][m], x["mem_bom"][m], x["test_kgm"], x["test_kom"], 16, S)
        np.testing.assert_allclose(b.box_xyxy, x["mem_box"][m], atol=0.5)


def assert_same(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def fly_setup(tmp_path_factory):
    pytest.importorskip("sleap_io")
    from steptrack.labels.readers import read_slp

    data = read_slp(FLY_SLP)
    cache = tmp_path_factory.mktemp("frames")
    store = FrameStore(cache, frame_range=(0, N_FLY))
    return data, store, cache


def fly_filter(f: LabeledFrame) -> bool:
    return f.frame_index < N_FLY


@needs_data
def test_frame_store_video_cache(fly_setup) -> None:
    data, store, cache = fly_setup
    frame = store.get(str(FLY_MP4), 10)
    cap = cv2.VideoCapture(str(FLY_MP4))
    for _ in range(11):
        ok, ref = cap.read()
    cap.release()
    assert ok and frame.shape == ref.shape == (1024, 1024, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, ref)
    npys = list(Path(cache).glob("*.npy"))
    assert len(npys) == 1
    assert np.load(npys[0], mmap_mode="r").shape == (N_FLY, 1024, 1024)  # grayscale: 1 channel
    again = FrameStore(cache, frame_range=(0, N_FLY))  # reuses the cache, no new file
    np.testing.assert_array_equal(again.get(str(FLY_MP4), 10), ref)
    assert len(list(Path(cache).glob("*.npy"))) == 1
    with pytest.raises(InputError, match="outside"):
        store.get(str(FLY_MP4), N_FLY + 5)
    clone = pickle.loads(pickle.dumps(store))  # caches are not pickled
    assert len(pickle.dumps(store)) < 10_000
    np.testing.assert_array_equal(clone.get(str(FLY_MP4), 10), ref)


@needs_data
def test_natural_fly_samples(fly_setup) -> None:
    data, store, _ = fly_setup
    cfg = SamplerConfig()
    sampler = SequenceSampler(data, store, cfg, frame_filter=fly_filter)
    assert sampler.mode == "natural" and len(sampler) == 2 * N_FLY
    rng = np.random.default_rng(1)
    for _ in range(10):
        check_sample(sampler.sample(rng), 13)
    # the chosen frames: same track, within the gaps, recent memory distinct from the test
    for _ in range(50):
        views = sampler._natural_views(rng)
        v0, v1, vt = views
        assert v0.frame.tracks[v0.inst] == v1.frame.tracks[v1.inst] == vt.frame.tracks[vt.inst]
        assert abs(v0.frame.frame_index - vt.frame.frame_index) <= cfg.max_gap
        assert 0 < abs(v1.frame.frame_index - vt.frame.frame_index) <= cfg.recent_gap
        assert all(v.frame.frame_index < N_FLY for v in views)


@needs_data
def test_natural_deterministic_and_batch(fly_setup) -> None:
    data, store, _ = fly_setup
    a = SequenceSampler(data, store, frame_filter=fly_filter)
    b = SequenceSampler(data, store, frame_filter=fly_filter)
    assert_same(a.sample(np.random.default_rng(7)), b.sample(np.random.default_rng(7)))
    batch = a.sample_batch(np.random.default_rng(3), 3)
    assert batch["mem_crops"].shape == (3, M, S, S, 3)
    assert batch["test_kom"].shape == (3, 26, H, H)


@needs_data
def test_synthetic_openfield(tmp_path: Path) -> None:
    data = read_dlc(OPENFIELD)
    store = FrameStore(tmp_path)
    with pytest.raises(ConfigError):
        SequenceSampler(data, store, mode="natural")
    sampler = SequenceSampler(data, store, frame_filter=lambda f: f.source.endswith("0.png"))
    assert sampler.mode == "synthetic" and len(sampler) == 12
    rng = np.random.default_rng(0)
    for _ in range(10):
        x = sampler.sample(rng)
        check_sample(x, 4)
        assert x["test_vis"].sum() >= 2
    s2 = SequenceSampler(data, store, frame_filter=lambda f: f.source.endswith("0.png"))
    assert_same(s2.sample(np.random.default_rng(5)), sampler.sample(np.random.default_rng(5)))


def dot_data(tmp_path: Path) -> tuple[PoseData, np.ndarray]:
    """An image with white dots exactly at four keypoints (plus a second animal)."""
    img = np.full((240, 320, 3), 40, np.uint8)
    kps = np.array([[100.0, 90.0], [160.0, 100.0], [130.0, 150.0], [90.0, 140.0]])
    other = np.array([[260.0, 60.0], [290.0, 70.0], [275.0, 100.0], [np.nan, np.nan]])
    for p in np.concatenate([kps, other[:3]]):
        cv2.circle(img, (int(p[0]), int(p[1])), 5, (255, 255, 255), -1)
    path = tmp_path / "dots.png"
    cv2.imwrite(str(path), img)
    frame = LabeledFrame(str(path), 0, (Instance(kps), Instance(other)))
    return PoseData(("a", "b", "c", "d"), ((0, 1),), [frame], is_video=False), kps


def test_synthetic_warp_matches_image_content(tmp_path: Path) -> None:
    data, _ = dot_data(tmp_path)
    cfg = SamplerConfig(min_visible=4)  # only the first animal is a target
    sampler = SequenceSampler(data, FrameStore(tmp_path / "c"), cfg)
    assert sampler.mode == "synthetic"
    rng = np.random.default_rng(0)
    n_checked = 0
    for _ in range(20):
        x = sampler.sample(rng)
        check_sample(x, 4)
        crop = x["test_crop"]
        for p in x["test_kps"][x["test_vis"]]:
            xi, yi = int(round(p[0])), int(round(p[1]))
            assert crop[yi, xi].min() > 200, (p, crop[yi, xi])
            n_checked += 1
        # memory crops: each keypoint map peaks on a dot (a G-cell is 8 px)
        for m in range(M):
            for j in range(4):
                g = x["mem_kgmsp"][m, j]
                iy, ix = np.unravel_index(np.argmax(g), g.shape)
                if g[iy, ix] < 0.5:
                    continue
                cx, cy = 4 + 8 * ix, 4 + 8 * iy
                patch = x["mem_crops"][m, max(cy - 6, 0) : cy + 7, max(cx - 6, 0) : cx + 7]
                assert patch.max() > 200
    assert n_checked > 40


def test_gmsp_covers_all_instances(tmp_path: Path) -> None:
    data, kps = dot_data(tmp_path)
    cfg = SamplerConfig(
        min_visible=4,
        test_center_jitter=0.0,
        test_scale_jitter=0.0,
        synth_max_translation=0.0,
        synth_max_rotation_deg=0.0,
        synth_scale_range=(1.0, 1.0),
        search_area_factor=5.0,
    )
    x = SequenceSampler(data, FrameStore(tmp_path / "c"), cfg).sample(np.random.default_rng(0))
    # no motion, no jitter: the crop is the plain search crop of the keypoint box
    crop = search_crop(*xyxy_center_size(box_from_keypoints(kps)), 5.0, S)
    np.testing.assert_allclose(x["test_kps"], crop.to_crop(kps), atol=1e-4)
    # the second animal's keypoint 0 is inside this wide crop: in gmsp, not in kgm
    p = crop.to_crop(data.frames[0].instances[1].keypoints[0])
    assert 0 <= p.min() and p.max() < S
    g = np.clip(np.round((p - 4) / 8).astype(int), 0, G - 1)
    h = np.clip(np.round((p - 8) / 16).astype(int), 0, H - 1)
    assert x["test_kgmsp"][0, g[1], g[0]] > 0.5
    assert x["test_kgm"][0, h[1], h[0]] < 1e-3
    q = np.round((x["test_kps"][0] - 4) / 8).astype(int)
    assert x["test_kgmsp"][0, q[1], q[0]] > 0.5


def test_write_synthetic_sequences_roundtrip(tmp_path: Path) -> None:
    data, kps = dot_data(tmp_path)
    cfg = SamplerConfig(min_visible=4)
    store = FrameStore(tmp_path / "c")
    seqs = write_synthetic_sequences(data, store, tmp_path / "out", n_frames=5, seed=3, cfg=cfg)
    assert [s.name for s in seqs] == ["seq000"]
    seq = seqs[0]
    d = read_dlc(seq)
    assert d.keypoint_names == data.keypoint_names and len(d.frames) == 5
    assert [Path(f.source).name for f in d.frames] == [f"img{t:04d}.png" for t in range(5)]
    moved = 0
    for f in d.frames:
        img = cv2.imread(f.source)
        assert img.shape == (240, 320, 3)
        assert len(f.instances) == 1  # min_visible: only the first animal
        k = f.instances[0].keypoints
        for p in k[np.all(np.isfinite(k), axis=1)]:
            assert img[int(round(p[1])), int(round(p[0]))].min() > 200
        moved += float(np.nanmax(np.abs(k - kps)))
    assert moved > 1.0  # it does move
    box = json.loads((seq / "box.json").read_text())["box"]
    np.testing.assert_allclose(
        box, xyxy_to_xywh(box_from_keypoints(d.frames[0].instances[0].keypoints)), atol=1e-6
    )
    # deterministic given the seed
    again = write_synthetic_sequences(data, store, tmp_path / "out2", n_frames=5, seed=3, cfg=cfg)
    csv_a = (seq / "CollectedData_synthetic.csv").read_text()
    assert (again[0] / "CollectedData_synthetic.csv").read_text() == csv_a
    np.testing.assert_array_equal(
        cv2.imread(str(seq / "img0003.png")), cv2.imread(str(again[0] / "img0003.png"))
    )
    other = write_synthetic_sequences(data, store, tmp_path / "out3", n_frames=5, seed=4, cfg=cfg)
    assert (other[0] / "CollectedData_synthetic.csv").read_text() != csv_a


def test_write_synthetic_multi_animal(tmp_path: Path) -> None:
    data, _ = dot_data(tmp_path)
    seqs = write_synthetic_sequences(data, FrameStore(tmp_path / "c"), tmp_path / "o", n_frames=3)
    d = read_dlc(seqs[0])
    assert len(d.frames) == 3
    assert {i.track for i in d.frames[0].instances} == {"animal0", "animal1"}


@needs_data
def test_write_synthetic_openfield(tmp_path: Path) -> None:
    data = read_dlc(OPENFIELD)
    data = PoseData(data.keypoint_names, data.skeleton, data.frames[:2], data.is_video)
    seqs = write_synthetic_sequences(data, FrameStore(tmp_path / "c"), tmp_path / "o", n_frames=3)
    assert len(seqs) == 2
    for s in seqs:
        d = read_dlc(s)
        assert len(d.frames) == 3 and d.keypoint_names == data.keypoint_names
        assert cv2.imread(d.frames[0].source).shape == (480, 640, 3)


def test_frame_cache_keeps_ranges_of_a_dotted_video_name_apart(tmp_path):
    """A video named like the fly recording (a dot in its stem) cached for two frame ranges
    gets two cache files, and each range serves its own frames."""
    import cv2

    video = tmp_path / "20190128_113421.120s.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for i in range(12):
        w.write(np.full((24, 32, 3), 20 * i, np.uint8))
    w.release()
    cache = tmp_path / "cache"
    late = FrameStore(cache_dir=cache, frame_range=(8, 12)).get(str(video), 9)
    early = FrameStore(cache_dir=cache, frame_range=(0, 4)).get(str(video), 2)
    assert abs(float(late.mean()) - 180) < 6 and abs(float(early.mean()) - 40) < 6
    assert len(list(cache.glob("*.npy"))) == 2


# ------------------------------------------------------- evaluation sequences (frame 0)
M4S1_CSV = OPENFIELD / "labeled-data" / "m4s1" / "CollectedData_Pranav.csv"


@needs_data
def test_evaluation_sequences_keep_every_labelled_keypoint_on_frame_0() -> None:
    """Frame 0 of every openfield evaluation sequence (the report's n_frames=15, seed=0)
    shows all the mouse's labelled keypoints, so its first-frame box is the one a user
    would draw, not a 16 x 16 box around the one keypoint left in the image."""
    from steptrack.export.synthetic import sequence_affines
    from steptrack.io.images import read_image
    from steptrack.labels.readers import read_labels
    from steptrack.trajectory import affine_points, points_inside

    data = read_labels(M4S1_CSV)
    assert len(data.frames) == 116
    cfg = SamplerConfig()
    moved = 0
    for i, lf in enumerate(data.frames):
        kps = np.stack([inst.keypoints for inst in lf.instances])
        shape = read_image(lf.source).shape
        labelled = np.all(np.isfinite(kps), axis=-1)
        assert np.array_equal(points_inside(kps, shape), labelled), lf.source
        mats = sequence_affines(kps, shape, 15, 0, i, cfg)
        assert mats.shape == (15, 3, 3)
        assert np.all(points_inside(affine_points(mats[0], kps), shape)[labelled]), lf.source
        np.testing.assert_array_equal(mats, sequence_affines(kps, shape, 15, 0, i, cfg))
        moved += not np.allclose(mats[0], np.eye(3))
    assert moved == 116  # a moved frame 0 was found for each (no identity fallback needed)


@needs_data
def test_held_out_openfield_sequences_start_from_the_whole_mouse(tmp_path: Path) -> None:
    """The report's held-out sequences (every 10th image; img0010 and img0050 used to start
    from a 16 x 16 box): frame 0 keeps every labelled keypoint and box.json is their box."""
    from steptrack.labels.readers import read_labels

    data = read_labels(M4S1_CSV)
    val = [lf for i, lf in enumerate(data.frames) if i % 10 == 0]
    sub = PoseData(data.keypoint_names, data.skeleton, val, data.is_video)
    seqs = write_synthetic_sequences(
        sub, FrameStore(tmp_path / "c"), tmp_path / "o", n_frames=15, seed=0
    )
    assert len(seqs) == len(val) == 12
    for seq, lf in zip(seqs, val):
        meta = json.loads((seq / "box.json").read_text())
        assert meta["source"] == lf.source
        k0 = read_dlc(seq).frames[0].instances[0].keypoints
        np.testing.assert_array_equal(np.isfinite(k0), np.isfinite(lf.instances[0].keypoints))
        np.testing.assert_allclose(meta["box"], xyxy_to_xywh(box_from_keypoints(k0)), atol=1e-6)
        assert min(meta["box"][2:]) > 16, (lf.source, meta["box"])
