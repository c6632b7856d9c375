"""What tracking speed to expect on this machine: FPS and T_100 for a steptrack bundle.

    python benchmarks/fps.py [--model NAME_OR_DIR] [--video PATH] [--frames N] [--targets N]
                             [--threads N] [--precision fp32 [int8]] [--repeats R] [--full]
                             [--json OUT]

Frames are decoded up front (decode is timed separately), the tracker is warmed up, and each
variant runs --repeats times; reported numbers are medians over repeats, one line per
section as soon as it is measured. The default run (a minute or two on 2 cores):
  cached     one target, memory graph only on memory updates (the shipped path)
  batched    N targets through one batched tracker (frames/s; per-target = x N)
  GFLOP      per graph call, and the frame graph's achieved GFLOP/s
--full adds the long sections, all in one process run so they can be compared as ratios:
  full       one target, memory graph rerun on every frame (the same results, slower)
  sequential N targets as N single-target trackers stepped one after another
  reacquire  N targets batched with re-acquisition (and close-contact claims) on vs off,
             stepped side by side frame by frame, on a clip where nobody is lost (the FPS
             ratio on/off should be ~1: median over passes);
             then the last target's animal painted out after the first frame, so it is
             lost and searching on every frame: ms per lost frame vs a normal frame
  reader     (with --video) decode + track with and without the reader thread
Without --video, synthetic 1024x1024 frames with moving bright ellipses are used.
"""

from __future__ import annotations

import statistics
import sys
import time

import cv2
import numpy as np
import steptrack
from _common import machine, parse_boxes, parser, write_json
from steptrack.tracker import Tracker, TrackerConfig


def synthetic_frames(n: int, targets: int, size: int = 1024, seed: int = 0):
    """Dark frames with bright ellipses drifting smoothly; returns frames and first boxes."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(200, size - 200, (targets, 2))
    vel = rng.normal(0, 2.0, (targets, 2))
    frames = []
    for t in range(n):
        f = np.full((size, size, 3), 8, np.uint8)
        for c in start + vel * t:
            cv2.ellipse(f, (int(c[0]), int(c[1])), (40, 22), (t * 2) % 360, 0, 360,
                        (200, 200, 200), -1)
        frames.append(f)
    boxes = np.array([[c[0] - 50, c[1] - 50, 100, 100] for c in start])
    return frames, boxes


def video_frames(path: str, n: int, start: int = 0):
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        sys.exit(f"fps.py: cannot open video {path}")
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    frames, times = [], []
    for _ in range(n):
        t = time.perf_counter()
        ok, f = cap.read()
        if not ok:
            break
        times.append(time.perf_counter() - t)
        frames.append(f)
    cap.release()
    return frames, float(np.median(times)) if times else float("nan")


def run_tracker(bundle, frames, boxes, threads, precision, full=False, reacquire=True,
                trace=None):
    """One pass: init on frame 0, step through the rest; returns (seconds for steps, stats).

    ``reacquire=False`` turns re-acquisition and close-contact claims off; ``trace`` (a
    list) receives each frame's FrameResult.
    """
    tr = Tracker(bundle, threads=threads, precision=precision,
                 config=TrackerConfig.from_spec(bundle.spec, full_recompute=full,
                                                reacquire=reacquire, claims=reacquire))
    res = tr.init(frames[0], boxes)
    if trace is not None:
        trace.append(res)
    t = time.perf_counter()
    for f in frames[1:]:
        res = tr.step(f)
        if trace is not None:
            trace.append(res)
    return time.perf_counter() - t, tr.stats


def paint_out(frames, results, target: int, color) -> list:
    """Frames with one target's tracked box (grown 1.5x) filled with ``color`` from frame 1."""
    out = [frames[0]]
    for f, r in zip(frames[1:], results[1:]):
        b = np.asarray(r[target].box_xyxy, np.float64)
        c, half = (b[:2] + b[2:]) / 2, 0.75 * (b[2:] - b[:2])
        x0, y0 = np.maximum(np.floor(c - half), 0).astype(int)
        x1, y1 = np.ceil(c + half).astype(int)
        g = f.copy()
        g[y0:y1, x0:x1] = color
        out.append(g)
    return out


