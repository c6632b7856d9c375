"""What each target costs the tracker per frame: 1, 2, 4 and 8 targets on the same frames.

    python benchmarks/target_cost.py [--frames N] [--rounds R] [--threads N] [--profile N]
                                     [--baseline REV [--pairs P]] [--json OUT]

Frames: the four-fly clip of the training frames (benchmarks/groups_clip.py) beside itself
30 frames later (2048 x 1024, eight flies; boxes from the labels), decoded up front. N
targets track the first N flies on the same frames, so only the target count changes.
Each round tracks every count once (in the order 1, 2, 4, 8) after a warm-up round;
figures are medians over rounds. A frame's time is split into the tracker's stages
(:class:`steptrack.tracking.state.Stats`): crop (sampling the crops), frame graph,
memory graph, and postprocess (decode, close-contact claims, collisions, drift, update
rule); ``python`` is the step's wall time less the two graph calls. The marginal cost
of a target is the least-squares slope of ms per frame over the target count. ``cpu`` is
the process's CPU time per frame (all threads), which a loaded machine disturbs less than
wall time.
``--chunks``: instead, the frame graph alone on N crops in one call against the same
crops in calls of fewer (4, 2, 1), alternating call by call: does one batched call for
every crop pay on this CPU's caches?
``--stages``: instead, the two per-target stages this script's changes touched, old way
against new, alternating in one process on real frame-graph outputs (8 flies, 10 frames):
decoding (``decode_target`` per target vs ``decode_targets`` once) and sampling the crops
(``warp_crop`` per crop then ``np.stack`` vs straight into the batch).
``--baseline REV``: the same measurement of the tracker at git revision REV (its
``runtime/`` checked out into a temporary folder as ``steptrack``) and of this tree, each
in its own process, alternating (new, old, old, new, ...) for ``--pairs`` pairs; the
ratios new/old per target count and stage are taken pair by pair, then their median.
``--profile N``: also a cProfile of N targets (its top functions by own time, outside
the graphs), in a separate pass not counted in the timings. The machine's load average
is recorded before and after: timings on a shared machine move with it.
"""

from __future__ import annotations

import cProfile
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import steptrack
from _common import machine, parser, write_json
from steptrack.model.session import load_runner
from steptrack.tracking.tracker import Tracker

COUNTS = (1, 2, 4, 8)
OFFSET = 30  # the right half's frames, later in the clip


