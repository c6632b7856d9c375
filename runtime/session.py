"""Thin onnxruntime wrappers: one session per graph, providers and threads decided once."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import onnxruntime as ort

from .bundle import Bundle
from .errors import BundleError


def default_threads() -> int:
    """Physical-ish core count; onnxruntime's default can oversubscribe small machines."""
    return max(1, min(os.cpu_count() or 1, 8))


class Graph:
    """One ONNX graph: named float/uint8 inputs in, a dict of named outputs back."""

    def __init__(self, path: Path, threads: int) -> None:
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        # Two graphs share a few cores: spinning worker threads of one session would steal
        # them from the other (and from decoding); measured faster on 2 cores without.
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own untyped errors for bad files
            raise BundleError(f"{path} is not a loadable ONNX graph: {str(e).splitlines()[0]}") from None
        self.inputs = {i.name: i for i in self.sess.get_inputs()}
        self.outputs = [o.name for o in self.sess.get_outputs()]

    def __call__(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        res = self.sess.run(self.outputs, {k: feeds[k] for k in self.inputs})
        return dict(zip(self.outputs, res))


class OrtRunner:
    """The two bundle graphs behind the runner interface the Tracker uses."""

    def __init__(self, bundle: Bundle, threads: int | None = None,
                 precision: str | None = None) -> None:
        self.spec = bundle.spec
        self.threads = threads or default_threads()
        self.precision = precision or bundle.spec.default_precision
        self.memory_graph = Graph(bundle.graph("memory", self.precision), self.threads)
        self.frame_graph = Graph(bundle.graph("frame", self.precision), self.threads)
        self.cache_names = [n for n in self.frame_graph.inputs if n != "crop"]
        missing = set(self.cache_names) - set(self.memory_graph.outputs)
        if missing:
            raise BundleError(f"bundle graphs do not fit together: frame graph needs {missing}")

    def memory(self, mem_feat: np.ndarray, mem_bom: np.ndarray,
               mem_bgm: np.ndarray) -> dict[str, np.ndarray]:
        out = self.memory_graph({"mem_feat": mem_feat, "mem_bom": mem_bom, "mem_bgm": mem_bgm})
        return {k: out[k] for k in self.cache_names}

    def frame(self, crops: np.ndarray, cache: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return self.frame_graph({"crop": crops, **cache})

    def zero_cache(self, n: int) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for name in self.cache_names:
            shape = [n] + [int(d) for d in self.frame_graph.inputs[name].shape[1:]]
            out[name] = np.zeros(shape, dtype=np.float32)
        return out
