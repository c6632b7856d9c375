"""Frame-graph cost of architecture and runtime variants, one change at a time.

    python benchmarks/variants.py [--threads 2] [--calls 40] [--json OUT]

Each variant is the shipped flies architecture with one setting changed, exported with
random weights (speed does not depend on the weights) and timed in onnxruntime: median ms
per frame-graph call for one target, plus GFLOP per call. The baseline is rerun in the same
process so the ratios are comparable on a noisy machine. Needs the [train] extra.
"""

from __future__ import annotations

import dataclasses
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from steptrack.export.network import NetConfig, StepNet
from steptrack.export.onnx_export import _export_graphs

sys.path.insert(0, str(Path(__file__).parent))
from _common import parser, write_json  # noqa: E402
from flops import graph_flops  # noqa: E402

BASE = NetConfig(num_keypoints=13)
VARIANTS: dict[str, dict] = {
    "baseline (d128, 2 layers, ffn 256, crop 224, towers 64)": {},
    "crop 192": {"crop_size": 192},
    "crop 256": {"crop_size": 256},
    "d_model 96": {"d_model": 96},
    "d_model 192": {"d_model": 192},
    "1 encoder layer": {"num_layers": 1},
    "3 encoder layers": {"num_layers": 3},
    "ffn 512": {"ffn_dim": 512},
    "towers 32": {"tower_width": 32},
    "towers 128": {"tower_width": 128},
    "gmsp x1 (no upsampling)": {"gmsp_upsample": 1},
}


def export_frame(cfg: NetConfig, path: Path) -> None:
    """Export ``cfg`` with random weights as the bundle exporter does; its frame graph to ``path``."""
    torch.manual_seed(0)
    net = StepNet(cfg, pretrained=False).eval()
    with tempfile.TemporaryDirectory() as tmp:
        _export_graphs(net, Path(tmp))
        shutil.move(Path(tmp) / "frame.onnx", path)


def time_graph(
    path: Path,
    threads: int,
    calls: int,
    targets: int = 1,
    opt_level=ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
) -> float:
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = opt_level
    s = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    feeds = {}
    for i in s.get_inputs():
        shape = [targets if not isinstance(v, int) else v for v in i.shape]
        feeds[i.name] = (
            np.random.default_rng(0).integers(0, 255, shape).astype(np.uint8)
            if "uint8" in i.type
            else np.random.default_rng(0).standard_normal(shape).astype(np.float32)
        )
    for _ in range(5):
        s.run(None, feeds)
    ts = []
    for _ in range(calls):
        t = time.perf_counter()
        s.run(None, feeds)
        ts.append(time.perf_counter() - t)
    return 1000 * statistics.median(ts)


def main(argv=None) -> int:
    p = parser(__doc__)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--calls", type=int, default=40)
    a = p.parse_args(argv)
    rows = {}
    with tempfile.TemporaryDirectory() as td:
        base_path = Path(td) / "base.onnx"
        export_frame(BASE, base_path)
        for name, change in VARIANTS.items():
            cfg = dataclasses.replace(BASE, **change)
            path = base_path if not change else Path(td) / "v.onnx"
            if change:
                export_frame(cfg, path)
            ms = time_graph(path, a.threads, a.calls)
            base_ms = time_graph(base_path, a.threads, a.calls)  # same-run baseline
            rows[name] = {
                "ms": ms,
                "baseline_ms": base_ms,
                "ratio": ms / base_ms,
                "gflop": graph_flops(path)["total"] / 1e9,
            }
            print(
                f"{name:55s} {ms:6.2f} ms  (baseline {base_ms:5.2f} ms, x{ms / base_ms:.2f}) "
                f"{rows[name]['gflop']:.2f} GFLOP"
            )
        # Runtime settings on the baseline graph.
        for name, kw in {
            "threads 1": {"threads": 1},
            "threads 2": {"threads": 2},
            "no graph optimisation (no constant folding / fusion)": {
                "threads": a.threads,
                "opt_level": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
            },
            "2 targets in one call": {"threads": a.threads, "targets": 2},
        }.items():
            ms = time_graph(base_path, calls=a.calls, **kw)
            base_ms = time_graph(base_path, a.threads, a.calls)
            rows[name] = {"ms": ms, "baseline_ms": base_ms, "ratio": ms / base_ms}
            print(f"{name:55s} {ms:6.2f} ms  (baseline {base_ms:5.2f} ms, x{ms / base_ms:.2f})")
    write_json(a.json, {"threads": a.threads, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
