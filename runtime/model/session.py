"""Thin onnxruntime wrappers: one session per graph, providers and threads decided once."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import onnxruntime as ort

from ..errors import BundleError
from .bundle import Bundle

#: onnxruntime graph rewrites left off: SkipLayerNormFusion fuses the residual Add + bias Add +
#: LayerNormalization of the torch.export-based graphs (issue 31) into SkipLayerNormalization,
#: which ran the flies memory graph 5-8% and the frame graph 0-2% slower on this 2-core AMD
#: EPYC (CPU time, alternating sessions); the legacy graphs never matched the pattern.
DISABLED_OPTIMIZERS = ["SkipLayerNormFusion"]


def default_threads() -> int:
    """Physical-ish core count; onnxruntime's default can oversubscribe small machines."""
    return max(1, min(os.cpu_count() or 1, 8))


class Graph:
    """One ONNX graph: named float/uint8 inputs in, a dict of named outputs back."""

    def __init__(self, path: Path, threads: int) -> None:
        self.path = path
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
            self.sess = ort.InferenceSession(
                str(path),
                opts,
                providers=["CPUExecutionProvider"],
                disabled_optimizers=DISABLED_OPTIMIZERS,
            )
        except Exception as e:  # onnxruntime raises its own untyped errors for bad files
            raise BundleError(
                f"{path} is not a loadable ONNX graph: {str(e).splitlines()[0]}"
            ) from None
        self.inputs = {i.name: i for i in self.sess.get_inputs()}
        self.outputs = [o.name for o in self.sess.get_outputs()]

    def __call__(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        res = self.sess.run(self.outputs, {k: feeds[k] for k in self.inputs})
        return dict(zip(self.outputs, res))


def slice_count(targets: int, threads: int) -> int:
    """How many slices :class:`SplitGraph` runs a batch of ``targets`` as: the largest count
    of at least 2, at most ``threads``, that divides the batch evenly (uneven slices leave a
    thread idle: 3 targets as 2 + 1 tracked at 0.84x of one call); 1 (whole) if none."""
    for k in range(min(threads, targets), 1, -1):
        if targets % k == 0:
            return k
    return 1


class SplitGraph:
    """One graph run on a batch of targets as equal slices at once.

    A target's rows never depend on another's, so the outputs are the same bits as one call.
    :func:`slice_count` slices, each with ``threads // slices`` intra-op threads; a batch
    that does not divide runs whole on ``whole``. Measured on 2 cores
    (benchmarks/split_cost.py, benchmarks/latency.py --split both): offline tracking gained
    no more than the run-to-run noise (0.97-1.12x for 2, 4 and 8 targets), but live, where
    the reader thread decodes on the same cores, 4 flies at 25 fps kept up far more often;
    so ``steptrack live`` splits (``LiveOptions.split``) and a :class:`~steptrack.Tracker`
    does not unless asked.
    """

    def __init__(self, whole: Graph, threads: int) -> None:
        self.whole, self.threads = whole, threads
        self._graphs: dict[int, Graph] = {threads: whole}
        self._pool: ThreadPoolExecutor | None = None
        self._pid = -1

    def _graph(self, threads: int) -> Graph:
        """The session with ``threads`` intra-op threads, loaded on first use."""
        if threads not in self._graphs:
            self._graphs[threads] = Graph(self.whole.path, threads)
        return self._graphs[threads]

    def _workers(self) -> ThreadPoolExecutor:
        """The helper threads, made on first use (and again in a forked child, which has
        none of its parent's threads)."""
        if self._pool is None or self._pid != os.getpid():
            self._pool = ThreadPoolExecutor(self.threads - 1, thread_name_prefix="steptrack-ort")
            self._pid = os.getpid()
        return self._pool

    def __call__(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        n = len(next(iter(feeds.values())))
        k = slice_count(n, self.threads)
        if k < 2:
            return self.whole(feeds)
        graph, pool = self._graph(self.threads // k), self._workers()
        m = n // k
        slices = [{name: v[i * m : (i + 1) * m] for name, v in feeds.items()} for i in range(k)]
        pending = [pool.submit(graph, part) for part in slices[1:]]
        first = graph(slices[0])  # this thread runs one slice itself
        outs = [first, *(f.result() for f in pending)]
        return {name: np.concatenate([o[name] for o in outs]) for name in first}


class OrtRunner:
    """The two bundle graphs behind the runner interface the Tracker uses; the runner's
    options are ``threads`` (onnxruntime threads, default :func:`default_threads`; the
    front ends check it: :func:`steptrack.checks.check_threads`), ``precision``
    (default: the bundle's) and ``split`` (several targets run as slices at once,
    :class:`SplitGraph`; off, the default: one call with ``threads`` threads)."""

    def __init__(
        self,
        bundle: Bundle,
        threads: int | None = None,
        precision: str | None = None,
        split: bool = False,
    ) -> None:
        self.spec = bundle.spec
        self.threads = threads or default_threads()
        self.precision = precision or bundle.spec.default_precision
        self.split = split and self.threads > 1
        self.memory_graph = Graph(bundle.graph("memory", self.precision), self.threads)
        self.frame_graph = Graph(bundle.graph("frame", self.precision), self.threads)
        self._memory: Graph | SplitGraph = self.memory_graph
        self._frame: Graph | SplitGraph = self.frame_graph
        if self.split:
            self._memory = SplitGraph(self.memory_graph, self.threads)
            self._frame = SplitGraph(self.frame_graph, self.threads)
        self.cache_names = [n for n in self.frame_graph.inputs if n != "crop"]
        missing = set(self.cache_names) - set(self.memory_graph.outputs)
        if missing:
            raise BundleError(f"bundle graphs do not fit together: frame graph needs {missing}")

    def memory(
        self, mem_feat: np.ndarray, mem_bom: np.ndarray, mem_bgm: np.ndarray
    ) -> dict[str, np.ndarray]:
        out = self._memory({"mem_feat": mem_feat, "mem_bom": mem_bom, "mem_bgm": mem_bgm})
        return {k: out[k] for k in self.cache_names}

    def frame(self, crops: np.ndarray, cache: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return self._frame({"crop": crops, **cache})

    def zero_cache(self, n: int) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for name in self.cache_names:
            shape = [n] + [int(d) for d in self.frame_graph.inputs[name].shape[1:]]
            out[name] = np.zeros(shape, dtype=np.float32)
        return out


def load_runner(
    bundle: Bundle,
    threads: int | None = None,
    precision: str | None = None,
    split: bool = False,
) -> OrtRunner:
    """A bundle's graphs loaded once and checked against its manifest (shapes, names).

    The result can be handed to any number of :class:`steptrack.Tracker` (one after another:
    a batch worker's videos, a live session's restarts).

    Raises:
        BundleError: a graph is missing, unloadable or does not match the manifest.
    """
    from .manifest import check_graphs

    runner = OrtRunner(bundle, threads=threads, precision=precision, split=split)
    check_graphs(
        bundle.spec,
        runner.memory_graph.sess,
        runner.frame_graph.sess,
        where=f"bundle {bundle.path}",
    )
    return runner


class RunnerCache:
    """Loaded runners by bundle folder, precision and thread count, kept while their graph
    files are unchanged; one process's models (``size`` of them; 0 keeps none)."""

    def __init__(self, size: int = 4) -> None:
        self.size = size
        self.loads = 0  # models loaded (not found here)
        self._runners: dict[tuple[object, ...], OrtRunner] = {}

    def get(
        self, bundle: Bundle, threads: int | None = None, precision: str | None = None
    ) -> OrtRunner:
        """The bundle's runner: a kept one, else loaded (:func:`load_runner`) and kept."""
        prec = precision or bundle.spec.default_precision
        stamps = [
            (st.st_size, st.st_mtime_ns)
            for st in (bundle.graph(k, prec).stat() for k in ("memory", "frame"))
        ]
        key = (str(bundle.path), prec, threads, tuple(stamps))
        runner = self._runners.get(key)
        if runner is not None and runner.spec == bundle.spec:
            return runner
        runner = load_runner(bundle, threads=threads, precision=prec)
        self.loads += 1
        if self.size:
            if len(self._runners) >= self.size:
                self._runners.clear()
            self._runners[key] = runner
        return runner
