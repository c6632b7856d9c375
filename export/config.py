"""Training configuration: plain dataclasses read from TOML, unknown keys rejected."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from steptrack.errors import ConfigError

from .losses import LossWeights
from .network import NetConfig
from .sampler import SamplerConfig


@dataclass
class DataConfig:
    """Where the labels are and how they split.

    Paths in a TOML config are relative to the config file's folder. The split is, in order
    of precedence: ``split`` (a split.json), ``val_every``, ``train_frames``/``val_frames``.
    """

    labels: str = ""
    train_frames: tuple[int, int] | None = None  # [start, stop) of video frames to train on
    val_frames: tuple[int, int] | None = None
    val_every: int = 0  # image data: every n-th labelled image is validation (0: none)
    split: str = ""  # split.json: {"train": [...], "test": [...]} by source name + frame
    mode: str = "auto"  # natural | synthetic | auto
    cache_dir: str | None = None
    oks_sigmas: tuple[float, ...] = ()  # empty: steptrack's documented default
    pcutoff: float | None = None  # DLC config.yaml's pcutoff, recorded in the bundle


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
    bf16_backbone: bool = True  # frozen-trunk bf16 autocast, where native (AVX-512 BF16 / AMX, GPU)
    init_from: str = ""  # checkpoint .pt, run folder or bundle to start from (shape-matched)
    time_budget_s: float = 0.0  # >0: stop after this many seconds of training, keep best.pt
    train_keypoints_only: bool = False  # freeze the box/memory path: tracking stays the init's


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
    sections = {
        "model": NetConfig,
        "data": DataConfig,
        "sampler": SamplerConfig,
        "loss": LossWeights,
        "optim": OptimConfig,
    }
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
    if m.kp_trunk not in ("shared", "own"):
        raise ConfigError(f"[model] kp_trunk must be 'shared' or 'own', not {m.kp_trunk!r}")
    if m.kp_trunk == "own" and (not m.fine or m.backbone != "lite0"):
        raise ConfigError("[model] kp_trunk = 'own' needs kp_stride = stride / 2 and lite0")
    if m.trained_crop and (m.trained_crop < m.crop_size or m.trained_crop % m.stride):
        raise ConfigError("[model] trained_crop must be 0 or a multiple of the stride >= crop_size")
    if m.kp_tower_width < 0 or m.tower_width < 1:
        raise ConfigError("[model] tower_width must be >= 1 and kp_tower_width >= 0")
    return cfg


#: Path-valued keys per section; in a TOML file they are relative to the file's folder.
PATH_KEYS = {
    "data": ("labels", "cache_dir", "split"),
    "model": ("backbone_weights",),
    "optim": ("init_from",),
}


def _looks_like_path(value: str) -> bool:
    return "/" in value or "\\" in value or value.endswith((".pt", ".pth")) or value[:1] in ".~"


def resolve_paths(d: dict[str, Any], base: Path) -> dict[str, Any]:
    """Make the path keys of a config dict absolute, relative to ``base``.

    ``optim.init_from`` may also name a shipped bundle (``"flies"``): a value that is neither
    an existing path under ``base`` nor path-like is kept as it is.
    """
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in d.items()}
    for sec, keys in PATH_KEYS.items():
        table = out.get(sec)
        if not isinstance(table, dict):
            continue
        for key in keys:
            v = table.get(key)
            if not isinstance(v, str) or not v:
                continue
            p = Path(v).expanduser()
            if p.is_absolute():
                continue
            cand = (base / p).resolve()
            if key == "init_from" and not cand.exists() and not _looks_like_path(v):
                continue
            table[key] = str(cand)
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a dict with its path keys resolved against the file's folder."""
    p = Path(path)
    try:
        d = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except IsADirectoryError:
        raise ConfigError(f"{p} is a folder, not a TOML config") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p} is not valid TOML: {e}") from None
    base = p.resolve().parent
    out = resolve_paths(d, base)
    stages = d.get("stage")
    if isinstance(stages, list):  # [[stage]] tables: their paths are relative to the file too
        out["stage"] = [resolve_paths(t, base) if isinstance(t, dict) else t for t in stages]
    return out


