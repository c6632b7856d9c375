"""Where a bundle's frame graph spends its time: onnxruntime's op profile and session options.

    python benchmarks/graph_profile.py [--model flies] [--targets 1] [--calls 40]
                                       [--threads 2] [--json OUT]

Op profile: onnxruntime's own profiler over ``--calls`` frame-graph calls, node times summed
by op type (share of the total) and the ten slowest nodes. Session options: the shipped
settings (runtime/model/session.py) against one change each, every variant called in turn on the
same inputs (round robin, so a shared machine's load hits all alike); medians of ms per call
and their ratio to the shipped settings.
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import onnxruntime as ort
import steptrack
from _common import machine, parser, write_json

ALL = ort.GraphOptimizationLevel.ORT_ENABLE_ALL


def options(threads: int, **change) -> ort.SessionOptions:
    """The shipped session options (runtime/model/session.py Graph), with ``change`` applied."""
    o = ort.SessionOptions()
    o.intra_op_num_threads = change.get("n_threads", threads)
    o.inter_op_num_threads = 1
    o.execution_mode = change.get("mode", ort.ExecutionMode.ORT_SEQUENTIAL)
    o.graph_optimization_level = change.get("level", ALL)
    o.enable_mem_pattern = change.get("mem_pattern", True)
    o.enable_cpu_mem_arena = change.get("arena", True)
    o.log_severity_level = 3
    o.add_session_config_entry("session.intra_op.allow_spinning", change.get("spin", "0"))
    return o


def feeds_for(sess: ort.InferenceSession, targets: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random inputs of the graph's shapes with ``targets`` rows (uint8 crops, float cache)."""
    rng = np.random.default_rng(seed)
    out = {}
    for i in sess.get_inputs():
        shape = [targets if not isinstance(d, int) else d for d in i.shape]
        if "uint8" in i.type:
            out[i.name] = rng.integers(0, 256, shape, dtype=np.uint8)
        else:
            out[i.name] = rng.normal(0, 0.5, shape).astype(np.float32)
    return out


def op_profile(path: Path, feeds: dict, threads: int, calls: int) -> dict:
    """Node time by op type (ms per call, share) and the slowest nodes, from ORT's profiler."""
    o = options(threads)
    o.enable_profiling = True
    with tempfile.TemporaryDirectory() as tmp:
        o.profile_file_prefix = str(Path(tmp) / "prof")
        sess = ort.InferenceSession(str(path), o, providers=["CPUExecutionProvider"])
        for _ in range(calls + 3):
            sess.run(None, feeds)
        events = json.loads(Path(sess.end_profiling()).read_text())
    by_op: dict[str, float] = defaultdict(float)
    by_node: dict[str, float] = defaultdict(float)
    node_op: dict[str, str] = {}
    for e in events:
        if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time"):
            continue
        op = e.get("args", {}).get("op_name", "?")
        by_op[op] += e["dur"]
        name = e["name"][: -len("_kernel_time")]
        by_node[name] += e["dur"]
        node_op[name] = op
    n = calls + 3
    total = sum(by_op.values())
    return {
        "calls": n,
        "node_ms_per_call": total / n / 1000,
        "by_op": {
            k: {"ms": v / n / 1000, "share": v / total}
            for k, v in sorted(by_op.items(), key=lambda kv: -kv[1])
        },
        "slowest_nodes": [
            {"node": k, "op": node_op[k], "ms": v / n / 1000}
            for k, v in sorted(by_node.items(), key=lambda kv: -kv[1])[:10]
        ],
    }


def variants(threads: int, tmp: Path) -> dict[str, ort.SessionOptions | tuple]:
    """Shipped settings and one change each (a saved optimised graph is loaded unoptimised)."""
    basic = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    return {
        "shipped (ORT_ENABLE_ALL, sequential, no spinning)": options(threads),
        "ORT_ENABLE_EXTENDED": options(
            threads, level=ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
        ),
        "ORT_ENABLE_BASIC": options(threads, level=basic),
        "no memory pattern": options(threads, mem_pattern=False),
        "no CPU memory arena": options(threads, arena=False),
        "parallel execution mode": options(threads, mode=ort.ExecutionMode.ORT_PARALLEL),
        "spinning threads": options(threads, spin="1"),
        f"{1 if threads > 1 else 2} thread(s)": options(threads, n_threads=1 if threads > 1 else 2),
        "saved optimised graph": ("saved", tmp / "opt.onnx"),
    }


def time_variants(path: Path, targets: int, threads: int, calls: int) -> dict:
    """Median ms per call of each variant, called round robin, and ratio to the shipped one."""
    with tempfile.TemporaryDirectory() as tmp:
        sessions = {}
        for name, o in variants(threads, Path(tmp)).items():
            if isinstance(o, tuple):  # optimise once, save, load with optimisation off
                so = options(threads)
                so.optimized_model_filepath = str(o[1])
                ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
                o = options(threads, level=ort.GraphOptimizationLevel.ORT_DISABLE_ALL)
                sessions[name] = ort.InferenceSession(
                    str(Path(tmp) / "opt.onnx"), o, providers=["CPUExecutionProvider"]
                )
                continue
            sessions[name] = ort.InferenceSession(str(path), o, providers=["CPUExecutionProvider"])
        feeds = feeds_for(next(iter(sessions.values())), targets)
        ms: dict[str, list[float]] = {k: [] for k in sessions}
        for _ in range(3):
            for s in sessions.values():
                s.run(None, feeds)
        for i in range(calls):
            order = list(sessions.items())
            for name, s in order if i % 2 == 0 else order[::-1]:
                t = time.perf_counter()
                s.run(None, feeds)
                ms[name].append(1000 * (time.perf_counter() - t))
    base = statistics.median(next(iter(ms.values())))
    return {
        k: {"ms": statistics.median(v), "ratio": statistics.median(v) / base} for k, v in ms.items()
    }


def main(argv=None) -> int:
    p = parser(__doc__)
    p.add_argument("--model", default=steptrack.DEFAULT_MODEL)
    p.add_argument("--targets", type=int, default=1)
    p.add_argument("--calls", type=int, default=40)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    bundle = steptrack.load(a.model)
    path = Path(bundle.graph("frame", bundle.spec.default_precision))
    sess = ort.InferenceSession(str(path), options(a.threads), providers=["CPUExecutionProvider"])
    prof = op_profile(path, feeds_for(sess, a.targets), a.threads, a.calls)
    print(
        f"{bundle.spec.name} ({bundle.path}) frame graph, {a.targets} target(s), "
        f"{a.threads} threads: {prof['node_ms_per_call']:.2f} ms of node time per call"
    )
    for op, r in list(prof["by_op"].items())[:12]:
        print(f"  {op:24s} {r['ms']:7.2f} ms  {100 * r['share']:5.1f}%")
    sys.stdout.flush()
    opts = time_variants(path, a.targets, a.threads, a.calls)
    for name, r in opts.items():
        print(f"  {name:52s} {r['ms']:7.2f} ms/call  x{r['ratio']:.3f}")
    write_json(
        a.json,
        {
            "model": str(bundle.path),
            "targets": a.targets,
            "threads": a.threads,
            **machine(),
            "profile": prof,
            "session_options": opts,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
