"""Where ``--init-from`` weights come from: a checkpoint, a run folder or a model bundle.

A bundle holds ONNX graphs, which cannot be loaded back into PyTorch, so starting from a
bundle means starting from the PyTorch checkpoint it was exported from. The compact form
of that checkpoint (config + weights without the frozen ImageNet trunk stages, see
:func:`steptrack.export.checkpoint.compact_checkpoint`; `steptrack export --reference`) is
looked for, first match wins:

1. ``BUNDLE/reference.pt`` -- a bundle that carries its own weights;
2. the file ``model.json`` records under ``provenance.reference`` (relative to the bundle);
3. in a source checkout, ``tests/assets/NAME_reference.pt`` (the shipped ``flies`` bundle's
   reference checkpoint lives there, used by the parity tests).

A candidate is used only when its network config equals the one the bundle's
``model.json`` records (so a stale reference is never mistaken for the bundle); a bundle
without any usable reference is an error that says how to make one.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import torch
from steptrack.errors import BundleError, ConfigError

log = logging.getLogger(__name__)

#: A source checkout's test assets (absent from an installed wheel).
ASSETS = Path(__file__).resolve().parents[1] / "tests" / "assets"


def _norm(v: Any) -> Any:
    return json.loads(json.dumps(v))


def _model_config(path: Path) -> dict | None:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, ValueError) as e:
        log.warning("cannot read %s: %s", path, e)
        return None
    cfg = state.get("config") if isinstance(state, dict) else None
    return _norm(cfg.get("model")) if isinstance(cfg, dict) else None


def bundle_reference(bundle_dir: Path, spec) -> Path:
    """The compact PyTorch checkpoint of a bundle (module docstring); BundleError if none."""
    prov = spec.provenance or {}
    cands = [bundle_dir / "reference.pt"]
    if isinstance(prov.get("reference"), str):
        cands.append((bundle_dir / prov["reference"]).resolve())
    cands.append(ASSETS / f"{spec.name}_reference.pt")
    want = prov.get("config", {}).get("model") if isinstance(prov.get("config"), dict) else None
    tried = []
    for c in dict.fromkeys(cands):
        if not c.is_file():
            continue
        got = _model_config(c)
        if want is None or got == _norm(want):
            return c
        tried.append(str(c))
        log.info("%s is not the checkpoint of bundle %s (different network config)", c, spec.name)
    msg = f"bundle {spec.name!r} ({bundle_dir}) ships ONNX graphs only and no PyTorch weights"
    if tried:
        msg += f" ({', '.join(tried)} belong to another network)"
    raise BundleError(
        msg + "; pass a checkpoint .pt or run folder, or re-export the bundle "
        "with `steptrack export RUN BUNDLE --reference BUNDLE/reference.pt`"
    )


def resolve_init_source(value: str) -> Path:
    """A checkpoint to start from: ``value`` is a .pt file, a run folder or a bundle.

    Raises:
        ConfigError: nothing of that name. BundleError: a bundle without PyTorch weights.
    """
    p = Path(value).expanduser()
    if p.is_file():
        return p
    if p.is_dir():
        for name in ("best.pt", "checkpoint.pt"):
            if (p / name).is_file():
                return p / name
        if (p / "model.json").is_file():
            from steptrack.model.spec import ModelSpec

            return bundle_reference(p, ModelSpec.load(p / "model.json"))
        raise ConfigError(
            f"--init-from {value}: folder has no best.pt, checkpoint.pt or model.json"
        )
    from steptrack.model import bundle as bundles

    try:
        b = bundles.load(value)
    except BundleError:
        raise ConfigError(
            f"--init-from {value}: no such checkpoint, run folder or bundle"
        ) from None
    return bundle_reference(Path(b.path), b.spec)