def merge_dicts(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` with the tables of ``over`` merged in key by key (``over`` wins)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k].update(v)
        else:
            out[k] = dict(v) if isinstance(v, dict) else v
    return out


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Read a TOML training config (paths relative to its folder), with optional overrides.

    Raises:
        ConfigError: a missing file, bad TOML, unknown keys or inconsistent values.
    """
    d = read_toml(path)
    if "stage" in d:
        raise ConfigError(
            f"{path} has [[stage]] tables: read it with load_stages "
            "(steptrack train runs its stages in order)"
        )
    if overrides:
        d = merge_dicts(_spread_geometry(d), _spread_geometry(overrides))
    return config_from_dict(d)


@dataclass(frozen=True)
class Stage:
    """One stage of a recipe: its name and its whole config (the shared tables with the
    stage's own merged in)."""

    name: str
    config: TrainConfig


def load_stages(path: str | Path, overrides: dict[str, Any] | None = None) -> list[Stage]:
    """The stages of a TOML config, in order; a config without ``[[stage]]`` is one stage.

    Each ``[[stage]]`` table holds an optional ``name`` and tables of the config layout
    that replace the shared ones key by key; ``overrides`` apply to every stage. A shared or
    overridden ``init_from`` is the first stage's; a later stage starts from the previous
    stage's output (:func:`steptrack.export.train.train_stages` sets it), so its
    ``init_from`` is left empty here and may not be set in its table.

    Raises:
        ConfigError: as :func:`load_config`, or a malformed or misnamed stage.
    """
    d = read_toml(path)
    tables = d.pop("stage", None)
    over = _spread_geometry(overrides) if overrides else {}
    if tables is None:
        cfg = config_from_dict(merge_dicts(_spread_geometry(d), over) if over else d)
        return [Stage(cfg.name, cfg)]
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise ConfigError(f"{path}: stage must be one or more [[stage]] tables")
    stages: list[Stage] = []
    for i, table in enumerate(tables, 1):
        t = dict(table)
        name = t.pop("name", f"stage{i}")
        if not isinstance(name, str) or not name or not name.replace("-", "_").isidentifier():
            raise ConfigError(
                f"{path}: [[stage]] {i} name must be a word (letters, digits, "
                f"- and _), not {name!r}"
            )
        if i > 1 and "init_from" in t.get("optim", {}):
            raise ConfigError(
                f"{path}: [[stage]] {name!r} sets init_from, but a later stage "
                "starts from the previous stage's output"
            )
        merged = merge_dicts(_spread_geometry(d), _spread_geometry(t))
        try:
            cfg = config_from_dict(merge_dicts(merged, over) if over else merged)
        except ConfigError as e:
            raise ConfigError(f"[[stage]] {name!r}: {e}") from None
        if i > 1:  # set by train_stages: the previous stage's output
            cfg = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim, init_from=""))
        stages.append(Stage(name, cfg))
    names = [s.name for s in stages]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: two [[stage]] tables share a name ({', '.join(names)})")
    return stages


def config_to_dict(cfg: TrainConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            repr(v)
            if v == v and abs(v) != float("inf")
            else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
        )
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {v!r} to TOML")


def config_to_toml(cfg: TrainConfig, header: str = "") -> str:
    """The whole config as TOML that :func:`load_config` reads back to an equal config.

    The crop geometry is written once, in ``[geometry]``; unset (None) values are left out.
    """
    d = config_to_dict(cfg)
    d["model"]["kp_stride"] = cfg.model.kp_stride
    geo = {k: d[secs[0]][k] for k, secs in GEOMETRY_KEYS.items()}
    for k, secs in GEOMETRY_KEYS.items():
        for sec in secs:
            d[sec].pop(k, None)
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    lines.append(f"name = {_toml_value(d.pop('name'))}")
    for sec, table in [("geometry", geo), *d.items()]:
        lines += ["", f"[{sec}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]
    return "\n".join(lines) + "\n"
