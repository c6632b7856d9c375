"""The model bundle manifest (``model.json``) as a typed dataclass."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import BundleError

FORMAT_VERSION = 1


@dataclass(frozen=True)
class BoxRule:
    """How a target box is made from keypoints (training labels, evaluation, auto-init)."""

    pad_frac: float = 0.1
    min_pad_px: float = 8.0


@dataclass(frozen=True)
class ModelSpec:
    """Everything the runtime needs to know about a bundle; stored as ``model.json``."""

    name: str
    keypoints: tuple[str, ...]
    skeleton: tuple[tuple[int, int], ...] = ()
    oks_sigmas: tuple[float, ...] = ()
    crop_size: int = 224
    stride: int = 16
    search_area_factor: float = 2.0
    norm_mean: float = 127.0
    norm_std: float = 128.0
    sigma_cells: float = 0.7
    tau: float = 0.6
    min_update_interval: int = 1  # frames between memory updates (1: the paper's rule)
    num_memory: int = 2
    d_model: int = 128
    encoder: str = "masked"
    box_rule: BoxRule = field(default_factory=BoxRule)
    files: dict[str, dict[str, str]] = field(
        default_factory=lambda: {"fp32": {"memory": "memory.onnx", "frame": "frame.onnx"}}
    )
    default_precision: str = "fp32"
    format_version: int = FORMAT_VERSION
    provenance: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    export_check: dict[str, Any] = field(default_factory=dict)

    @property
    def feature_size(self) -> int:
        return self.crop_size // self.stride

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoints)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelSpec:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise BundleError(f"model.json has unknown keys: {sorted(unknown)}")
        d = dict(d)
        if "box_rule" in d:
            d["box_rule"] = BoxRule(**d["box_rule"])
        for key in ("keypoints", "oks_sigmas"):
            if key in d:
                d[key] = tuple(d[key])
        if "skeleton" in d:
            d["skeleton"] = tuple(tuple(int(i) for i in e) for e in d["skeleton"])
        try:
            spec = cls(**d)
        except TypeError as e:
            raise BundleError(f"model.json is missing fields: {e}") from None
        if spec.format_version != FORMAT_VERSION:
            raise BundleError(
                f"bundle format version {spec.format_version} is not supported "
                f"(this steptrack reads version {FORMAT_VERSION})"
            )
        if spec.oks_sigmas and len(spec.oks_sigmas) != spec.num_keypoints:
            raise BundleError("model.json: oks_sigmas and keypoints differ in length")
        return spec

    @classmethod
    def load(cls, path: str | Path) -> ModelSpec:
        p = Path(path)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError:
            raise BundleError(f"{p.parent} is not a model bundle (no model.json)") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise BundleError(f"{p} is not valid JSON: {e}") from None
        if not isinstance(d, dict):
            raise BundleError(f"{p} is not a model manifest")
        return cls.from_dict(d)
