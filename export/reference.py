"""The PyTorch reference runner: the same Tracker loop driven by the PyTorch network."""

from __future__ import annotations

import numpy as np
import torch
from steptrack.model.spec import ModelSpec

from .network import StepNet


class TorchRunner:
    """Implements the Tracker's runner interface with StepNet.memory_forward / frame_forward."""

    def __init__(self, net: StepNet, spec: ModelSpec) -> None:
        self.net = net.eval()
        self.spec = spec
        self.cache_names = (
            ["mem_tok"] if net.cfg.encoder == "joint" else ["mem_k", "mem_v", "weights"]
        )

    @torch.no_grad()
    def memory(self, mem_feat, mem_bom, mem_bgm) -> dict[str, np.ndarray]:
        out = self.net.memory_forward(
            torch.from_numpy(mem_feat), torch.from_numpy(mem_bom), torch.from_numpy(mem_bgm)
        )
        return {k: v.numpy() for k, v in out.items()}

    @torch.no_grad()
    def frame(self, crops: np.ndarray, cache: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = self.net.frame_forward(
            torch.from_numpy(crops), **{k: torch.from_numpy(v) for k, v in cache.items()}
        )
        return {k: v.numpy() for k, v in out.items()}

    def zero_cache(self, n: int) -> dict[str, np.ndarray]:
        c = self.net.cfg
        tm = c.num_memory * c.feature_size**2
        if c.encoder == "joint":
            return {"mem_tok": np.zeros((n, tm, c.d_model), np.float32)}
        return {
            "mem_k": np.zeros((n, c.num_layers, tm, c.d_model), np.float32),
            "mem_v": np.zeros((n, c.num_layers, tm, c.d_model), np.float32),
            "weights": np.zeros((n, 3 + c.num_keypoints, c.d_model), np.float32),
        }
