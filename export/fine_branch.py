"""The keypoint branch's own stride-8 blocks, and training it alone.

With ``kp_trunk = "own"`` the keypoint localiser and OMRA read a copy of the trunk's
stride-8 blocks, fed from the shared stride-4 features. Training only the keypoint branch
(``optim.train_keypoints_only``) then leaves every weight and BatchNorm statistic of the
box/memory path as it was, so tracking from first-frame boxes is the starting model's.
"""

from __future__ import annotations

import copy

from torch import nn

from .backbone import Lite0Trunk, Trunk, freeze_bn, set_frozen_bn_eval

#: Top-level StepNet modules that only the keypoint outputs (kgm, kom) depend on.
KEYPOINT_MODULES = (
    "fine_blocks",
    "lateral",
    "w_kp",
    "w_kloc",
    "kp_loc",
    "omra_t1",
    "omra_t2",
    "omra_out",
)


def own_fine_blocks(backbone: Trunk) -> nn.Sequential:
    """Copy the trunk's stride-8 blocks and move its keypoint tap to their input.

    The copy starts equal to the trunk's blocks, so the network's outputs are unchanged
    until the copy is trained. BatchNorm stays frozen, as in the trunk.
    """
    if not isinstance(backbone, Lite0Trunk):  # the one trunk with fine_first
        raise ValueError("kp_trunk = 'own' needs the lite0 backbone")
    first, last = backbone.fine_first, backbone.fine_block
    blocks = nn.Sequential(*copy.deepcopy(list(backbone.blocks[first : last + 1])))
    backbone.fine_block = first - 1  # the trunk now hands over block first-1's output
    freeze_bn(blocks)
    return blocks


def freeze_box_path(net: nn.Module) -> int:
    """Of a StepNet (typed as a Module: network imports this module): train the keypoint branch only: every other parameter frozen, its BatchNorm kept in
    eval mode by ``StepNet.train``. Returns the number of trainable parameters."""
    net.keypoints_only = True  # type: ignore[assignment]  # StepNet's flag (not a Module)
    for name, p in net.named_parameters():
        p.requires_grad_(name.split(".")[0] in KEYPOINT_MODULES)
    blocks = getattr(net, "fine_blocks", None)
    if blocks is not None:
        freeze_bn(blocks)
    net.train(net.training)
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


def keep_frozen_in_eval(net: nn.Module) -> None:
    """After ``train()``: frozen modules keep their BatchNorm statistics (eval mode)."""
    blocks = getattr(net, "fine_blocks", None)
    if blocks is not None:
        set_frozen_bn_eval(blocks)
    if getattr(net, "keypoints_only", False):
        for name, child in net.named_children():
            if name not in KEYPOINT_MODULES:
                child.eval()


def fine_block_sources(state: dict, own: dict) -> dict:
    """Tensors for a missing ``fine_blocks`` copy, taken from the source's trunk blocks
    (a checkpoint trained with the shared branch starts the copy from its own blocks)."""
    out = {}
    keys = [k for k in own if k.startswith("fine_blocks.") and k not in state]
    for k in keys:
        _, j, rest = k.split(".", 2)
        src = f"backbone.blocks.{int(j) + Lite0Trunk.fine_first}.{rest}"
        if src in state and state[src].shape == own[k].shape:
            out[k] = state[src]
    return out
