"""Fine keypoints: the stride-8 keypoint branch, sub-cell decoding, flips and label spikes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from steptrack.encoding import (
    decode,
    gaussian_map,
    keypoint_gaussian_maps,
    keypoint_offset_map,
    refine_peak,
)

CROP = 224


# ------------------------------------------------------------------ decoding (NumPy only)
@pytest.mark.parametrize("sigma", [0.7, 1.4])
def test_refine_peak_is_exact_on_gaussians(sigma):
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = rng.uniform(12, 212, 2)  # crop-space point on a 28 x 28 grid of stride 8
        m = gaussian_map(p[None], 28, 8, sigma)
        iy, ix = divmod(int(np.argmax(m)), 28)
        y, x = refine_peak(m, iy, ix)
        cells = (p - 4) / 8
        assert abs(x - cells[0]) < 1e-4 and abs(y - cells[1]) < 1e-4  # float32 maps


def test_refine_peak_keeps_whole_cell_at_the_border_and_on_flat_maps():
    m = np.zeros((5, 5))
    m[0, 2] = 1.0
    assert refine_peak(m, 0, 2) == (0.0, 2.0)  # y on the border; x neighbours are zero
    assert refine_peak(np.ones((5, 5)), 2, 2) == (2.0, 2.0)


def _maps(kps, size, stride):
    return (
        keypoint_gaussian_maps(kps, size, stride, 1.4),
        keypoint_offset_map(kps, size, stride, CROP),
    )


@pytest.mark.parametrize("kp_decoder", ["offset", "vote"])
def test_decode_reads_keypoints_on_a_finer_grid_than_the_box(kp_decoder):
    rng = np.random.default_rng(1)
    box = np.array([60.0, 70.0, 160.0, 150.0])
    from steptrack.encoding import box_ltrb_map

    c = (box[:2] + box[2:]) / 2
    bgm = gaussian_map(c[None], 14, 16, 0.7)
    ltrb = box_ltrb_map(box, 14, 16, CROP)
    kps = rng.uniform(40, 180, (7, 2))
    kgm, kom = _maps(kps, 28, 8)
    d = decode(bgm, ltrb, kgm, kom, 16, CROP, kp_decoder=kp_decoder)
    np.testing.assert_allclose(d.box_xyxy, box, atol=1e-4)
    np.testing.assert_allclose(d.keypoints[:, :2], kps, atol=1e-4)
    assert np.all(d.keypoints[:, 2] > 0.7)


def test_vote_decoder_averages_out_offset_noise():
    """With the same noisy offsets, the 3 x 3 vote lands nearer the truth than one cell."""
    rng = np.random.default_rng(2)
    errs = {"offset": [], "vote": []}
    bgm = np.zeros((14, 14), np.float32)
    ltrb = np.full((4, 14, 14), 0.1, np.float32)
    for _ in range(40):
        kps = rng.uniform(40, 180, (5, 2))
        kgm, kom = _maps(kps, 28, 8)
        kom = kom + rng.normal(0, 2.0 / CROP, kom.shape).astype(np.float32)  # 2 px noise
        for mode in errs:
            d = decode(bgm, ltrb, kgm, kom, 16, CROP, kp_decoder=mode)
            errs[mode].append(np.linalg.norm(d.keypoints[:, :2] - kps, axis=1))
    e_off, e_vote = np.concatenate(errs["offset"]), np.concatenate(errs["vote"])
    assert e_vote.mean() < 0.75 * e_off.mean(), (e_vote.mean(), e_off.mean())


def test_unknown_decoder_is_refused():
    with pytest.raises(ValueError):
        decode(
            np.zeros((2, 2)),
            np.zeros((4, 2, 2)),
            np.zeros((1, 2, 2)),
            np.zeros((2, 2, 2)),
            16,
            32,
            kp_decoder="magic",
        )


# --------------------------------------------------------------- flips and label spikes
def test_flip_pairs_inferred_from_names():
    from steptrack.export.augment import flip_permutation, infer_flip_pairs

    fly = (
        "head",
        "thorax",
        "abdomen",
        "wingL",
        "wingR",
        "forelegL4",
        "forelegR4",
        "midlegL4",
        "midlegR4",
        "hindlegL4",
        "hindlegR4",
        "eyeL",
        "eyeR",
    )
    assert infer_flip_pairs(fly) == ((3, 4), (5, 6), (7, 8), (9, 10), (11, 12))
    assert infer_flip_pairs(("snout", "leftear", "rightear", "tailbase")) == ((1, 2),)
    assert infer_flip_pairs(("left_ear", "right_ear", "LeftPaw", "RightPaw", "nose", "L")) == (
        (0, 1),
        (2, 3),
    )
    # COCO style and names that only look like sides (TL is not a side pair)
    coco = ("nose", "left_eye", "right_eye", "left_hip", "right_hip", "neckTL")
    assert infer_flip_pairs(coco) == ((1, 2), (3, 4))
    assert flip_permutation(5, ((1, 2),)).tolist() == [0, 2, 1, 3, 4]


def test_label_spikes_hand_case():
    from steptrack.export.augment import label_spikes

    t = np.arange(6, dtype=float)
    kps = np.zeros((6, 2, 2))
    kps[:, :, 0] = t[:, None]  # both keypoints walk 1 px per frame
    kps[3, 1] = [3.0, 40.0]  # keypoint 1 jumps 40 px away at frame 3 and comes back
    kps[5, 0] = [60.0, 0.0]  # a jump that stays (last frame) is not a spike
    diag = np.full(6, 100.0)
    s = label_spikes(kps, diag, 0.15)
    assert s.sum() == 1 and s[3, 1]


def test_flip_augmentation_moves_labels_with_the_pixels(shared_data):
    """Mirror one real fly sample: the crop pixels under each (swapped) label must match
    the unflipped crop's pixels under the same body part, mirrored."""
    from steptrack.export.frame_cache import FrameStore
    from steptrack.export.sampler import SamplerConfig, SequenceSampler
    from steptrack.labels.readers import read_labels

    data = read_labels(shared_data / "flies" / "20190128_113421.120s.predictions.slp")
    store = FrameStore(frame_range=(0, 30))
    keep = lambda lf: lf.frame_index < 30  # noqa: E731
    base = SamplerConfig(
        mem_center_jitter=0, mem_scale_jitter=0, test_center_jitter=0, test_scale_jitter=0
    )
    plain = SequenceSampler(data, store, base, frame_filter=keep, mode="natural")
    flipped = SequenceSampler(
        data, store, dataclasses.replace(base, flip_prob=1.0), frame_filter=keep, mode="natural"
    )
    views = plain._natural_views(np.random.default_rng(5))
    fviews = flipped._augment(views, np.random.default_rng(0))
    v, fv = views[2], fviews[2]
    f, ii = v.frame, v.inst
    raw = store.get_raw(f.source, f.frame_index)
    img0, _, c0 = plain._render(raw, (0, 0, 0), v.m_img, v.box, 0, 0, np.random.default_rng(0))
    img1, _, c1 = flipped._render(raw, (0, 0, 0), fv.m_img, fv.box, 0, 0, np.random.default_rng(0))
    mirrored = np.abs(img1.astype(float) - img0[:, ::-1]).mean()
    assert mirrored < 2.0 < 5 * mirrored < np.abs(img1.astype(float) - img0).mean()
    from steptrack.trajectory import affine_points

    p0 = affine_points(c0, v.kps[ii])
    p1 = affine_points(c1, fv.kps[ii])
    perm = flipped._flip_perm
    ok = np.isfinite(p0[:, 0])
    np.testing.assert_allclose(p1[ok[perm]][:, 0], (CROP - 1 - p0[perm][ok[perm]][:, 0]), atol=1.0)
    np.testing.assert_allclose(p1[ok[perm]][:, 1], p0[perm][ok[perm]][:, 1], atol=1.0)


