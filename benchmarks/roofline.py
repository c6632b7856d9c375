"""How far a bundle's graphs are from this CPU's limit: FLOPs per call, achieved GFLOP/s, peak.

    python benchmarks/roofline.py [--model flies] [--targets 1 2] [--calls 30] [--threads 2]
                                  [--json OUT]

FLOPs per call come from benchmarks/flops.py (Conv, ConvTranspose, MatMul, Gemm; a floor).
Each graph is timed on random inputs of its shapes (median ms of ``--calls`` calls, shipped
session options). The fp32 peak is cores x clock x FLOPs per cycle per core: the clock is
the one /proc/cpuinfo reports while a dense matrix product runs, the FLOPs per cycle follow
from the CPU's vector units (2 FMA pipes x 8 fp32 lanes x 2 with AVX2, x 16 lanes with
AVX-512); a large NumPy float32 matrix product gives what BLAS reaches on the same cores.
"""

from __future__ import annotations

import os
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import steptrack
from _common import machine, parser, write_json
from flops import graph_flops
from graph_profile import feeds_for, options


def cpu_flags() -> set[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def flops_per_cycle(flags: set[str]) -> int:
    """fp32 FLOPs per cycle per core: 2 FMA pipes x lanes x 2 (multiply + add)."""
    lanes = 16 if "avx512f" in flags else 8 if "avx2" in flags and "fma" in flags else 4
    return 2 * lanes * 2


def clock_mhz() -> float | None:
    """Mean of the cores' current clocks in /proc/cpuinfo (None where it is not reported)."""
    try:
        mhz = [
            float(line.split(":")[1])
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("cpu MHz")
        ]
    except (OSError, ValueError):
        return None
    return sum(mhz) / len(mhz) if mhz else None


def blas_gflops(n: int = 1536, repeats: int = 5) -> tuple[float, float | None]:
    """Best GFLOP/s of an n x n float32 matrix product, and the clock read while it ran."""
    rng = np.random.default_rng(0)
    a, b = rng.random((n, n), np.float32), rng.random((n, n), np.float32)
    a @ b
    seen: list[float] = []
    done = threading.Event()

    def watch():
        while not done.wait(0.05):
            mhz = clock_mhz()
            if mhz:
                seen.append(mhz)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    done.set()
    t.join()
    return 2.0 * n**3 / best / 1e9, (statistics.median(seen) if seen else clock_mhz())


def graph_ms(path: Path, targets: int, threads: int, calls: int) -> float:
    sess = ort.InferenceSession(str(path), options(threads), providers=["CPUExecutionProvider"])
    feeds = feeds_for(sess, targets)
    for _ in range(3):
        sess.run(None, feeds)
    ms = []
    for _ in range(calls):
        t0 = time.perf_counter()
        sess.run(None, feeds)
        ms.append(1000 * (time.perf_counter() - t0))
    return statistics.median(ms)


def main(argv=None) -> int:
    p = parser(__doc__)
    p.add_argument("--model", default=steptrack.DEFAULT_MODEL)
    p.add_argument("--targets", type=int, nargs="+", default=[1, 2])
    p.add_argument("--calls", type=int, default=30)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(argv)
    bundle = steptrack.load(a.model)
    cores = min(a.threads, os.cpu_count() or 1)
    blas, mhz = blas_gflops()
    fpc = flops_per_cycle(cpu_flags())
    peak = cores * (mhz or 0.0) / 1000 * fpc
    print(
        f"cpu {machine()['cpu']}: {cores} cores x {mhz or float('nan'):.0f} MHz x {fpc} "
        f"FLOP/cycle = {peak:.1f} GFLOP/s fp32 peak; NumPy sgemm reaches {blas:.1f} GFLOP/s"
    )
    rows = []
    for graph in ("frame", "memory"):
        path = Path(bundle.graph(graph, bundle.spec.default_precision))
        for n in a.targets:
            gflop = graph_flops(path, n)["total"] / 1e9
            ms = graph_ms(path, n, a.threads, a.calls)
            r = {
                "graph": graph,
                "targets": n,
                "gflop_per_call": gflop,
                "ms_per_call": ms,
                "gflops_per_s": gflop / ms * 1000,
                "share_of_peak": gflop / ms * 1000 / peak if peak else None,
            }
            rows.append(r)
            print(
                f"{graph:6s} graph, {n} target(s): {gflop:.3f} GFLOP/call, {ms:.2f} ms/call, "
                f"{r['gflops_per_s']:.1f} GFLOP/s"
                + (f" ({100 * r['share_of_peak']:.0f}% of peak)" if peak else ""),
                flush=True,
            )
    write_json(
        a.json,
        {
            "model": str(bundle.path),
            "threads": a.threads,
            **machine(),
            "clock_mhz": mhz,
            "flops_per_cycle_per_core": fpc,
            "cores": cores,
            "peak_gflops": peak,
            "numpy_sgemm_gflops": blas,
            "graphs": rows,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
