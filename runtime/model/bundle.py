"""Model bundles: a folder with memory.onnx, frame.onnx and model.json, shipped or the user's."""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ..errors import BundleError
from .manifest import read_manifest, validate_manifest
from .spec import ModelSpec

DEFAULT_MODEL = "flies"


def models_dir() -> Path:
    """Folder of the shipped bundles (package data of ``steptrack.models``)."""
    return Path(str(resources.files("steptrack.models")))


def list_bundles() -> list[str]:
    """Names of the shipped bundles."""
    root = models_dir()
    return sorted(p.name for p in root.iterdir() if (p / "model.json").is_file())


@dataclass(frozen=True)
class Bundle:
    """A loaded bundle manifest and where its graphs are."""

    path: Path
    spec: ModelSpec

    @property
    def name(self) -> str:
        return self.spec.name

    def precisions(self) -> list[str]:
        return list(self.spec.files)

    def graph(self, kind: str, precision: str | None = None) -> Path:
        """Path of the 'memory' or 'frame' graph at a precision (default: the bundle's)."""
        prec = precision or self.spec.default_precision
        if prec not in self.spec.files:
            raise BundleError(
                f"bundle {self.name!r} has no {prec!r} precision (has: {', '.join(self.spec.files)})"
            )
        return self.path / self.spec.files[prec][kind]


def load(name_or_dir: str | Path = DEFAULT_MODEL) -> Bundle:
    """Load a shipped bundle by name or a bundle folder; BundleError names what is wrong."""
    if not isinstance(name_or_dir, str | os.PathLike):
        raise BundleError(f"a model is a shipped name or a bundle folder, got {name_or_dir!r}")
    p = Path(name_or_dir)
    if not p.is_dir():
        shipped = models_dir() / str(name_or_dir)
        if isinstance(name_or_dir, str) and "/" not in name_or_dir and shipped.is_dir():
            p = shipped
        elif p.exists():
            raise BundleError(f"{p} is not a model bundle folder")
        else:
            names = ", ".join(list_bundles()) or "none"
            raise BundleError(f"unknown model {str(name_or_dir)!r} (shipped models: {names})")
    manifest = read_manifest(p / "model.json")
    validate_manifest(manifest, p)  # values, ranges, files kept inside the bundle folder
    spec = ModelSpec.from_dict(manifest)
    bundle = Bundle(path=p.resolve(), spec=spec)
    for prec, files in spec.files.items():
        for kind in ("memory", "frame"):
            if kind not in files:
                raise BundleError(f"{p}/model.json: precision {prec!r} lists no {kind} graph")
            if not (p / files[kind]).is_file():
                raise BundleError(f"{p} is not a complete bundle: {files[kind]} is missing")
    return bundle
