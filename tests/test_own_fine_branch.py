"""The keypoint branch's own stride-8 blocks (kp_trunk = "own") and training it alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from steptrack.errors import ConfigError  # noqa: E402
from steptrack.export.checkpoint import init_weights  # noqa: E402
from steptrack.export.config import config_from_dict  # noqa: E402
from steptrack.export.fine_branch import freeze_box_path  # noqa: E402
from steptrack.export.losses import LossWeights, step_loss  # noqa: E402
from steptrack.export.network import NetConfig, StepNet  # noqa: E402

from .test_network import _batch, _energize  # noqa: E402

CFG = NetConfig(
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
    kp_trunk="own",
)
BOX_KEYS = ("bgm", "ltrb")
#: the modules only the keypoint outputs depend on (written out here, not imported)
TRAINED = ("fine_blocks", "lateral", "w_kp", "w_kloc", "kp_loc", "omra_t1", "omra_t2", "omra_out")
KP_KEYS = ("kgm", "kom")


def _net(seed: int = 0, trunk: str = "own") -> StepNet:
    torch.manual_seed(seed)
    net = _energize(StepNet(dataclasses.replace(CFG, kp_trunk=trunk), pretrained=False))
    with torch.no_grad():  # the lateral path starts at zero; make the fine features count
        net.lateral[0].weight.normal_(0.0, 1.0)
        net.lateral[1].weight.normal_(0.0, 10.0)
    return net


def _outputs(net: StepNet, batch: dict) -> tuple[dict, dict]:
    net.eval()
    with torch.no_grad():
        b, m = batch["mem_crops"].shape[:2]
        mem_feat = net.features(batch["mem_crops"].flatten(0, 1))
        mem_feat = mem_feat.reshape(b, m, *mem_feat.shape[1:])
        cache = net.memory_forward(mem_feat, batch["mem_bom"], batch["mem_bgm"])
        return cache, net.frame_forward(batch["test_crop"], **cache)


def test_own_blocks_start_as_the_trunks_and_keep_the_cache_contract():
    torch.set_num_threads(1)
    net = _net()
    shared = StepNet(dataclasses.replace(CFG, kp_trunk="shared"), pretrained=False)
    shared.load_state_dict(
        {k: v for k, v in net.state_dict().items() if not k.startswith("fine_blocks.")}
    )
    batch = _batch(CFG, 2, seed=3)
    shared.eval()
    net.eval()
    with torch.no_grad():
        for a, b in zip(
            net.features_multi(batch["test_crop"]), shared.features_multi(batch["test_crop"])
        ):
            torch.testing.assert_close(a, b, atol=0, rtol=0)
        test_x, test_fine = net.features_multi(batch["test_crop"])
        cache, cached = _outputs(net, batch)
        b, m = batch["mem_crops"].shape[:2]
        mem_feat = net.features(batch["mem_crops"].flatten(0, 1)).reshape(b, m, -1, 4, 4)
        full = net.forward_full_masked(
            mem_feat, batch["mem_bom"], batch["mem_bgm"], test_x, test_fine
        )
        train = net(batch["mem_crops"], batch["mem_bom"], batch["mem_bgm"], batch["test_crop"])
    for key in BOX_KEYS + KP_KEYS:
        torch.testing.assert_close(cached[key], full[key], atol=1e-5, rtol=1e-5, msg=key)
        torch.testing.assert_close(cached[key], train[key], atol=1e-5, rtol=1e-5, msg=key)
    # the copy, not the trunk's blocks, feeds the keypoint outputs
    with torch.no_grad():
        for p in net.fine_blocks.parameters():
            p.add_(0.5 * torch.randn_like(p))
        _, moved = _outputs(net, batch)
    for key in KP_KEYS:
        assert (moved[key] - cached[key]).abs().max() > 1e-2 * cached[key].abs().max(), key
    for key in BOX_KEYS:
        torch.testing.assert_close(moved[key], cached[key], atol=0, rtol=0)


@pytest.mark.parametrize("trunk", ["own", "shared"])
def test_training_the_keypoints_only_leaves_the_box_and_memory_path_bit_identical(trunk):
    torch.set_num_threads(1)
    net = _net(1, trunk)
    batch = _batch(CFG, 2, seed=4)
    cache0, out0 = _outputs(net, batch)
    state0 = {k: v.clone() for k, v in net.state_dict().items()}
    n = freeze_box_path(net)
    trainable = {k for k, p in net.named_parameters() if p.requires_grad}
    assert n == sum(p.numel() for p in net.parameters() if p.requires_grad) > 0
    assert all(k.split(".")[0] in TRAINED for k in trainable)
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=1e-3)
    net.train()
    for _ in range(3):
        out = net(batch["mem_crops"], batch["mem_bom"], batch["mem_bgm"], batch["test_crop"])
        loss = step_loss(out, batch, CFG.crop_size / CFG.stride, LossWeights())["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    cache1, out1 = _outputs(net, batch)
    changed = {k for k, v in net.state_dict().items() if not torch.equal(v, state0[k])}
    assert changed and all(k.split(".")[0] in TRAINED for k in changed)
    if trunk == "own":  # the own blocks train too (copied from a frozen trunk, flags and all)
        assert any(k.startswith("fine_blocks.") and k.endswith("_conv.weight") for k in changed)
        assert not any(".bn" in k or "running" in k for k in changed if k.startswith("fine_blocks"))
    else:  # the shared trunk stays frozen; the lateral path reading it trains
        assert not any(k.startswith("backbone.") for k in changed)
        assert any(k.startswith("lateral.") for k in changed)
    # the box path's parameters are bit-identical (above); its outputs agree to float
    # rounding (BLAS kernels may round differently between calls on other buffers)
    for key in ("mem_k", "mem_v"):
        torch.testing.assert_close(cache1[key], cache0[key], atol=1e-6, rtol=1e-6, msg=key)
    # predicted weights: w_loc, w_br (box path) unchanged; w_kp, w_kloc are keypoint-only
    torch.testing.assert_close(
        cache1["weights"][:, :2], cache0["weights"][:, :2], atol=1e-6, rtol=1e-6
    )
    assert not torch.equal(cache1["weights"][:, 2:], cache0["weights"][:, 2:])
    for key in BOX_KEYS:
        torch.testing.assert_close(out1[key], out0[key], atol=1e-6, rtol=1e-6, msg=key)
    for key in KP_KEYS:
        assert (out1[key] - out0[key]).abs().max() > 1e-3 * out0[key].abs().max(), key


def test_init_from_a_shared_branch_checkpoint_copies_its_stride8_blocks(tmp_path):
    torch.manual_seed(2)
    src = StepNet(dataclasses.replace(CFG, kp_trunk="shared"), pretrained=False)
    with torch.no_grad():
        for p in src.backbone.blocks[3].parameters():
            p.add_(1.0)  # a trained block differs from a fresh one
    path = tmp_path / "src.pt"
    torch.save({"model": src.state_dict()}, path)
    net = StepNet(CFG, pretrained=False)
    counts = init_weights(net, path)
    assert counts["new"] == 0
    for k, v in src.backbone.blocks[3].state_dict().items():
        torch.testing.assert_close(net.fine_blocks[0].state_dict()[k], v, atol=0, rtol=0)
        torch.testing.assert_close(net.backbone.blocks[3].state_dict()[k], v, atol=0, rtol=0)


@pytest.mark.parametrize(
    "model, optim, message",
    [
        ({"kp_trunk": "both"}, {}, "kp_trunk must be"),
        ({"kp_trunk": "own"}, {}, "needs kp_stride"),
        ({"kp_tower_width": -1}, {}, "kp_tower_width >= 0"),
    ],
)
def test_bad_branch_settings_are_refused(model, optim, message):
    with pytest.raises(ConfigError, match=None) as err:
        config_from_dict({"model": model, "optim": optim})
    assert message in str(err.value)


def test_own_branch_config_loads():
    cfg = config_from_dict(
        {
            "geometry": {"kp_stride": 8},
            "model": {"kp_trunk": "own"},
            "optim": {"train_keypoints_only": True},
        }
    )
    assert cfg.model.kp_trunk == "own" and cfg.optim.train_keypoints_only
    assert np.isclose(cfg.optim.lr, 2e-4)


def test_own_branch_exports_to_onnx_and_matches_pytorch(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    from steptrack.export.onnx_export import FRAME_OUTPUTS, _export_graphs

    torch.set_num_threads(1)
    net = _net(5).eval()
    with torch.no_grad():
        for p in net.fine_blocks.parameters():  # the copy differs from the trunk's blocks
            p.add_(0.2 * torch.randn_like(p))
    _export_graphs(net, tmp_path)
    batch = _batch(CFG, 2, seed=6)
    cache, ref = _outputs(net, batch)
    sess = ort.InferenceSession(str(tmp_path / "frame.onnx"), providers=["CPUExecutionProvider"])
    feeds = {"crop": batch["test_crop"].float().numpy(), **{k: v.numpy() for k, v in cache.items()}}
    got = dict(zip(FRAME_OUTPUTS, sess.run(FRAME_OUTPUTS, feeds)))
    for key in BOX_KEYS + KP_KEYS:
        r = ref[key].numpy()  # random weights make maps of O(100): compare to their scale
        np.testing.assert_allclose(got[key], r, atol=1e-4 * np.abs(r).max(), rtol=0, err_msg=key)


def test_compact_checkpoint_keeps_inherited_trained_trunk_blocks():
    """A run with a frozen trunk (backbone_train_from 99) started from a fine-tuned one
    still carries trained blocks; the compact checkpoint must keep them."""
    from steptrack.export.checkpoint import compact_checkpoint, net_from_checkpoint
    from steptrack.export.config import TrainConfig, config_to_dict

    cfg = TrainConfig()
    net = StepNet(cfg.model)  # PyPI trunk, frozen (train_from 99)
    with torch.no_grad():
        for p in net.backbone.blocks[9].parameters():
            p.add_(0.01)  # as if inherited from a run that trained block 9
    ckpt = {"config": config_to_dict(cfg), "model": net.state_dict(), "step": 7}
    compact = compact_checkpoint(ckpt)
    blocks = {k.split(".")[2] for k in compact["model"] if k.startswith("backbone.blocks.")}
    assert blocks == {"9"}
    assert not any(k.startswith("backbone.stem.") for k in compact["model"])
    back, _ = net_from_checkpoint(compact)
    for k, v in net.state_dict().items():
        torch.testing.assert_close(back.state_dict()[k], v, atol=0, rtol=0, msg=k)
