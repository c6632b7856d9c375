"""Training checkpoints: writing, loading without unpickling, and rebuilding the network.

A checkpoint is a plain dict saved with ``torch.save``: ``model`` and ``optimizer`` state
dicts, ``step``, ``config`` (the config as a dict), ``best`` (best validation score),
``rng`` (the NumPy generator state as JSON), ``seed``, ``torch_rng``, ``extra`` (the
validation row of a best.pt) and ``run`` (the training command, split file and sizes, for
the exported bundle's provenance). A compact checkpoint keeps only ``config``, ``model``
(without the frozen pretrained trunk), ``step`` and ``extra``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import torch
from steptrack.errors import StepError

from .config import TrainConfig, config_from_dict, config_to_dict
from .fine_branch import fine_block_sources
from .network import StepNet
from .prune import narrowed_tower_sources

log = logging.getLogger(__name__)


def save_checkpoint(
    path: Path,
    net,
    opt,
    step: int,
    cfg: TrainConfig,
    best: float,
    rng: np.random.Generator,
    extra: dict | None = None,
    seed: int = 0,
    run: dict | None = None,
) -> None:
    """Plain state dicts + the config as a dict; written to a temp file then renamed.

    ``run`` (the training command, split file and sizes) goes into the exported bundle's
    provenance.
    """
    state = {
        "model": net.state_dict(),
        "optimizer": opt.state_dict(),
        "step": step,
        "config": config_to_dict(cfg),
        "best": best,
        "rng": json.dumps(rng.bit_generator.state),
        "seed": seed,
        "torch_rng": torch.get_rng_state(),
        "extra": extra or {},
        "run": run or {},
    }
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path, needs: tuple[str, ...] = ("model",)) -> dict:
    """Load a checkpoint without unpickling classes; it must be a dict holding ``needs``.

    Raises:
        StepError: missing, unreadable, not a PyTorch file, or not a steptrack checkpoint
            (one line: a garbage .pt or /etc/passwd is an expected input error).
    """
    try:
        ckpt = torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise StepError(f"checkpoint not found: {path}") from None
    except IsADirectoryError:
        raise StepError(f"{path}: a folder, not a checkpoint .pt") from None
    except Exception as e:  # noqa: BLE001 - UnpicklingError, RuntimeError, EOFError, zip errors
        raise StepError(f"{path}: not a readable PyTorch checkpoint ({type(e).__name__})") from None
    missing = [k for k in needs if not isinstance(ckpt, dict) or k not in ckpt]
    if missing or not isinstance(ckpt.get("model"), dict):
        raise StepError(
            f"{path}: not a steptrack checkpoint (no {', '.join(missing or ['model'])})"
        )
    return ckpt


def upgrade_state_dict(state: dict) -> dict:
    """Drop parameters older checkpoints had that never affected the outputs.

    Attention key biases (softmax-invariant) and the decoder's single-query self-attention
    q/k projections; removing them leaves every output unchanged.
    """
    return {
        k: v
        for k, v in state.items()
        if not (k.endswith(".k.bias") or ".self_attn.q." in k or ".self_attn.k." in k)
    }


def init_weights(net: StepNet, path: str | Path) -> dict[str, int]:
    """Start ``net`` from a checkpoint's weights: tensors of the same name and shape are
    copied, keypoint towers narrower here keep the source's strongest channels
    (:mod:`.prune`), the rest (new layers, heads whose shape depends on the keypoint count)
    stay as initialised. Returns counts of copied and skipped tensors."""
    state = upgrade_state_dict(load_checkpoint(path)["model"])
    own = net.state_dict()
    take = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    take.update(fine_block_sources(state, own))
    take.update(narrowed_tower_sources(state, own))
    net.load_state_dict(take, strict=False)
    counts = {"copied": len(take), "new": len(own) - len(take)}
    log.info("initialised from %s: %d tensors copied, %d new", path, *counts.values())
    return counts


def net_from_checkpoint(ckpt: dict) -> tuple[StepNet, TrainConfig]:
    """Rebuild the network from a checkpoint (full, or compact without the frozen trunk)."""
    cfg = config_from_dict(ckpt["config"])
    state = upgrade_state_dict(ckpt["model"])
    compact = not any(k.startswith("backbone.stem.") for k in state)
    net = StepNet(cfg.model, pretrained=compact)  # a compact one takes the PyPI trunk weights
    missing, unexpected = net.load_state_dict(state, strict=False)
    bad = [k for k in missing if not (compact and k.startswith("backbone."))] + list(unexpected)
    if bad:
        raise StepError(f"checkpoint does not match its config: {bad[:3]} ...")
    net.eval()
    return net, cfg


def compact_checkpoint(ckpt: dict) -> dict:
    """Config + weights without the trunk stages that still equal the pretrained PyPI
    weights (a compact checkpoint takes them from PyPI again).

    A stage is kept when any of its tensors differs from PyPI's: trained in this run, or
    inherited trained from ``init_from`` while frozen here. Small enough to keep as a test
    reference for the shipped bundle.
    """
    from .backbone import Lite0Trunk

    cfg = config_from_dict(ckpt["config"])
    if cfg.model.backbone != "lite0":
        raise StepError("only a pretrained Lite0 trunk can be left out of a checkpoint")
    pypi = {f"backbone.{k}": v for k, v in Lite0Trunk(pretrained=True).state_dict().items()}
    state = ckpt["model"]

    def stage(key: str) -> str:  # "backbone.stem." or "backbone.blocks.<i>."
        parts = key.split(".")
        return ".".join(parts[: 3 if parts[1] == "blocks" else 2]) + "."

    changed = {
        stage(k)
        for k, v in state.items()
        if k.startswith("backbone.")
        and not (k in pypi and pypi[k].shape == v.shape and torch.equal(pypi[k], v))
    }
    model = {k: v for k, v in state.items() if not k.startswith("backbone.") or stage(k) in changed}
    return {
        "config": ckpt["config"],
        "model": model,
        "step": ckpt["step"],
        "extra": ckpt.get("extra", {}),
    }


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or a run folder's best.pt (else its checkpoint.pt)."""
    p = Path(path)
    if p.is_dir():
        for name in ("best.pt", "checkpoint.pt"):
            if (p / name).is_file():
                return p / name
        raise StepError(f"{p}: run folder has no best.pt or checkpoint.pt")
    return p
