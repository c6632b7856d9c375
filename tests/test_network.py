"""StepNet on a tiny config: the cache contract, the mask, gradients, the joint option."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from steptrack.encoding import (
    box_ltrb_map,
    gaussian_map,
    keypoint_gaussian_maps,
    keypoint_offset_map,
)
from steptrack.export.losses import LossWeights, step_loss
from steptrack.export.network import NetConfig, StepNet

K = 3
CFG = NetConfig(
    num_keypoints=K,
    crop_size=64,
    stride=16,
    d_model=32,
    num_heads=4,
    num_layers=2,
    num_decoder_layers=1,
    ffn_dim=64,
    tower_width=16,
    omra_map_width=8,
    gmsp_width=16,
    gmsp_upsample=2,
    num_memory=2,
)
HEAD_KEYS = ("bgm", "kgm", "ltrb", "kom")
SIGMA = 0.9


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """Tiny tensors: one torch thread is faster on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _net(cfg: NetConfig = CFG, seed: int = 0) -> StepNet:
    torch.manual_seed(seed)
    return StepNet(cfg, pretrained=False)


def _energize(net: StepNet) -> StepNet:
    """Variance-preserving head weights, so every output varies at O(0.1..1) and a 1e-5
    parity check means something (the default init leaves e.g. the offsets near 1e-5)."""
    heads = (net.gmsp, net.box_loc, net.kp_loc, net.box_reg, net.omra_t1, net.omra_t2, net.omra_out)
    with torch.no_grad():
        for mod in heads:
            for m in mod.modules():
                if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
                    torch.nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
    return net


def _maps(rng, cfg: NetConfig):
    """One crop-space target: box/keypoint maps made with the encoding functions."""
    s, st, h = cfg.crop_size, cfg.stride, cfg.feature_size
    c = rng.uniform(0.35 * s, 0.65 * s, 2)
    wh = rng.uniform(0.3 * s, 0.5 * s, 2)
    box = np.concatenate([c - wh / 2, c + wh / 2])
    kps = c + (rng.uniform(-0.5, 0.5, (cfg.num_keypoints, 2)) * wh)
    return {
        "box": box,
        "kps": kps,
        "bom": box_ltrb_map(box, h, st, s),
        "bgm": gaussian_map(c[None], h, st, SIGMA),
        "kgm": keypoint_gaussian_maps(kps, cfg.kp_size, cfg.kp_stride, SIGMA),  # keypoint grid
        "kom": keypoint_offset_map(kps, cfg.kp_size, cfg.kp_stride, s),
        "kgmsp": keypoint_gaussian_maps(
            kps, h * cfg.gmsp_upsample, st // cfg.gmsp_upsample, SIGMA * cfg.gmsp_upsample
        ),
    }


def _batch(cfg: NetConfig, b: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """A sampler-shaped batch (keys of export/sampler.py's sample + step_loss)."""
    rng = np.random.default_rng(seed)
    s, m = cfg.crop_size, cfg.num_memory
    mem = [[_maps(rng, cfg) for _ in range(m)] for _ in range(b)]
    test = [_maps(rng, cfg) for _ in range(b)]
    vis = np.ones((b, cfg.num_keypoints), bool)
    vis[0, -1] = False
    out = {
        "mem_crops": rng.integers(0, 256, (b, m, s, s, 3), dtype=np.uint8),
        "mem_bom": np.stack([[x["bom"] for x in r] for r in mem]),
        "mem_bgm": np.stack([[x["bgm"] for x in r] for r in mem]),
        "mem_kgmsp": np.stack([[x["kgmsp"] for x in r] for r in mem]),
        "test_crop": rng.integers(0, 256, (b, s, s, 3), dtype=np.uint8),
        "test_bgm": np.stack([t["bgm"] for t in test]),
        "test_bom": np.stack([t["bom"] for t in test]),
        "test_kgm": np.stack([t["kgm"] for t in test]),
        "test_kom": np.stack([t["kom"] for t in test]),
        "test_vis": vis,
    }
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in out.items()}


@pytest.fixture(scope="module")
def net() -> StepNet:
    return _energize(_net()).eval()


def _cached_and_reference(net: StepNet, batch):
    with torch.no_grad():
        b, m = batch["mem_crops"].shape[:2]
        mem_feat = net.features(batch["mem_crops"].flatten(0, 1))
        mem_feat = mem_feat.reshape(b, m, *mem_feat.shape[1:])
        test_x = net.features(batch["test_crop"])
        cache = net.memory_forward(mem_feat, batch["mem_bom"], batch["mem_bgm"])
        cached = net.frame_forward(batch["test_crop"], **cache)
        full = net.forward_full_masked(mem_feat, batch["mem_bom"], batch["mem_bgm"], test_x)
        train = net(batch["mem_crops"], batch["mem_bom"], batch["mem_bgm"], batch["test_crop"])
    return cache, cached, full, train, test_x


