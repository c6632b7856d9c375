"""What tracking speed to expect on this machine: FPS, cached memory against full recompute.

    python benchmarks/fps.py [--model NAME_OR_DIR] [--video PATH [--boxes FILE | --box X,Y,W,H ...]]
                             [--synthetic] [--frames N] [--targets N [N ...]] [--threads N]
                             [--precision fp32 [int8]] [--repeats R] [--full] [--reuse on|off]
                             [--json OUT]

By default it tracks the shipped demo clip (``steptrack.data``: runtime/data/demo_flies.mp4,
150 frames of two real flies, with demo_flies_boxes.json), so the targets are tracked, not
lost, and the memory graph runs as it does on real data. 1 target is fly0, 2 targets are
both flies, 4 targets are two copies of the clip side by side (as benchmarks/latency.py
builds its four-fly clip, here without its 75-frame offset: the right half's boxes are the
demo boxes shifted by the clip's width). ``--video`` and ``--boxes`` (or ``--box``) do the
same on your own clip; target counts above its number of boxes use the side-by-side copy.
``--synthetic``: dark frames with drifting bright ellipses instead (an old stand-in: the
target is often lost there and the memory graph rarely runs, so it measures re-acquisition
more than tracking).

The first line says the machine (CPU, cores, load average) and the clip, at once. Frames
are decoded up front (decode is timed separately). For each target count, after a warm-up
pass of each, two variants run --repeats times, alternating repeat by repeat so a shared
machine's drift hits both alike:
  cached     the memory graph only on memory updates (the shipped path)
  full       the memory graph rerun on every frame (the same results, slower)
Each section prints FPS (frames/s), target-frames/s, ms per frame, the cached/full ratio
(of the medians; also of frames per CPU-second of the process, which a loaded machine
disturbs less than wall time), the fraction of target-frames lost and the fraction of frames with a
memory update: medians over repeats. Then the GFLOP per graph call.
``--reuse on|off``: the change test (``TrackerConfig.reuse``: a still target reuses its last
computed outputs) on or off in the cached variant (default: the bundle's setting; full
recompute never reuses); the fraction of target-frames reused is printed.
--full adds the long sections (on the clip's own targets, without side-by-side copies):
  sequential N targets as N single-target trackers stepped one after another
  reacquire  N targets batched with re-acquisition (and close-contact claims) on vs off,
             stepped side by side frame by frame, on a clip where nobody is lost (the FPS
             ratio on/off should be ~1: median over passes);
             then the last target's animal painted out after the first frame, so it is
             lost and searching on every frame: ms per lost frame vs a normal frame
  reader     (real frames) decode + track with and without the reader thread
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import steptrack
from _common import ROOT, cpu_model, machine, parse_boxes, parser, write_json
from steptrack.tracking.tracker import Tracker, TrackerConfig

VARIANTS = ("cached", "full")


def say(line: str) -> None:
    """One result line, flushed at once (a section's line appears as it is measured)."""
    print(line, flush=True)


def shown(path: str | Path) -> str:
    """A path relative to the repository when it lies inside it."""
    p = Path(path).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(path)


def load_avg() -> tuple[float, float, float]:
    try:
        return os.getloadavg()
    except OSError:  # not on every platform
        return (float("nan"),) * 3


def synthetic_frames(n: int, targets: int, size: int = 1024, seed: int = 0):
    """Dark frames with bright ellipses drifting smoothly; returns frames and first boxes."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(200, size - 200, (targets, 2))
    vel = rng.normal(0, 2.0, (targets, 2))
    frames = []
    for t in range(n):
        f = np.full((size, size, 3), 8, np.uint8)
        for c in start + vel * t:
            cv2.ellipse(
                f, (int(c[0]), int(c[1])), (40, 22), (t * 2) % 360, 0, 360, (200, 200, 200), -1
            )
        frames.append(f)
    boxes = np.array([[c[0] - 50, c[1] - 50, 100, 100] for c in start])
    return frames, boxes


def video_frames(path: str, n: int, start: int = 0):
    cap = cv2.VideoCapture(str(path))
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


def side_by_side(frames: list[np.ndarray], boxes: np.ndarray):
    """Two copies of the clip side by side and the boxes of both halves (the right half's
    are the same boxes shifted by the frame's width): twice the targets."""
    w = frames[0].shape[1]
    return (
        [np.hstack([f, f]) for f in frames],
        np.concatenate([boxes, boxes + np.array([w, 0, 0, 0])]),
    )


def sections_frames(frames, boxes, counts, copies: bool):
    """{target count: (frames, boxes, side_by_side)}; with ``copies``, counts above the clip's
    boxes (up to twice as many) use the side-by-side copy, larger ones are left out."""
    out, wide = {}, None
    for n in counts:
        if n <= len(boxes):
            out[n] = (frames, boxes[:n], False)
        elif copies and n <= 2 * len(boxes):
            if wide is None:
                wide = side_by_side(frames, boxes)
            out[n] = (wide[0], wide[1][:n], True)
        else:
            say(
                f"{n} targets: left out (the clip has {len(boxes)} boxes"
                + (", twice that side by side)" if copies else ")")
            )
    return out


def track_pass(runner, spec, frames, boxes, full: bool, reuse: bool | None = None) -> dict:
    """One pass: init on frame 0, step through the rest (timed); counts from its results.
    ``runner`` was loaded with its threads (the runner's option, not a tracker setting);
    ``reuse``: the change test on or off (None: the bundle's setting)."""
    tr = Tracker(runner, TrackerConfig.from_spec(spec, full_recompute=full, reuse=reuse))
    tr.init(frames[0], boxes)
    lost = updated = update_frames = 0
    t, cpu = time.perf_counter(), time.process_time()
    for f in frames[1:]:
        r = tr.step(f)
        lost += sum(x.lost for x in r)
        k = sum(x.memory_updated for x in r)
        updated += k
        update_frames += k > 0
    dt, dcpu = time.perf_counter() - t, time.process_time() - cpu
    steps, n = len(frames) - 1, len(boxes)
    return {
        "seconds": dt,
        "fps": steps / dt,
        "frames_per_cpu_s": steps / max(dcpu, 1e-9),
        "lost": lost / (steps * n),
        "memory_frames": update_frames / steps,
        "memory_targets": updated / (steps * n),
        "reused": tr.stats.reused / (steps * n),
        "stats": tr.stats,
    }


def on_off_passes(run, repeats: int, warm_up=None) -> dict[bool, list[dict]]:
    """``run(True)`` and ``run(False)``: a warm-up each (``warm_up(on)``, default ``run``),
    then ``repeats`` each, alternating which goes first, so a shared machine's load hits
    both alike."""
    for on in (True, False):
        (warm_up or run)(on)
    runs: dict[bool, list[dict]] = {True: [], False: []}
    for k in range(repeats):
        for on in (True, False) if k % 2 == 0 else (False, True):
            runs[on].append(run(on))
    return runs


def on_off_speed(runs: dict[bool, list[dict]]) -> dict[str, float | list[float]]:
    """Median FPS of each variant of :func:`on_off_passes`, their ratio on / off in wall
    time and per CPU-second, and the ratio of each pair of passes."""

    def med(key: str, on: bool) -> float:
        return statistics.median(r[key] for r in runs[on])

    return {
        "fps_on": med("fps", True),
        "fps_off": med("fps", False),
        "ratio": med("fps", True) / med("fps", False),
        "cpu_ratio": med("frames_per_cpu_s", True) / med("frames_per_cpu_s", False),
        "ratios_per_pair": [a["fps"] / b["fps"] for a, b in zip(runs[True], runs[False])],
    }


def cached_vs_full(runner, spec, frames, boxes, args) -> dict:
    """Both variants, a warm-up pass each, then --repeats passes each, alternating."""
    for full in (False, True):
        track_pass(runner, spec, frames[: min(len(frames), 10)], boxes, full, args.reuse_on)
    runs: dict[str, list[dict]] = {v: [] for v in VARIANTS}
    for k in range(args.repeats):
        for v in VARIANTS if k % 2 == 0 else VARIANTS[::-1]:
            runs[v].append(track_pass(runner, spec, frames, boxes, v == "full", args.reuse_on))
    n, out = len(boxes), {}
    for v, rs in runs.items():
        fps = statistics.median(r["fps"] for r in rs)
        st = rs[-1]["stats"]
        out[v] = {
            "fps": fps,
            "target_frames_per_s": fps * n,
            "ms_per_frame": 1000.0 / fps,
            "fps_repeats": [r["fps"] for r in rs],
            "frames_per_cpu_s": statistics.median(r["frames_per_cpu_s"] for r in rs),
            "lost_fraction": statistics.median(r["lost"] for r in rs),
            "memory_update_fraction": statistics.median(r["memory_frames"] for r in rs),
            "memory_target_update_fraction": statistics.median(r["memory_targets"] for r in rs),
            "reused_fraction": statistics.median(r["reused"] for r in rs),
            "stages_ms_per_frame": stage_ms(st, st.frames),
        }
    out["cached_over_full"] = out["cached"]["fps"] / out["full"]["fps"]
    out["cached_over_full_cpu"] = (
        out["cached"]["frames_per_cpu_s"] / out["full"]["frames_per_cpu_s"]
    )
    out["cached_over_full_paired"] = statistics.median(
        a["fps"] / b["fps"] for a, b in zip(runs["cached"], runs["full"])
    )
    return out


def run_tracker(bundle, frames, boxes, threads, precision, full=False, reacquire=True, trace=None):
    """One pass: init on frame 0, step through the rest; returns (seconds for steps, stats).

    ``reacquire=False`` turns re-acquisition and close-contact claims off; ``trace`` (a
    list) receives each frame's FrameResult.
    """
    tr = Tracker(
        bundle,
        threads=threads,
        precision=precision,
        config=TrackerConfig.from_spec(
            bundle.spec, full_recompute=full, reacquire=reacquire, claims=reacquire
        ),
    )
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
        return Tracker(
            bundle,
            threads=args.threads,
            precision=args.prec,
            config=TrackerConfig.from_spec(bundle.spec, reacquire=flag, claims=flag),
        )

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
    from steptrack.tracking.reacquire import sweep_frames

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
        "cached_on": steps / statistics.median(on),
        "cached_off": steps / statistics.median(off),
        "on_over_off": statistics.median([b / a for a, b in zip(on, off)]),
        "lost_on_clip": lost_any,
        "lost_frames": st.search_frames,
        "reacquired_while_hidden": st.reacquired,
        "ms_per_lost_frame": 1000 * st.search_seconds / max(1, st.search_frames),
        "ms_per_frame_nobody_lost": 1000 * statistics.median(on) / steps,
        "crops_per_lost_frame": st.search_crops / max(1, st.search_frames),
        "search_budget": cfg.search_budget,
        "full_sweep_frames": sweep_frames(size, (w, h), bundle.spec.geometry, cfg),
    }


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
        return {
            k: graph_flops(bundle.graph(k, precision))["total"] / 1e9 for k in ("frame", "memory")
        }
    except ImportError:
        return None


def bench_precision(bundle, sections, native, args) -> dict:
    """The sections for one precision, each printed as soon as it is measured."""
    from steptrack.model.session import load_runner

    tag = f"[{args.prec}]"
    runner = load_runner(bundle, threads=args.threads, precision=args.prec)
    out: dict = {"sections": {}}
    for n, (frames, boxes, wide) in sections.items():
        s = cached_vs_full(runner, bundle.spec, frames, boxes, args)
        h, w = frames[0].shape[:2]
        s.update(
            {
                "targets": n,
                "frame_size": [w, h],
                "side_by_side": wide,
                "load_average": load_avg()[0],
            }
        )
        out["sections"][str(n)] = s
        c, f = s["cached"], s["full"]
        say(
            f"{tag} {n} target{'s' if n > 1 else ''}"
            + (f" ({w}x{h}, side by side)" if wide else "")
            + f": cached {c['fps']:.1f} FPS ({c['target_frames_per_s']:.1f} target-frames/s, "
            f"{c['ms_per_frame']:.1f} ms/frame), full {f['fps']:.1f} FPS "
            f"({f['target_frames_per_s']:.1f} target-frames/s, {f['ms_per_frame']:.1f} ms/frame),"
            f" cached/full {s['cached_over_full']:.2f}x (CPU time {s['cached_over_full_cpu']:.2f}x);"
            f" lost {100 * c['lost_fraction']:.1f}% "
            f"of target-frames, memory updates on {100 * c['memory_update_fraction']:.0f}% of "
            f"frames, reused {100 * c['reused_fraction']:.1f}% of target-frames; "
            f"load {s['load_average']:.1f}"
        )
    first = out["sections"][str(min(sections))]
    out.update(
        {
            "cached": first["cached"]["fps"],
            "full": first["full"]["fps"],
            "cached_over_full": first["cached_over_full"],
            "t100_s": 100.0 / first["cached"]["fps"],
            "stages_ms_per_frame": first["cached"]["stages_ms_per_frame"],
            "memory_update_rate": first["cached"]["memory_target_update_fraction"],
            "lost_frame_rate": first["cached"]["lost_fraction"],
        }
    )
    if len(sections) > 1:
        last = out["sections"][str(max(sections))]
        out["batched_per_target"] = last["cached"]["target_frames_per_s"]
    flops = graph_flops_or_none(bundle, args.prec)
    if flops:
        out["gflop_per_call"] = flops
        fg_s = out["stages_ms_per_frame"]["frame_graph"] / 1000  # a call for min(sections)
        out["frame_graph_gflops_per_s"] = flops["frame"] * min(sections) / fg_s if fg_s else None
        say(
            f"{tag} frame graph {flops['frame']:.2f} GFLOP/call "
            f"({out['frame_graph_gflops_per_s']:.0f} GFLOP/s achieved, {min(sections)} "
            f"target{'s' if min(sections) > 1 else ''} cached), memory graph "
            f"{flops['memory']:.2f} GFLOP/call"
        )
    if args.full and native is not None:
        full_sections(bundle, *native, args, out)
    return out


def full_sections(bundle, frames, boxes, args, out: dict) -> None:
    """The long sections (--full): sequential targets, re-acquisition, reader thread."""
    tag, one, n = f"[{args.prec}]", boxes[:1], len(boxes)
    if n > 1:
        batched = out["sections"].get(str(n), {}).get("cached", {}).get("fps")
        seq = sequential_fps(bundle, frames, boxes, args.threads, args.prec, args.repeats)
        out["sequential"] = seq
        if batched:
            out["batched_over_sequential"] = batched / seq
        say(
            f"{tag} {n} targets one after another {seq:.1f} FPS"
            + (f", batched/sequential {batched / seq:.2f}x" if batched else "")
        )
    ra = out["reacquire"] = reacquire_costs(bundle, frames, boxes, args)
    say(
        f"{tag} {n} targets, re-acquisition on {ra['cached_on']:.1f} FPS vs off "
        f"{ra['cached_off']:.1f} FPS: ratio {ra['on_over_off']:.3f} (nobody lost: "
        f"{not ra['lost_on_clip']}); one target hidden: {ra['ms_per_lost_frame']:.1f} ms "
        f"per lost frame ({ra['crops_per_lost_frame']:.1f} search crops) vs "
        f"{ra['ms_per_frame_nobody_lost']:.1f} ms; full sweep "
        f"{ra['full_sweep_frames']} frames at {ra['search_budget']} crops a frame"
    )
    if args.video_path:
        for name, pf in (("end_to_end_reader_thread", 4), ("end_to_end_same_thread", 0)):
            out[name] = statistics.median(
                end_to_end_fps(
                    bundle,
                    args.video_path,
                    args.start_frame,
                    len(frames),
                    one,
                    args.threads,
                    args.prec,
                    pf,
                )
                for _ in range(args.repeats)
            )
        out["reader_thread_speedup"] = (
            out["end_to_end_reader_thread"] / out["end_to_end_same_thread"]
        )
        say(
            f"{tag} decode + track: {out['end_to_end_reader_thread']:.1f} FPS with a reader "
            f"thread, {out['end_to_end_same_thread']:.1f} FPS without "
            f"({out['reader_thread_speedup']:.2f}x)"
        )


def clip_boxes(args) -> tuple[np.ndarray, str]:
    """The first-frame boxes (xywh) of the real clip, and where they came from."""
    from steptrack.io.boxes import load_boxes_file

    if args.box:
        return parse_boxes(args.box), "--box"
    if args.boxes:
        return np.stack([s.box for s in load_boxes_file(args.boxes)]), shown(args.boxes)
    from steptrack.autoinit.targets import find_targets

    return (
        np.asarray(find_targets(args.video_path, args.animals, init_frame=args.start_frame)),
        f"{args.animals} animals found by steptrack.autoinit",
    )


def main(argv=None) -> int:
    p = parser(__doc__)
    p.add_argument("--model", default=None, help="bundle name or folder (default: flies)")
    p.add_argument("--video", default=None, help="your own clip (default: the demo clip)")
    p.add_argument(
        "--boxes",
        default=None,
        metavar="FILE",
        help="first-frame boxes of --video (JSON or CSV, as steptrack track takes)",
    )
    p.add_argument("--box", action="append", default=None, help="x,y,w,h (repeat per target)")
    p.add_argument(
        "--animals",
        type=int,
        default=2,
        help="animals to find on --video's first frame without --boxes/--box",
    )
    p.add_argument(
        "--synthetic",
        action="store_true",
        help="synthetic frames (moving ellipses) instead of a real clip",
    )
    p.add_argument("--start-frame", type=int, default=0)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--targets", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--precision",
        nargs="+",
        default=None,
        help="default: the bundle's own; int8 only where the bundle ships it",
    )
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--reuse",
        choices=["on", "off"],
        default=None,
        help="the change test (a still target reuses its last outputs) in the cached "
        "variant; default: the bundle's setting",
    )
    p.add_argument(
        "--full",
        action="store_true",
        help="also the long sections: sequential targets, re-acquisition costs, "
        "reader-thread variants",
    )
    args = p.parse_args(argv)
    args.reuse_on = None if args.reuse is None else args.reuse == "on"
    if args.synthetic and (args.video or args.boxes or args.box):
        p.error("--synthetic takes no --video, --boxes or --box")
    if args.boxes and not args.video:
        p.error("--boxes needs --video (the demo clip has its own)")
    counts = sorted(set(args.targets))
    data = Path(steptrack.__file__).parent / "data"  # steptrack.data: the demo clip
    demo = not (args.synthetic or args.video)
    args.video_path = None if args.synthetic else (args.video or str(data / "demo_flies.mp4"))
    if demo:
        args.boxes = str(data / "demo_flies_boxes.json")
    clip = (
        "synthetic 1024x1024 frames (moving ellipses)"
        if args.synthetic
        else shown(args.video_path) + (f" with {shown(args.boxes)}" if args.boxes else "")
    )
    la = load_avg()
    say(
        f"machine: {cpu_model()}, {os.cpu_count()} cores, load average "
        f"{la[0]:.2f} {la[1]:.2f} {la[2]:.2f}; clip: {clip}"
    )

    bundle = steptrack.load(args.model or steptrack.DEFAULT_MODEL)
    decode_ms, source = None, "synthetic"
    if args.synthetic:
        frames, boxes = synthetic_frames(args.frames, max(counts))
    else:
        frames, dec = video_frames(args.video_path, args.frames, args.start_frame)
        if len(frames) < 2:
            sys.exit(f"fps.py: {args.video_path}: fewer than 2 frames from {args.start_frame}")
        decode_ms = 1000 * dec
        boxes, source = clip_boxes(args)
    boxes = np.asarray(boxes, dtype=np.float64)
    sections = sections_frames(frames, boxes, counts, copies=not args.synthetic)
    if not sections:
        sys.exit("fps.py: no target count to measure")
    own = [n for n, s in sections.items() if not s[2]]
    native = (frames, boxes[: max(own)]) if own else None
    precisions = args.precision or [bundle.spec.default_precision]
    h, w = frames[0].shape[:2]
    say(
        f"{bundle.spec.name} ({shown(bundle.path)}): {len(frames)} frames {w}x{h}"
        + (f" (decode {decode_ms:.2f} ms/frame)" if decode_ms is not None else "")
        + (f", boxes: {source}" if args.video and not args.boxes else "")
        + f", targets {', '.join(map(str, sections))}, {args.threads} threads, median of "
        f"{args.repeats} (cached and full alternating)"
        + ("" if args.full else "; --full for the long sections")
    )
    report = {
        "model": str(bundle.path),
        "video": args.video_path or "synthetic",
        "boxes": None if args.synthetic else source,
        "synthetic": args.synthetic,
        "frames": len(frames),
        "frame_size": [w, h],
        "targets": list(sections),
        "threads": args.threads,
        "repeats": args.repeats,
        "full": args.full,
        "reuse": args.reuse or "bundle",
        **machine(),
        "load_average_start": la,
        "decode_ms_per_frame": decode_ms,
        "precision": {},
    }
    for prec in precisions:
        args.prec = prec
        report["precision"][prec] = bench_precision(bundle, sections, native, args)
    main_p = report["precision"][precisions[0]]
    report["fps"] = {k: main_p[k] for k in ("cached", "full", "batched_per_target") if k in main_p}
    report["t100_s"] = main_p["t100_s"]
    report["load_average_end"] = load_avg()
    say(
        f"cpu: {report['cpu']}, threads {args.threads}, {len(frames)} frames x {args.repeats} "
        f"repeats, load average {report['load_average_end'][0]:.2f} at the end"
    )
    write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
