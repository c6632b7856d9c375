"""Frame-graph cost of architecture and runtime variants, one change at a time.

    python benchmarks/variants.py [--threads 2] [--calls 40] [--json OUT]
    python benchmarks/variants.py --base shipped --targets 4 [--json OUT]

Each variant is a base architecture with one setting changed, exported with random weights
(speed does not depend on the weights) and timed in onnxruntime: median ms per frame-graph
call for ``--targets`` targets, plus GFLOP per call and target. The baseline is rerun right
after each variant, so the ratios are comparable on a noisy machine. ``--base v3`` (the
default) is the architecture of the early bundles (crop 224, two encoder layers, keypoints
at stride 16) with its variants and runtime settings; ``--base shipped`` is the shipped
``flies`` bundle's architecture (its checkpoint's NetConfig) with the leaner variants a
faster student could take (smaller crops, narrower towers, no upsampled GMSP, no stride-8
keypoint path, and their combination): what each would give before any training, i.e. the
ceiling of its speed-up. Needs the [train] extra.
"""

from __future__ import annotations

import dataclasses
import os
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
from _common import machine, parser, write_json  # noqa: E402
from flops import graph_flops  # noqa: E402

BASE = NetConfig(num_keypoints=13)
LEANEST = {"crop_size": 160, "kp_tower_width": 32, "gmsp_upsample": 1}
LEAN: dict[str, dict] = {
    "shipped": {},
    "crop 176": {"crop_size": 176},
    "crop 160": {"crop_size": 160},
    "keypoint towers 48": {"kp_tower_width": 48},
    "keypoint towers 32": {"kp_tower_width": 32},
    "box towers 32": {"tower_width": 32, "kp_tower_width": 64},  # kp 0 would follow it
    "GMSP x1 (no upsampling)": {"gmsp_upsample": 1},
    "keypoints at stride 16 (no stride-8 path)": {"kp_stride": 16},
    "crop 160 + keypoint towers 32 + GMSP x1": LEANEST,
    "the same + box towers 32": {**LEANEST, "tower_width": 32},
    "the same + keypoints at stride 16": {**LEANEST, "tower_width": 32, "kp_stride": 16},
}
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


def shipped_config() -> NetConfig:
    """The shipped ``flies`` bundle's architecture: its checkpoint's NetConfig (model.json)."""
    import json

    import steptrack

    manifest = json.loads((steptrack.load("flies").path / "model.json").read_text())
    model = manifest["provenance"]["config"]["model"]
    names = {f.name for f in dataclasses.fields(NetConfig)}
    return NetConfig(**{k: v for k, v in model.items() if k in names})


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
    p.add_argument("--base", choices=["v3", "shipped"], default="v3")
    p.add_argument("--targets", type=int, default=1, help="targets per frame-graph call")
    a = p.parse_args(argv)
    base, variants = (BASE, VARIANTS) if a.base == "v3" else (shipped_config(), LEAN)
    rows, load_before = {}, os.getloadavg()
    with tempfile.TemporaryDirectory() as td:
        base_path = Path(td) / "base.onnx"
        export_frame(base, base_path)
        for name, change in variants.items():
            cfg = dataclasses.replace(base, **change)
            path = base_path if not change else Path(td) / "v.onnx"
            if change:
                export_frame(cfg, path)
            ms = time_graph(path, a.threads, a.calls, a.targets)
            base_ms = time_graph(base_path, a.threads, a.calls, a.targets)  # same-run baseline
            rows[name] = {
                "ms": ms,
                "baseline_ms": base_ms,
                "ratio": ms / base_ms,
                "gflop": graph_flops(path)["total"] / 1e9,
                "change": change,
            }
            print(
                f"{name:55s} {ms:6.2f} ms  (baseline {base_ms:5.2f} ms, x{ms / base_ms:.2f}) "
                f"{rows[name]['gflop']:.2f} GFLOP",
                flush=True,
            )
        if a.base == "shipped":
            write_json(a.json, {"machine": machine(), "threads": a.threads, "targets": a.targets,
                                "base": a.base, "config": dataclasses.asdict(base),
                                "load_before": load_before, "load_after": os.getloadavg(),
                                "rows": rows})  # fmt: skip
            return 0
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
