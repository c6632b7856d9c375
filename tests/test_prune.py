"""Narrower keypoint towers started from a wider checkpoint (export/prune.py, issue 22).

The reference is the wide network itself with the dropped channels switched off (their
BatchNorm scale and shift set to zero, so ReLU passes 0): pruning must give exactly its
outputs. Which channels were kept is read off the narrow network's BatchNorm statistics,
not from the pruning code.
"""

from __future__ import annotations

import dataclasses

import pytest

torch = pytest.importorskip("torch")

from steptrack.export.checkpoint import init_weights  # noqa: E402
from steptrack.export.network import NetConfig, StepNet  # noqa: E402

from .test_network import _batch, _energize  # noqa: E402
from .test_own_fine_branch import _outputs  # noqa: E402

WIDE = NetConfig(
    num_keypoints=3,
    crop_size=64,
    stride=16,
    kp_stride=8,
    d_model=32,
    num_heads=4,
    num_layers=1,
    ffn_dim=64,
    tower_width=16,
    omra_map_width=8,
    gmsp_width=16,
    gmsp_upsample=2,
)
NARROW = dataclasses.replace(WIDE, kp_tower_width=10)
TOWERS = ("kp_loc", "omra_t1", "omra_out")


def _wide(tmp_path, dead: dict[str, list[int]] | None = None):
    torch.manual_seed(0)
    net = _energize(StepNet(WIDE, pretrained=False))
    with torch.no_grad():
        net.lateral[0].weight.normal_(0.0, 1.0)
        net.lateral[1].weight.normal_(0.0, 10.0)
        for m in net.modules():  # distinct statistics per channel: they identify channels
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
        for bn, chans in (dead or {}).items():
            mod = net.get_submodule(bn)
            mod.weight[chans] = 0.0
            mod.bias[chans] = -1.0
    path = tmp_path / "wide.pt"
    torch.save({"model": net.state_dict()}, path)
    return net, path


def _kept(wide: StepNet, narrow: StepNet) -> dict[str, list[int]]:
    """Per tower BatchNorm of the narrow net: the wide channels it holds (matched stats)."""
    out = {}
    for name, m in narrow.named_modules():
        if isinstance(m, torch.nn.BatchNorm2d) and name.split(".")[0] in TOWERS:
            wide_mean = wide.get_submodule(name).running_mean
            idx = [int(torch.nonzero(wide_mean == v)[0, 0]) for v in m.running_mean]
            out[name] = idx
    return out


def test_pruned_towers_equal_the_wide_net_with_the_other_channels_off(tmp_path):
    torch.set_num_threads(1)
    wide, path = _wide(tmp_path)
    narrow = StepNet(NARROW, pretrained=False)
    counts = init_weights(narrow, path)
    assert counts["new"] == 0
    kept = _kept(wide, narrow)
    assert len(kept) == 8 and all(len(v) == 10 == len(set(v)) for v in kept.values())
    batch = _batch(WIDE, 2, seed=4)
    _, full = _outputs(wide, batch)
    with torch.no_grad():
        for name, idx in kept.items():
            off = [c for c in range(16) if c not in idx]
            wide.get_submodule(name).weight[off] = 0.0
            wide.get_submodule(name).bias[off] = 0.0
    _, masked = _outputs(wide, batch)
    _, pruned = _outputs(narrow, batch)
    for key in ("kgm", "kom"):
        torch.testing.assert_close(pruned[key], masked[key], atol=1e-5, rtol=1e-5, msg=key)
        assert (masked[key] - full[key]).abs().max() > 1e-3  # dropping channels mattered
    for key in ("bgm", "ltrb"):  # the box path is not touched
        torch.testing.assert_close(pruned[key], full[key], atol=0, rtol=0, msg=key)


def test_dead_channels_are_the_ones_dropped(tmp_path):
    dead = {"omra_t1.1": [0, 3, 5, 7, 9, 11], "omra_out.4": [1, 2, 4, 6, 8, 15]}
    wide, path = _wide(tmp_path, dead)
    narrow = StepNet(NARROW, pretrained=False)
    init_weights(narrow, path)
    kept = _kept(wide, narrow)
    for bn, chans in dead.items():
        assert not set(kept[bn]) & set(chans), bn


def test_same_width_copies_every_tower_tensor(tmp_path):
    wide, path = _wide(tmp_path)
    again = StepNet(WIDE, pretrained=False)
    init_weights(again, path)
    for k, v in wide.state_dict().items():
        torch.testing.assert_close(again.state_dict()[k], v, atol=0, rtol=0, msg=k)