def paired_passes(bundle, frames, boxes, args) -> tuple[list[float], list[float], list]:
    """Re-acquisition on and off, two trackers stepped side by side frame by frame (which goes
    first alternates), so a shared machine's load changes hit both alike.

    Returns the summed step seconds of each pass (on, off) and the first on-pass's results.
    """
    def make(flag: bool) -> Tracker:
        return Tracker(bundle, threads=args.threads, precision=args.prec,
                       config=TrackerConfig.from_spec(bundle.spec, reacquire=flag, claims=flag))

    on, off, trace = [], [], []
    for k in range(args.repeats + 1):  # the first pass warms up
        trs = {True: make(True), False: make(False)}
        res = {flag: tr.init(frames[0], boxes) for flag, tr in trs.items()}
        if k == 1:
            trace.append(res[True])
        spent = {True: 0.0, False: 0.0}
        for n, f in enumerate(frames[1:]):
            for flag in (True, False) if (n + k) % 2 == 0 else (False, True):
                t = time.perf_counter()
                r = trs[flag].step(f)
                spent[flag] += time.perf_counter() - t
                if k == 1 and flag:
                    trace.append(r)
        if k:
            on.append(spent[True])
            off.append(spent[False])
    return on, off, trace


def reacquire_costs(bundle, frames, boxes, args) -> dict:
    """Re-acquisition on vs off where nobody is lost, and the cost of a lost frame."""
    from steptrack.reacquire import sweep_frames

    on, off, trace = paired_passes(bundle, frames, boxes, args)
    steps = len(frames) - 1
    lost_any = any(t.lost for r in trace[1:] for t in r)
    color = tuple(int(v) for v in np.median(frames[0].reshape(-1, 3), axis=0))
    hidden = paint_out(frames, trace, len(boxes) - 1, color)
    _, st = run_tracker(bundle, hidden, boxes, args.threads, args.prec)
    h, w = frames[0].shape[:2]
    size = boxes[-1, 2:]
    cfg = TrackerConfig()
    return {
        "cached_on": steps / statistics.median(on), "cached_off": steps / statistics.median(off),
        "on_over_off": statistics.median([b / a for a, b in zip(on, off)]),
        "lost_on_clip": lost_any,
        "lost_frames": st.search_frames, "reacquired_while_hidden": st.reacquired,
        "ms_per_lost_frame": 1000 * st.search_seconds / max(1, st.search_frames),
        "ms_per_frame_nobody_lost": 1000 * statistics.median(on) / steps,
        "crops_per_lost_frame": st.search_crops / max(1, st.search_frames),
        "search_budget": cfg.search_budget,
        "full_sweep_frames": sweep_frames(size, (w, h), bundle.spec.geometry, cfg),
    }


def median_fps(bundle, frames, boxes, threads, precision, repeats, full=False):
    """Median FPS over repeats (after one warm-up pass) and the last pass's stats."""
    run_tracker(bundle, frames[: min(len(frames), 10)], boxes, threads, precision, full)
    fps, stats = [], None
    for _ in range(repeats):
        dt, stats = run_tracker(bundle, frames, boxes, threads, precision, full)
        fps.append((len(frames) - 1) / dt)
    return statistics.median(fps), stats


def sequential_fps(bundle, frames, boxes, threads, precision, repeats):
    """N single-target trackers stepped one after another on each frame."""
    res = []
    for _ in range(repeats + 1):
        trs = [Tracker(bundle, threads=threads, precision=precision) for _ in boxes]
        for tr, b in zip(trs, boxes):
            tr.init(frames[0], b[None])
        t = time.perf_counter()
        for f in frames[1:]:
            for tr in trs:
                tr.step(f)
        res.append((len(frames) - 1) / (time.perf_counter() - t))
    return statistics.median(res[1:])