@pytest.mark.parametrize("b", [1, 2])
def test_cache_contract_cached_equals_full_masked_and_forward(net, b):
    batch = _batch(CFG, b, seed=b)
    cache, cached, full, train, test_x = _cached_and_reference(net, batch)
    h = CFG.feature_size
    tm = CFG.num_memory * h * h
    assert cache["mem_k"].shape == (b, CFG.num_layers, tm, CFG.d_model)
    assert cache["mem_v"].shape == (b, CFG.num_layers, tm, CFG.d_model)
    assert cache["weights"].shape == (b, 3 + K, CFG.d_model)
    assert cached["bgm"].shape == (b, h, h)
    assert cached["kgm"].shape == (b, K, h, h)
    assert cached["ltrb"].shape == (b, 4, h, h)
    assert cached["kom"].shape == (b, 2 * K, h, h)
    torch.testing.assert_close(cached["feat"], test_x, atol=1e-5, rtol=1e-5)
    for key in HEAD_KEYS:
        torch.testing.assert_close(cached[key], full[key], atol=1e-5, rtol=1e-5, msg=key)
        torch.testing.assert_close(cached[key], train[key], atol=1e-5, rtol=1e-5, msg=key)
        assert cached[key].std() > 1e-2, key  # outputs vary: the check is not vacuous


def test_cache_rows_are_independent(net):
    """Batching targets does not mix them: row i of a batch of 2 equals a batch of 1."""
    batch = _batch(CFG, 2, seed=5)
    _, cached2, _, _, _ = _cached_and_reference(net, batch)
    one = {k: v[1:2] for k, v in batch.items()}
    _, cached1, _, _, _ = _cached_and_reference(net, one)
    for key in HEAD_KEYS:
        torch.testing.assert_close(cached2[key][1:2], cached1[key], atol=1e-5, rtol=1e-5)


def test_outputs_depend_on_the_cache(net):
    """A parity check is only meaningful if the heads react to the memory: swapping the two
    targets' caches changes the outputs."""
    batch = _batch(CFG, 2, seed=4)
    cache, cached, _, _, _ = _cached_and_reference(net, batch)
    swapped = {k: v.flip(0) for k, v in cache.items()}
    with torch.no_grad():
        other = net.frame_forward(batch["test_crop"], **swapped)
    diffs = [float((other[k] - cached[k]).abs().max()) for k in HEAD_KEYS]
    assert min(diffs) > 1e-3, diffs


def test_block_mask_matters(net):
    """Without the mask (joint semantics, same weights) the outputs differ from the cached path."""
    joint = _net(dataclasses.replace(CFG, encoder="joint"))
    joint.load_state_dict(net.state_dict())
    joint.eval()
    batch = _batch(CFG, 2, seed=3)
    _, cached, full, _, test_x = _cached_and_reference(net, batch)
    mask = net.block_mask(4, 3)
    assert torch.isinf(mask[:4, 4:]).all() and (mask[:, :4] == 0).all() and (mask[4:] == 0).all()
    with torch.no_grad():
        b, m = batch["mem_crops"].shape[:2]
        mem_feat = net.features(batch["mem_crops"].flatten(0, 1)).reshape(b, m, -1, 4, 4)
        unmasked = joint.forward_full_masked(mem_feat, batch["mem_bom"], batch["mem_bgm"], test_x)
    diffs = [float((unmasked[k] - cached[k]).abs().max()) for k in HEAD_KEYS]
    assert max(diffs) > 1e-3, diffs


def _grad_check(net: StepNet, batch) -> dict[str, float]:
    net.train()
    net.zero_grad()
    out = net(batch["mem_crops"], batch["mem_bom"], batch["mem_bgm"], batch["test_crop"])
    parts = step_loss(out, batch, CFG.crop_size / CFG.stride, LossWeights())
    for k, v in parts.items():
        assert torch.isfinite(v), k
        if k != "loss":
            assert float(v.detach()) > 0, k  # non-degenerate targets
    parts["loss"].backward()
    return {
        n: (0.0 if p.grad is None else float(p.grad.abs().max()))
        for n, p in net.named_parameters()
        if p.requires_grad
    }


@pytest.mark.parametrize("encoder", ["masked", "joint"])
def test_every_trainable_parameter_gets_gradient(encoder):
    # the last backbone stage trains too, so gradients must reach through the trunk
    cfg = dataclasses.replace(CFG, encoder=encoder, backbone_train_from=11)
    net = _net(cfg, seed=1)
    grads = _grad_check(net, _batch(cfg, 2, seed=7))
    assert any(n.startswith("backbone.") for n in grads)
    dead = [n for n, g in grads.items() if g <= 1e-9]
    assert not dead, dead  # no exceptions: the architecture has no dead parameters
    assert len(grads) > 100
    # frozen parts stay frozen
    for n, p in net.named_parameters():
        if n.startswith("backbone.stem"):
            assert not p.requires_grad and p.grad is None


def test_joint_encoder_memory_frame_path_equals_forward():
    cfg = dataclasses.replace(CFG, encoder="joint")
    net = _energize(_net(cfg, seed=2)).eval()
    batch = _batch(cfg, 2, seed=11)
    cache, cached, full, train, _ = _cached_and_reference(net, batch)
    assert set(cache) == {"mem_tok"}
    for key in HEAD_KEYS:
        torch.testing.assert_close(cached[key], train[key], atol=1e-5, rtol=1e-5, msg=key)
        torch.testing.assert_close(cached[key], full[key], atol=1e-5, rtol=1e-5, msg=key)