# ------------------------------------------------------------------ the fine branch (torch)
def test_fine_branch_keeps_the_cache_contract():
    torch = pytest.importorskip("torch")
    from steptrack.export.network import NetConfig, StepNet

    from .test_network import _batch, _energize

    torch.set_num_threads(1)
    cfg = NetConfig(
        num_keypoints=3,
        crop_size=64,
        stride=16,
        kp_stride=8,
        d_model=32,
        num_heads=4,
        num_layers=2,
        ffn_dim=64,
        tower_width=16,
        omra_map_width=8,
        gmsp_width=16,
        gmsp_upsample=2,
    )
    torch.manual_seed(0)
    net = _energize(StepNet(cfg, pretrained=False))
    with torch.no_grad():
        net.lateral[0].weight.normal_(0.0, 1.0)  # the lateral path starts at zero and the
        net.lateral[1].weight.normal_(0.0, 10.0)  # random trunk's stride-8 output is small
    net.eval()
    batch = _batch(cfg, 2, seed=3)
    with torch.no_grad():
        b, m = batch["mem_crops"].shape[:2]
        mem_feat = net.features(batch["mem_crops"].flatten(0, 1))
        mem_feat = mem_feat.reshape(b, m, *mem_feat.shape[1:])
        test_x, test_fine = net.features_multi(batch["test_crop"])
        cache = net.memory_forward(mem_feat, batch["mem_bom"], batch["mem_bgm"])
        cached = net.frame_forward(batch["test_crop"], **cache)
        full = net.forward_full_masked(
            mem_feat, batch["mem_bom"], batch["mem_bgm"], test_x, test_fine
        )
        train = net(batch["mem_crops"], batch["mem_bom"], batch["mem_bgm"], batch["test_crop"])
    assert cached["kgm"].shape == (2, 3, 8, 8) and cached["kom"].shape == (2, 6, 8, 8)
    assert cached["bgm"].shape == (2, 4, 4)
    for key in ("bgm", "kgm", "ltrb", "kom"):
        torch.testing.assert_close(cached[key], full[key], atol=1e-5, rtol=1e-5, msg=key)
        torch.testing.assert_close(cached[key], train[key], atol=1e-5, rtol=1e-5, msg=key)
    # the stride-8 features really reach the keypoint outputs
    with torch.no_grad():
        net.lateral[1].weight.zero_()
        off = net.frame_forward(batch["test_crop"], **cache)
    for key in ("kgm", "kom"):
        assert (off[key] - cached[key]).abs().max() > 1e-2 * cached[key].abs().max(), key
    torch.testing.assert_close(off["bgm"], cached["bgm"])  # the box path never sees them


