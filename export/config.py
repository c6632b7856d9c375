"""Training configuration: plain dataclasses read from TOML, unknown keys rejected."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from steptrack.errors import ConfigError

from .data import SamplerConfig
from .losses import LossWeights
from .network import NetConfig


@dataclass
class DataConfig:
    """Where the labels are and how they split. Paths are relative to the working directory."""

    labels: str = ""
    train_frames: tuple[int, int] | None = None  # [start, stop) of video frames to train on
    val_frames: tuple[int, int] | None = None
    val_every: int = 0  # image data: every n-th labelled image is validation (0: none)
    mode: str = "auto"  # natural | synthetic | auto
    cache_dir: str | None = None
    oks_sigmas: tuple[float, ...] = ()  # empty: steptrack's documented default


@dataclass
class OptimConfig:
    """Optimiser, schedule, logging and checkpoint cadence."""

    batch_size: int = 8
    lr: float = 2e-4
    lr_backbone: float = 2e-5
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    max_steps: int = 3000
    decay_at: float = 0.8  # fraction of max_steps where lr drops x0.1
    grad_clip: float = 1.0
    log_every: int = 10
    val_every: int = 250
    val_samples: int = 96
    checkpoint_every: int = 100
    photometric: bool = True
    threads: int = 0  # 0: torch default
    bf16_backbone: bool = True  # frozen-trunk forward under bf16 autocast (AVX-512 BF16 / AMX)
    init_from: str = ""  # a checkpoint (.pt) to start from; tensors whose shapes differ stay new


@dataclass
class TrainConfig:
    """A whole training run: model, data, sampler, losses, optimiser."""

    name: str = "bundle"
    model: NetConfig = field(default_factory=NetConfig)
    data: DataConfig = field(default_factory=DataConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    loss: LossWeights = field(default_factory=LossWeights)
    optim: OptimConfig = field(default_factory=OptimConfig)


def _build(cls, d: dict[str, Any], where: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(d) - set(fields)
    if unknown:
        raise ConfigError(f"unknown key(s) in [{where}]: {', '.join(sorted(unknown))}")
    kwargs = {}
    for k, v in d.items():
        if isinstance(v, list):
            v = tuple(v)
        kwargs[k] = v
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ConfigError(f"[{where}]: {e}") from None


#: Crop geometry keys of a ``[geometry]`` table and the sections that use each one.
GEOMETRY_KEYS = {
    "crop_size": ("model", "sampler"),
    "stride": ("model", "sampler"),
    "kp_stride": ("model", "sampler"),
    "gmsp_upsample": ("model", "sampler"),
    "search_area_factor": ("sampler",),
    "sigma_cells": ("sampler",),
    "pad_frac": ("sampler",),
    "min_pad_px": ("sampler",),
}


def _spread_geometry(d: dict[str, Any]) -> dict[str, Any]:
    """Copy a ``[geometry]`` table into the sections that need it (declared once per config).

    Old configs that repeat the keys in [model] and [sampler] still load; a key given both in
    [geometry] and in another table with a different value is an error.
    """
    geo = d.get("geometry")
    if geo is None:
        return d
    unknown = set(geo) - set(GEOMETRY_KEYS)
    if unknown:
        raise ConfigError(f"unknown key(s) in [geometry]: {', '.join(sorted(unknown))}")
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in d.items() if k != "geometry"}
    for key, value in geo.items():
        for sec in GEOMETRY_KEYS[key]:
            table = out.setdefault(sec, {})
            if key in table and table[key] != value:
                raise ConfigError(f"[geometry] {key} = {value} but [{sec}] {key} = {table[key]}")
            table[key] = value
    return out


def config_from_dict(d: dict[str, Any]) -> TrainConfig:
    """Build a TrainConfig from nested dicts (TOML tables or a checkpoint's copy)."""
    sections = {"model": NetConfig, "data": DataConfig, "sampler": SamplerConfig,
                "loss": LossWeights, "optim": OptimConfig}
    d = _spread_geometry(d)
    unknown = set(d) - set(sections) - {"name"}
    if unknown:
        raise ConfigError(f"unknown section(s): {', '.join(sorted(unknown))}")
    kw: dict[str, Any] = {k: _build(c, d.get(k, {}), k) for k, c in sections.items()}
    cfg = TrainConfig(name=str(d.get("name", "bundle")), **kw)
    m, s = cfg.model, cfg.sampler
    if (m.crop_size, m.stride, m.gmsp_upsample) != (s.crop_size, s.stride, s.gmsp_upsample):
        raise ConfigError("[model] and [sampler] disagree on crop_size/stride/gmsp_upsample")
    if m.kp_stride != s.kp_grid_stride:
        raise ConfigError("[model] kp_stride and [sampler] kp_stride disagree")
    if m.kp_stride not in (m.stride, m.stride // 2):
        raise ConfigError(f"kp_stride must be the stride ({m.stride}) or half of it")
    if m.encoder not in ("masked", "joint"):
        raise ConfigError(f"[model] encoder must be 'masked' or 'joint', not {m.encoder!r}")
    return cfg


def load_config(path: str | Path) -> TrainConfig:
    """Read a TOML training config; ConfigError on a missing file or bad content."""
    p = Path(path)
    try:
        d = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p} is not valid TOML: {e}") from None
    return config_from_dict(d)


def config_to_dict(cfg: TrainConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)
