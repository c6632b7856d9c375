"""The training and export side of steptrack (needs the ``train`` extra: torch, onnx)."""

from __future__ import annotations

try:
    import torch  # noqa: F401
except ModuleNotFoundError as e:  # pragma: no cover - exercised only without torch
    raise ModuleNotFoundError(
        "steptrack.export needs PyTorch: pip install 'steptrack[train]'", name="torch"
    ) from e