def test_geometry_table_is_declared_once_and_old_configs_load():
    pytest.importorskip("torch")
    from steptrack.errors import ConfigError
    from steptrack.export.config import config_from_dict

    cfg = config_from_dict(
        {"geometry": {"crop_size": 192, "stride": 16, "kp_stride": 8, "search_area_factor": 2.5}}
    )
    assert (cfg.model.crop_size, cfg.sampler.crop_size) == (192, 192)
    assert (cfg.model.kp_stride, cfg.sampler.kp_stride, cfg.sampler.kp_size) == (8, 8, 24)
    assert cfg.sampler.search_area_factor == 2.5
    old = config_from_dict({"model": {"crop_size": 192}, "sampler": {"crop_size": 192}})
    assert old.model.crop_size == 192 and old.model.kp_stride == 16
    with pytest.raises(ConfigError, match="geometry"):
        config_from_dict({"geometry": {"crop_size": 192}, "model": {"crop_size": 224}})
    with pytest.raises(ConfigError, match="geometry"):
        config_from_dict({"geometry": {"crop": 192}})
    with pytest.raises(ConfigError, match="kp_stride"):
        config_from_dict({"geometry": {"kp_stride": 4}})


def test_geometry_probe_hand_case():
    """Square animals of side 100 px (80 + 10% per side... padded), moving 10 px a frame."""
    pytest.importorskip("torch")
    from steptrack.export.geometry_probe import probe_geometry
    from steptrack.labels.readers import Instance, LabeledFrame, PoseData

    frames = []
    for t in range(50):
        x0 = 100.0 + 10.0 * t
        kps = np.array([[x0, 100.0], [x0 + 80, 100.0], [x0 + 80, 180.0], [x0 + 4, 103.0]])
        frames.append(LabeledFrame("v.mp4", t, (Instance(kps, track="a"),)))
    g = probe_geometry(PoseData(("a", "b", "c", "d"), (), frames, True))
    assert g.box_side_px == pytest.approx(96.0)  # 80 + 2 x max(8, 8) px padding
    assert g.motion_p99_px == pytest.approx(10.0)
    assert g.nearest_kp_px == pytest.approx(5.0)
    assert g.search_area_factor == 2.0  # 1 + 3 x 10 / 96 < 2
    assert g.kp_stride == 8  # 5 px at crop 224 over 192 px is 5.8 crop px < 32
    assert g.crop_size == 288  # one 8-px cell would need 8 x 2 x 96 / 5 = 307 px: capped
    fast = [
        LabeledFrame(
            "v.mp4",
            t,
            (Instance(f.instances[0].keypoints * [4.0, 1.0] + [t * 60.0, 0], track="a"),),
        )
        for t, f in enumerate(frames)
    ]
    assert probe_geometry(PoseData(("a", "b", "c", "d"), (), fast, True)).search_area_factor > 2.0