def eight_flies(n_frames: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames of eight flies (the four-fly clip beside itself) and their first xywh boxes."""
    import groups_clip as G

    split = G.SPLITS["train"]
    four = []
    for f in G.frames(split):
        four.append(f)
        if len(four) >= n_frames + OFFSET:
            break
    w = four[0].shape[1]
    frames = [np.hstack([four[k], four[k + OFFSET]]) for k in range(n_frames)]
    b = G.boxes(G.keypoints(split))
    first = np.concatenate([b[0], b[OFFSET] + np.array([w, 0, w, 0])])
    return frames, np.concatenate([first[:, :2], first[:, 2:] - first[:, :2]], axis=1)


def stage_times(runner, frames, boxes) -> dict[str, float]:
    """ms per frame of one pass after init, in total and by stage (init's own graph passes
    are in the stats too: they are taken out)."""
    tr = Tracker(runner)
    tr.init(frames[0], boxes)
    init_times = dict(tr.stats.times)
    t0, c0 = time.perf_counter(), time.process_time()
    for f in frames[1:]:
        tr.step(f)
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = len(frames) - 1
    out = {k: 1000 * (v - init_times[k]) / n for k, v in tr.stats.times.items()}
    out["total"] = 1000 * total / n
    out["cpu"] = 1000 * cpu / n
    out["python"] = out["total"] - out["frame_graph"] - out["memory_graph"]
    out["search_frames"] = float(tr.stats.search_frames)  # steps with a target lost
    out["memory_updates_per_frame"] = tr.stats.memory_target_updates / n
    return out


def slope(xs, ys) -> float:
    """Least-squares slope of ys over xs."""
    return float(np.polyfit(np.asarray(xs, float), np.asarray(ys, float), 1)[0])


def profile(runner, frames, boxes, top: int = 25) -> list[dict]:
    """The top functions by own time of one pass (cProfile), graph calls included as such."""
    pr = cProfile.Profile()
    pr.enable()
    stage_times(runner, frames, boxes)
    pr.disable()
    st = pstats.Stats(pr)
    rows = []
    n = len(frames) - 1
    for (file, line, fn), (_cc, nc, tt, ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        rows.append(
            {
                "function": f"{os.path.basename(file)}:{line}:{fn}",
                "calls_per_frame": nc / n,
                "own_ms_per_frame": 1000 * tt / n,
                "cum_ms_per_frame": 1000 * ct / n,
            }
        )
    rows.sort(key=lambda r: -r["own_ms_per_frame"])
    return rows[:top]


RATIO_KEYS = ("total", "cpu", "frame_graph", "python", "crop", "postprocess")


def baseline_tree(rev: str, folder: Path) -> Path:
    """``runtime/`` of git revision ``rev`` as an importable ``steptrack`` under ``folder``."""
    root = Path(__file__).resolve().parents[1]
    tar = subprocess.run(
        ["git", "-C", str(root), "archive", rev, "runtime"], capture_output=True, check=True
    ).stdout
    folder.mkdir(parents=True)
    subprocess.run(["tar", "-x", "-C", str(folder)], input=tar, check=True)
    (folder / "runtime").rename(folder / "steptrack")
    return folder


def paired(a, rev: str) -> dict:
    """New against old (``rev``), each pass in its own process, alternating; ratios new/old."""
    args = ["--frames", str(a.frames), "--rounds", str(a.rounds), "--threads", str(a.threads),
            "--model", a.model, "--counts", *map(str, a.counts)]  # fmt: skip
    passes: dict[str, list[dict]] = {"new": [], "old": []}
    with tempfile.TemporaryDirectory() as tmp:
        old = baseline_tree(rev, Path(tmp) / "old")
        for i in range(a.pairs):
            for side in ("new", "old") if i % 2 == 0 else ("old", "new"):
                out = Path(tmp) / f"{side}{i}.json"
                env = dict(os.environ)
                if side == "old":
                    env["PYTHONPATH"] = str(old) + os.pathsep + env.get("PYTHONPATH", "")
                subprocess.run(
                    [sys.executable, __file__, *args, "--json", str(out)], env=env, check=True
                )
                passes[side].append(json.loads(out.read_text()))
                print(f"pair {i} {side}: done", file=sys.stderr, flush=True)
    ratios = {
        str(n): {
            k: round(
                statistics.median(
                    new["ms_per_frame"][str(n)][k] / old["ms_per_frame"][str(n)][k]
                    for new, old in zip(passes["new"], passes["old"])
                ),
                3,
            )
            for k in RATIO_KEYS
        }
        for n in a.counts
    }
    return {
        "baseline": rev,
        "pairs": a.pairs,
        "ratio_new_over_old": ratios,
        "summary": {side: summarise(ps) for side, ps in passes.items()},
        "passes": passes,
    }


def summarise(passes: list[dict]) -> dict:
    """Median over passes of ms per frame (by target count and stage) and of the marginal ms."""
    counts = list(passes[0]["ms_per_frame"])
    keys = list(passes[0]["ms_per_frame"][counts[0]])
    return {
        "ms_per_frame": {
            n: {
                k: round(statistics.median(p["ms_per_frame"][n][k] for p in passes), 3)
                for k in keys
            }
            for n in counts
        },
        "marginal_ms_per_target": {
            k: round(statistics.median(p["marginal_ms_per_target"][k] for p in passes), 3)
            for k in passes[0]["marginal_ms_per_target"]
        },
    }


def chunk_ratios(runner, reps: int = 12) -> dict:
    """ms of the frame graph on N crops in calls of ``chunk`` crops, and the ratio to one call."""
    inp = [int(d) for d in runner.frame_graph.inputs["crop"].shape[1:]]
    rng = np.random.default_rng(0)
    crops = rng.uniform(0, 255, (8, *inp)).astype(np.float32)
    cache = {
        k: rng.normal(size=v.shape).astype(np.float32) for k, v in runner.zero_cache(8).items()
    }

    def run(n: int, chunk: int) -> float:
        t0 = time.perf_counter()
        for i in range(0, n, chunk):
            runner.frame(
                crops[i : min(n, i + chunk)],
                {k: v[i : min(n, i + chunk)] for k, v in cache.items()},
            )
        return 1000 * (time.perf_counter() - t0)

    out = {}
    for n, chunks in ((4, [4, 2, 1]), (8, [8, 4, 2, 1])):
        ms: dict[int, list[float]] = {c: [] for c in chunks}
        for rep in range(reps):
            for c in chunks[rep % len(chunks) :] + chunks[: rep % len(chunks)]:
                ms[c].append(run(n, c))
        out[str(n)] = {
            str(c): {
                "ms": round(statistics.median(ms[c]), 2),
                "ratio_to_one_call": round(
                    statistics.median(a / b for a, b in zip(ms[c], ms[n])), 3
                ),
            }
            for c in chunks
        }
    return out


def stage_ratios(runner, frames, boxes, reps: int = 30) -> dict:
    """Old vs new decoding and crop sampling on real outputs, ms per frame and new/old."""
    from steptrack.geometry import warp_crop
    from steptrack.tracking.crops import crowded, plan_crop
    from steptrack.tracking.step import decode_target, decode_targets

    tr = Tracker(runner)
    tr.init(frames[0], boxes)
    g, cfg = tr.spec.geometry, tr.config
    seen = []  # (frame, crops, outputs) of the tracked frames
    for f in frames[1:11]:
        crops = [plan_crop(st, None, g, cfg, c) for st, c in zip(tr.states, crowded(tr.states))]
        seen.append((f, crops, tr._frame(f, crops)))
        tr.step(f)
    border = tr._border

    def old_decode(n):
        for _, crops, out in seen:
            [decode_target(out, i, c, g) for i, c in enumerate(crops[:n])]

    def new_decode(n):
        for _, crops, out in seen:
            decode_targets(out, crops[:n], g, [None] * n)

    def old_crop(n):
        for f, crops, _ in seen:
            np.stack([warp_crop(f, c, border) for c in crops[:n]])

    def new_crop(n):
        for f, crops, _ in seen:
            batch = np.empty((n, g.crop_size, g.crop_size, 3), np.float32)
            for c, dst in zip(crops[:n], batch):
                warp_crop(f, c, border, out=dst)

    def ms(fn, n) -> float:
        t0 = time.perf_counter()
        fn(n)
        return 1000 * (time.perf_counter() - t0) / len(seen)

    out: dict = {}
    for n in COUNTS:
        row = {}
        for name, old, new in (("decode", old_decode, new_decode), ("crop", old_crop, new_crop)):
            a, b = [], []
            for rep in range(reps):
                for fn, acc in ((old, a), (new, b)) if rep % 2 == 0 else ((new, b), (old, a)):
                    acc.append(ms(fn, n))
            row[name] = {
                "old_ms": round(statistics.median(a), 3),
                "new_ms": round(statistics.median(b), 3),
                "ratio_new_over_old": round(statistics.median(y / x for x, y in zip(a, b)), 3),
            }
        out[str(n)] = row
    return out


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--model", default="flies")
    p.add_argument("--frames", type=int, default=60, help="frames per pass (one is init)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--counts", type=int, nargs="+", default=list(COUNTS), choices=COUNTS)
    p.add_argument("--profile", type=int, default=0, metavar="N", help="cProfile N targets")
    p.add_argument("--baseline", metavar="REV", help="also time the tracker of git revision REV")
    p.add_argument("--pairs", type=int, default=3, help="new/old process pairs (--baseline)")
    p.add_argument("--chunks", action="store_true", help="one frame-graph call vs several")
    p.add_argument("--stages", action="store_true", help="old vs new decoding and crops")
    a = p.parse_args()
    if a.baseline:
        load0 = os.getloadavg()
        res = paired(a, a.baseline)
        res["loadavg_before"] = [round(v, 2) for v in load0]
        res["loadavg_after"] = [round(v, 2) for v in os.getloadavg()]
        res["machine"] = machine()
        write_json(a.json, res)
        print(f"load average {res['loadavg_before']} -> {res['loadavg_after']} (shared machine)")
        print("targets | " + " | ".join(RATIO_KEYS) + "   (new/old, median of pairs)")
        for n, r in res["ratio_new_over_old"].items():
            print(f"{n:>7} | " + " | ".join(f"{r[k]:.3f}" for k in RATIO_KEYS))
        return 0
    if a.chunks:
        runner = load_runner(steptrack.load(a.model), threads=a.threads)
        load0 = os.getloadavg()
        res = {"machine": machine(), "model": a.model, "threads": a.threads,
               "loadavg_before": [round(v, 2) for v in load0], "chunks": chunk_ratios(runner)}  # fmt: skip
        res["loadavg_after"] = [round(v, 2) for v in os.getloadavg()]
        write_json(a.json, res)
        for n, r in res["chunks"].items():
            print(
                f"{n} crops: "
                + ", ".join(f"calls of {c}: {v['ratio_to_one_call']:.3f}x" for c, v in r.items())
            )
        return 0
    frames, boxes = eight_flies(a.frames)
    runner = load_runner(steptrack.load(a.model), threads=a.threads)
    load0 = os.getloadavg()
    if a.stages:
        res = {"machine": machine(), "model": a.model, "loadavg_before": [round(v, 2) for v in load0],
               "stages": stage_ratios(runner, frames, boxes)}  # fmt: skip
        res["loadavg_after"] = [round(v, 2) for v in os.getloadavg()]
        write_json(a.json, res)
        for n, r in res["stages"].items():
            print(f"{n} targets: " + ", ".join(f"{k} {v['old_ms']:.3f} -> {v['new_ms']:.3f} ms "
                                               f"({v['ratio_new_over_old']:.3f}x)" for k, v in r.items()))  # fmt: skip
        return 0
    stage_times(runner, frames[:10], boxes)  # warm-up
    runs: dict[int, list[dict[str, float]]] = {n: [] for n in a.counts}
    for _ in range(a.rounds):
        for n in a.counts:
            runs[n].append(stage_times(runner, frames, boxes[:n]))
    med = {n: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for n, rs in runs.items()}
    out = {
        "machine": machine(),
        "model": a.model,
        "frames": a.frames,
        "rounds": a.rounds,
        "threads": a.threads,
        "loadavg_before": [round(v, 2) for v in load0],
        "ms_per_frame": {str(n): {k: round(v, 3) for k, v in m.items()} for n, m in med.items()},
        "marginal_ms_per_target": {
            k: round(slope(list(med), [m[k] for m in med.values()]), 3)
            for k in (
                "total",
                "cpu",
                "frame_graph",
                "python",
                "crop",
                "postprocess",
                "memory_graph",
            )
        },
    }
    if a.profile:
        out["profile"] = {"targets": a.profile, "top": profile(runner, frames, boxes[: a.profile])}
    out["loadavg_after"] = [round(v, 2) for v in os.getloadavg()]
    write_json(a.json, out)
    print(f"load average {out['loadavg_before']} -> {out['loadavg_after']} (shared machine)")
    print("targets | total | frame graph | memory graph | crop | postprocess | python  (ms/frame)")
    for n, m in med.items():
        print(
            f"{n:7d} | {m['total']:5.1f} | {m['frame_graph']:11.1f} | {m['memory_graph']:12.1f} | "
            f"{m['crop']:4.2f} | {m['postprocess']:11.2f} | {m['python']:6.2f}"
        )
    mg = out["marginal_ms_per_target"]
    print("marginal ms per target: " + ", ".join(f"{k} {v}" for k, v in mg.items()))
    for r in out.get("profile", {}).get("top", [])[:15]:
        print(
            f"  {r['own_ms_per_frame']:7.2f} ms own  {r['calls_per_frame']:7.1f}/frame  {r['function']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