def end_to_end_fps(bundle, video, start, n, boxes, threads, precision, prefetch) -> float:
    """Decode + track straight from the video, with (prefetch > 0) or without a reader thread."""
    from steptrack.io.video import VideoReader

    tr = Tracker(bundle, threads=threads, precision=precision)
    with VideoReader(video, start_frame=start, max_frames=n, prefetch=prefetch) as reader:
        it = iter(reader)
        _, first = next(it)
        tr.init(first, boxes)
        t, k = time.perf_counter(), 0
        for _, f in it:
            tr.step(f)
            k += 1
    return k / (time.perf_counter() - t)


def stage_ms(stats, n_frames: int) -> dict[str, float]:
    return {k: 1000 * v / max(1, n_frames) for k, v in stats.times.items()}


def graph_flops_or_none(bundle, precision: str) -> dict | None:
    """GFLOP per single-target call of each graph (needs the onnx package; else None)."""
    try:
        from flops import graph_flops
    except ImportError:
        return None
    try:
        return {k: graph_flops(bundle.graph(k, precision))["total"] / 1e9
                for k in ("frame", "memory")}
    except ImportError:
        return None


def say(line: str) -> None:
    """One result line, flushed at once (a section's line appears as it is measured)."""
    print(line, flush=True)


def bench_precision(bundle, frames, boxes, args) -> dict:
    """The sections for one precision, each printed as soon as it is measured."""
    tag, one, n = f"[{args.prec}]", boxes[:1], len(boxes)
    cached, st = median_fps(bundle, frames, one, args.threads, args.prec, args.repeats)
    out = {
        "cached": cached,
        "t100_s": 100.0 / cached,
        "stages_ms_per_frame": stage_ms(st, st.frames),
        "memory_update_rate": st.memory_target_updates / max(1, st.target_frames),
        "lost_frame_rate": st.search_frames / max(1, st.frames),
    }
    say(f"{tag} 1 target: cached {cached:.1f} FPS (T_100 {out['t100_s']:.2f} s), memory updates "
        f"{100 * out['memory_update_rate']:.0f}% of frames, lost on "
        f"{100 * out['lost_frame_rate']:.0f}%; per frame (ms): "
        + ", ".join(f"{k} {v:.2f}" for k, v in out["stages_ms_per_frame"].items()))
    if n > 1:
        batched, stb = median_fps(bundle, frames, boxes, args.threads, args.prec, args.repeats)
        out.update({"batched": batched, "batched_per_target": batched * n,
                    "batched_cost_vs_one_target": cached / batched,
                    "batched_stages_ms_per_frame": stage_ms(stb, stb.frames)})
        say(f"{tag} {n} targets batched: {batched:.1f} FPS ({batched * n:.1f} target-frames/s), "
            f"cost vs one target {cached / batched:.2f}x")
    flops = graph_flops_or_none(bundle, args.prec)
    if flops:
        out["gflop_per_call"] = flops
        fg_s = out["stages_ms_per_frame"]["frame_graph"] / 1000
        out["frame_graph_gflops_per_s"] = flops["frame"] / fg_s if fg_s else None
        say(f"{tag} frame graph {flops['frame']:.2f} GFLOP/call "
            f"({out['frame_graph_gflops_per_s']:.0f} GFLOP/s achieved), "
            f"memory graph {flops['memory']:.2f} GFLOP/call")
    if args.full:
        full_sections(bundle, frames, boxes, args, out)
    return out


def full_sections(bundle, frames, boxes, args, out: dict) -> None:
    """The long sections (--full): full recompute, sequential targets, re-acquisition, reader."""
    tag, one, n = f"[{args.prec}]", boxes[:1], len(boxes)
    full, _ = median_fps(bundle, frames, one, args.threads, args.prec, args.repeats, full=True)
    out.update({"full": full, "cached_over_full": out["cached"] / full})
    say(f"{tag} 1 target: full recompute {full:.1f} FPS, cached/full {out['cached_over_full']:.2f}x")
    if n > 1:
        seq = sequential_fps(bundle, frames, boxes, args.threads, args.prec, args.repeats)
        out.update({"sequential": seq, "batched_over_sequential": out["batched"] / seq})
        say(f"{tag} {n} targets one after another {seq:.1f} FPS, batched/sequential "
            f"{out['batched_over_sequential']:.2f}x")
    ra = out["reacquire"] = reacquire_costs(bundle, frames, boxes, args)
    say(f"{tag} {n} targets, re-acquisition on {ra['cached_on']:.1f} FPS vs off "
        f"{ra['cached_off']:.1f} FPS: ratio {ra['on_over_off']:.3f} (nobody lost: "
        f"{not ra['lost_on_clip']}); one target hidden: {ra['ms_per_lost_frame']:.1f} ms "
        f"per lost frame ({ra['crops_per_lost_frame']:.1f} search crops) vs "
        f"{ra['ms_per_frame_nobody_lost']:.1f} ms; full sweep "
        f"{ra['full_sweep_frames']} frames at {ra['search_budget']} crops a frame")
    if args.video:
        for name, pf in (("end_to_end_reader_thread", 4), ("end_to_end_same_thread", 0)):
            out[name] = statistics.median(
                end_to_end_fps(bundle, args.video, args.start_frame, args.frames, one,
                               args.threads, args.prec, pf) for _ in range(args.repeats))
        out["reader_thread_speedup"] = (out["end_to_end_reader_thread"]
                                        / out["end_to_end_same_thread"])
        say(f"{tag} decode + track: {out['end_to_end_reader_thread']:.1f} FPS with a reader "
            f"thread, {out['end_to_end_same_thread']:.1f} FPS without "
            f"({out['reader_thread_speedup']:.2f}x)")


def main(argv=None) -> int:
    p = parser(__doc__)
    p.add_argument("--model", default=steptrack.DEFAULT_MODEL)
    p.add_argument("--video", default=None)
    p.add_argument("--box", action="append", default=None, help="x,y,w,h (repeat per target)")
    p.add_argument("--start-frame", type=int, default=0)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--targets", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--precision", nargs="+", default=None,
                   help="default: the bundle's own; int8 only where the bundle ships it")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--full", action="store_true",
                   help="also the long sections: full recompute, sequential targets, "
                        "re-acquisition costs, reader-thread variants")
    args = p.parse_args(argv)
    bundle = steptrack.load(args.model)
    decode_ms = None
    if args.video:
        frames, dec = video_frames(args.video, args.frames, args.start_frame)
        decode_ms = 1000 * dec
        if args.box:
            boxes = parse_boxes(args.box)
        else:
            from steptrack.autoinit import find_targets

            boxes = find_targets(args.video, args.targets, init_frame=args.start_frame)
    else:
        frames, boxes = synthetic_frames(args.frames, args.targets)
    boxes = np.asarray(boxes, dtype=np.float64)[: args.targets]
    precisions = args.precision or [bundle.spec.default_precision]
    say(f"{bundle.spec.name} ({bundle.path}): {len(frames)} {args.video or 'synthetic'} frames, "
        f"{len(boxes)} targets, {args.threads} threads, median of {args.repeats}"
        + ("" if args.full else " (--full for the long sections)"))
    if decode_ms is not None:
        say(f"video decode: {decode_ms:.2f} ms per frame")
    report = {
        "model": str(bundle.path), "video": args.video or "synthetic", "frames": len(frames),
        "targets": len(boxes), "threads": args.threads, "repeats": args.repeats,
        "full": args.full, **machine(), "decode_ms_per_frame": decode_ms, "precision": {},
    }
    for prec in precisions:
        args.prec = prec
        report["precision"][prec] = bench_precision(bundle, frames, boxes, args)
    main_p = report["precision"][precisions[0]]
    report["fps"] = {k: main_p[k] for k in ("cached", "full", "batched_per_target") if k in main_p}
    report["t100_s"] = main_p["t100_s"]
    say(f"cpu: {report['cpu']}, threads {args.threads}, {len(frames)} frames x {args.repeats} repeats")
    write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
