"""``steptrack analyze``: speeds, distance travelled, time moving and plots from a tracks CSV.

The position of a target on a frame is its box centre, or one keypoint (``--keypoint``).
Frames where the target is lost, failed to decode, or has no position (NaN) have no
position: nothing is interpolated across them. A speed is computed only between two
consecutive CSV frames that both have a position and are at most the usual frame step of
the CSV apart (1 for a normal run), so a gap never becomes one long, fast step. With
``--smooth N`` positions are averaged over a centred window of N frames (odd; an even N is
rounded up) that never reaches across such a gap: the window shrinks at the ends of each
stretch of valid frames.

Outputs in ``--out``: ``speed.csv`` (frame, time_s, target, x, y, speed, moving; tidy, one
row per frame and target), ``summary.csv`` (one row per target), ``trajectories.png``,
``speed.png`` and ``occupancy.png``.
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, MissingDependencyError
from .io.atomic import write_text

log = logging.getLogger(__name__)

#: Default moving threshold in body lengths per second; the body length is the median
#: box size sqrt(w * h) of all targets' valid frames.
DEFAULT_MOVING_BODY_LENGTHS_PER_S: float = 0.5


@dataclass
class Event:
    """A marked moment: time in seconds and an optional label."""

    time_s: float
    label: str = ""


@dataclass
class TargetSeries:
    """One target's position and speed time series (NaN where undefined)."""

    target: str
    frames: np.ndarray  # (F,) int
    xy: np.ndarray  # (F, 2) in output units, smoothed if asked
    speed: np.ndarray  # (F,) units/s, NaN at the first frame of a stretch and on gaps
    step: np.ndarray  # (F,) distance from the previous frame (NaN where no speed)


# --------------------------------------------------------------------------- core


def positions(tracks: Any, keypoint: str | None = None) -> np.ndarray:
    """``(F, T, 2)`` pixel positions: box centres or one keypoint; NaN when lost/failed.

    Raises:
        InputError: ``keypoint`` is not a column of the tracks.
    """
    if keypoint is None:
        b = tracks.boxes
        xy = (b[..., :2] + b[..., 2:4]) / 2.0
    else:
        if keypoint not in tracks.keypoint_names:
            have = ", ".join(tracks.keypoint_names) or "none"
            raise InputError(f"unknown keypoint {keypoint!r} (the tracks have: {have})")
        xy = tracks.keypoints[:, :, list(tracks.keypoint_names).index(keypoint), :2].copy()
    xy = np.array(xy, dtype=np.float64)
    bad = np.asarray(tracks.lost, bool) | np.asarray(tracks.decode_failed, bool)
    bad |= ~np.all(np.isfinite(xy), axis=-1)
    xy[bad] = np.nan
    return xy


def frame_step(frames: np.ndarray) -> int:
    """The usual step between CSV frames (median difference, at least 1)."""
    d = np.diff(np.asarray(frames, dtype=np.int64))
    return max(1, int(np.median(d))) if d.size else 1


def _runs(valid: np.ndarray, linked: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index runs of valid frames joined by linked steps (linked[i]: i-1 -> i)."""
    runs: list[tuple[int, int]] = []
    start: int | None = None
    for i in range(len(valid)):
        if not valid[i]:
            if start is not None:
                runs.append((start, i))
                start = None
        elif start is None:
            start = i
        elif not linked[i]:
            runs.append((start, i))
            start = i
    if start is not None:
        runs.append((start, len(valid)))
    return runs


def smooth(xy: np.ndarray, frames: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average of ``(F, 2)`` positions over ``n`` frames within valid runs."""
    out = np.array(xy, dtype=np.float64)
    half = max(int(n), 1) // 2
    if half == 0:
        return out
    valid = np.all(np.isfinite(out), axis=-1)
    linked = np.r_[False, np.diff(frames) <= frame_step(frames)]
    for a, b in _runs(valid, linked):
        seg = xy[a:b]
        c = np.concatenate([np.zeros((1, 2)), np.cumsum(seg, axis=0)])
        idx = np.arange(b - a)
        lo = np.clip(idx - half, 0, b - a)
        hi = np.clip(idx + half + 1, 0, b - a)
        out[a:b] = (c[hi] - c[lo]) / (hi - lo)[:, None]
    return out


def speed_series(xy: np.ndarray, frames: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame speed (units/s) and step length from ``(F, 2)`` positions in units.

    The speed at frame i uses frames i-1 and i when both have a position and are at most
    :func:`frame_step` apart; otherwise it is NaN.
    """
    f = np.asarray(frames, dtype=np.int64)
    step = np.full(len(f), np.nan)
    speed = np.full(len(f), np.nan)
    if len(f) < 2:
        return speed, step
    gap = np.diff(f)
    d = np.linalg.norm(np.diff(xy, axis=0), axis=-1)
    ok = np.isfinite(d) & (gap <= frame_step(f)) & (gap > 0)
    step[1:][ok] = d[ok]
    speed[1:][ok] = d[ok] * fps / gap[ok]
    return speed, step


def summarize(series: TargetSeries, fps: float, threshold: float) -> dict[str, Any]:
    """Distance, time moving and speed statistics of one target."""
    s = series.speed[np.isfinite(series.speed)]
    valid = int(np.all(np.isfinite(series.xy), axis=-1).sum())
    q = np.percentile(s, [25, 50, 75]) if s.size else [math.nan] * 3
    return {
        "target": series.target,
        "frames": int(len(series.frames)),
        "frames_with_position": valid,
        "duration_s": (len(series.frames) * frame_step(series.frames)) / fps,
        "distance": float(np.nansum(series.step)),
        "mean_speed": float(s.mean()) if s.size else math.nan,
        "speed_q25": float(q[0]),
        "speed_median": float(q[1]),
        "speed_q75": float(q[2]),
        "max_speed": float(s.max()) if s.size else math.nan,
        "fraction_moving": float(np.mean(s > threshold)) if s.size else math.nan,
        "moving_threshold": float(threshold),
    }


def body_length_px(tracks: Any) -> float:
    """Median box size sqrt(w * h) in pixels over valid frames of all targets."""
    b = np.asarray(tracks.boxes, dtype=np.float64)
    w, h = b[..., 2] - b[..., 0], b[..., 3] - b[..., 1]
    ok = np.isfinite(w) & np.isfinite(h) & (w > 0) & (h > 0) & ~np.asarray(tracks.lost, bool)
    return float(np.median(np.sqrt(w[ok] * h[ok]))) if np.any(ok) else math.nan


def analyze_tracks(
    tracks: Any,
    fps: float,
    *,
    px_per_unit: float | None = None,
    keypoint: str | None = None,
    moving_threshold: float | None = None,
    smooth_frames: int = 1,
) -> tuple[list[TargetSeries], list[dict[str, Any]]]:
    """Per-target series and summaries of a :class:`steptrack.io.tracks.Tracks`.

    Args:
        tracks: the tracks.
        fps: frames per second of the video.
        px_per_unit: pixels per output unit (None: pixels).
        keypoint: keypoint name for the position (None: box centre).
        moving_threshold: units/s above which a target moves; default
            :data:`DEFAULT_MOVING_BODY_LENGTHS_PER_S` body lengths per second.
        smooth_frames: moving-average window in frames (1: none).

    Raises:
        InputError: bad fps / scale / window, unknown keypoint, no rows.
    """
    if not (fps > 0 and math.isfinite(fps)):
        raise InputError(f"--fps must be a positive number, got {fps}")
    if px_per_unit is not None and not (px_per_unit > 0 and math.isfinite(px_per_unit)):
        raise InputError(f"--px-per-unit must be a positive number, got {px_per_unit}")
    if smooth_frames < 1:
        raise InputError(f"--smooth must be at least 1 frame, got {smooth_frames}")
    if len(tracks.frames) == 0 or not tracks.target_ids:
        raise InputError("the tracks CSV has no rows")
    scale = 1.0 / px_per_unit if px_per_unit else 1.0
    if moving_threshold is None:
        bl = body_length_px(tracks)
        if not math.isfinite(bl):
            bl = 0.0
        moving_threshold = DEFAULT_MOVING_BODY_LENGTHS_PER_S * bl * scale
        log.info("moving threshold: %.3g units/s (half a body length per second)", moving_threshold)
    elif moving_threshold < 0:
        raise InputError(f"--moving-threshold must be >= 0, got {moving_threshold}")
    xy_all = positions(tracks, keypoint) * scale
    frames = np.asarray(tracks.frames, dtype=np.int64)
    series, summary = [], []
    for t, tid in enumerate(tracks.target_ids):
        xy = smooth(xy_all[:, t], frames, smooth_frames)
        speed, step = speed_series(xy, frames, fps)
        s = TargetSeries(str(tid), frames, xy, speed, step)
        series.append(s)
        summary.append(summarize(s, fps, moving_threshold))
    return series, summary


# --------------------------------------------------------------------------- files


def read_events(path: str | os.PathLike, fps: float) -> list[Event]:
    """Events from a CSV with a ``frame`` or ``time_s`` column and an optional ``label``.

    Raises:
        InputError: missing file, no usable column, or a bad value.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"events file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read events file {p}: {e}") from None
    rows = list(csv.DictReader(text.splitlines()))
    cols = {c.strip().lower(): c for c in (rows[0].keys() if rows else [])}
    if "time_s" not in cols and "frame" not in cols:
        raise InputError(f"{p}: events need a 'frame' or 'time_s' column")
    out = []
    for i, r in enumerate(rows, start=2):
        try:
            if "time_s" in cols and str(r[cols["time_s"]]).strip():
                t = float(r[cols["time_s"]])
            else:
                t = float(r[cols["frame"]]) / fps
        except (TypeError, ValueError):
            raise InputError(f"{p}:{i}: bad event time") from None
        label = str(r.get(cols.get("label", ""), "") or "").strip()
        out.append(Event(t, label))
    return out


def _num(v: float, fmt: str = "%.4f") -> str:
    return "nan" if not math.isfinite(v) else fmt % v


def write_speed_csv(path: Path, series: Sequence[TargetSeries], fps: float, threshold: float):
    """Tidy per-frame table: frame, time_s, target, x, y, speed, moving."""
    lines = ["frame,time_s,target,x,y,speed,moving"]
    if series:
        for i, f in enumerate(series[0].frames):
            for s in series:
                sp = s.speed[i]
                moving = "" if not math.isfinite(sp) else ("1" if sp > threshold else "0")
                lines.append(
                    f"{int(f)},{f / fps:.4f},{s.target},{_num(s.xy[i, 0])},{_num(s.xy[i, 1])},"
                    f"{_num(sp)},{moving}"
                )
    write_text(path, "\n".join(lines) + "\n")


def write_summary_csv(path: Path, summary: Sequence[dict[str, Any]], unit: str) -> None:
    """One row per target; ``unit`` is recorded in a column."""
    keys = list(summary[0]) + ["unit"]
    lines = [",".join(keys)]
    for d in summary:
        vals = []
        for k in keys[:-1]:
            v = d[k]
            vals.append(_num(v, "%.6g") if isinstance(v, float) else str(v))
        lines.append(",".join(vals + [unit]))
    write_text(path, "\n".join(lines) + "\n")


# --------------------------------------------------------------------------- plots


def _pyplot():
    try:
        import matplotlib
    except ModuleNotFoundError as e:
        raise MissingDependencyError("matplotlib", "plots", "steptrack analyze plots") from e
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _grid(n: int) -> tuple[int, int]:
    cols = min(n, 4)
    return (n + cols - 1) // cols, cols


def _extent(series: Sequence[TargetSeries]) -> tuple[float, float, float, float]:
    xy = np.concatenate([s.xy for s in series])
    xy = xy[np.all(np.isfinite(xy), axis=-1)]
    if not len(xy):
        return 0.0, 1.0, 0.0, 1.0
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = np.maximum(0.05 * (hi - lo), 1e-6)
    return lo[0] - pad[0], hi[0] + pad[0], lo[1] - pad[1], hi[1] + pad[1]


def plot_trajectories(path: Path, series: Sequence[TargetSeries], fps: float, unit: str) -> None:
    """Trajectories coloured by time, one panel per target (image orientation: y down)."""
    plt = _pyplot()
    from matplotlib.collections import LineCollection

    rows, cols = _grid(len(series))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    x0, x1, y0, y1 = _extent(series)
    tmax = max(float(s.frames[-1]) for s in series) / fps if series else 1.0
    tmin = min(float(s.frames[0]) for s in series) / fps if series else 0.0
    norm = plt.Normalize(tmin, max(tmax, tmin + 1e-9))
    lc = None
    for ax, s in zip(axes.flat, series):
        t = s.frames / fps
        seg = np.stack([s.xy[:-1], s.xy[1:]], axis=1)
        ok = np.isfinite(s.step[1:]) & np.all(np.isfinite(seg), axis=(1, 2))
        lc = LineCollection(seg[ok], cmap="viridis", norm=norm, linewidths=1.2)
        lc.set_array(t[1:][ok])
        ax.add_collection(lc)
        v = np.all(np.isfinite(s.xy), axis=-1)
        ax.scatter(s.xy[v, 0], s.xy[v, 1], c=t[v], cmap="viridis", norm=norm, s=2, lw=0)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y1, y0)
        ax.set_aspect("equal")
        ax.set_title(s.target)
        ax.set_xlabel(f"x ({unit})")
        ax.set_ylabel(f"y ({unit})")
    for ax in list(axes.flat)[len(series) :]:
        ax.axis("off")
    if lc is not None:
        fig.colorbar(lc, ax=axes.ravel().tolist(), label="time (s)", shrink=0.8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_speed(
    path: Path,
    series: Sequence[TargetSeries],
    fps: float,
    unit: str,
    threshold: float,
    events: Sequence[Event] = (),
) -> None:
    """Speed over time, one row per target, moving threshold dashed, events as red lines."""
    plt = _pyplot()
    n = max(len(series), 1)
    fig, axes = plt.subplots(n, 1, figsize=(10, 1.0 + 2.0 * n), sharex=True, squeeze=False)
    for i, (ax, s) in enumerate(zip(axes[:, 0], series)):
        ax.plot(s.frames / fps, s.speed, lw=0.8, color="C0")
        ax.axhline(threshold, ls="--", lw=0.8, color="0.4", label="moving threshold")
        for e in events:
            ax.axvline(e.time_s, color="C3", lw=0.9, alpha=0.8)
            if i == 0 and e.label:
                ax.annotate(
                    e.label,
                    (e.time_s, 1.0),
                    xycoords=("data", "axes fraction"),
                    xytext=(2, 2),
                    textcoords="offset points",
                    fontsize=8,
                    color="C3",
                    rotation=30,
                )
        ax.set_ylabel(f"{s.target}\n{unit}/s")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_occupancy(
    path: Path, series: Sequence[TargetSeries], fps: float, unit: str, bins: int = 40
) -> None:
    """Time spent per spatial bin (seconds), one panel per target."""
    plt = _pyplot()
    rows, cols = _grid(len(series))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    x0, x1, y0, y1 = _extent(series)
    side = max(x1 - x0, y1 - y0) / bins
    xe = np.arange(x0, x1 + side, side)
    ye = np.arange(y0, y1 + side, side)
    im = None
    for ax, s in zip(axes.flat, series):
        v = np.all(np.isfinite(s.xy), axis=-1)
        h, _, _ = np.histogram2d(s.xy[v, 0], s.xy[v, 1], bins=[xe, ye])
        h = h.T * frame_step(s.frames) / fps
        im = ax.imshow(
            np.where(h > 0, h, np.nan),
            extent=(xe[0], xe[-1], ye[-1], ye[0]),
            cmap="magma_r",
            interpolation="nearest",
        )
        ax.set_facecolor("white")
        ax.set_title(s.target)
        ax.set_xlabel(f"x ({unit})")
        ax.set_ylabel(f"y ({unit})")
        fig.colorbar(im, ax=ax, label="time (s)", shrink=0.8)
    for ax in list(axes.flat)[len(series) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``steptrack analyze``."""
    parser.add_argument("tracks", metavar="TRACKS.csv", help="tracks CSV from steptrack track")
    parser.add_argument("--fps", type=float, required=True, help="frames per second of the video")
    parser.add_argument("--px-per-unit", type=float, help="pixels per unit of length")
    parser.add_argument("--unit", help="name of that unit (e.g. mm); needs --px-per-unit")
    parser.add_argument(
        "--keypoint", metavar="NAME", help="keypoint to follow (default: the box centre)"
    )
    parser.add_argument(
        "--moving-threshold",
        type=float,
        metavar="V",
        help="speed (units/s) above which a target counts as moving "
        "(default: half a body length per second, body length = median box size)",
    )
    parser.add_argument(
        "--smooth", type=int, default=1, metavar="N", help="moving-average window in frames"
    )
    parser.add_argument(
        "--events", metavar="FILE", help="CSV of events: a frame or time_s column, optional label"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")


def run(args: argparse.Namespace) -> int:
    """Run ``steptrack analyze``; returns 0."""
    from .io.tracks import read_tracks

    if args.unit and not args.px_per_unit:
        raise InputError("--unit needs --px-per-unit (pixels per unit)")
    if not (args.fps > 0 and math.isfinite(args.fps)):
        raise InputError(f"--fps must be a positive number, got {args.fps}")
    unit = (args.unit or "unit") if args.px_per_unit else "px"
    _pyplot()  # fail before writing anything when matplotlib is missing
    tracks = read_tracks(args.tracks)
    events = read_events(args.events, args.fps) if args.events else []
    series, summary = analyze_tracks(
        tracks,
        args.fps,
        px_per_unit=args.px_per_unit,
        keypoint=args.keypoint,
        moving_threshold=args.moving_threshold,
        smooth_frames=args.smooth,
    )
    thr = summary[0]["moving_threshold"]
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create output folder {out}: {e}") from None
    write_speed_csv(out / "speed.csv", series, args.fps, thr)
    write_summary_csv(out / "summary.csv", summary, unit)
    plot_trajectories(out / "trajectories.png", series, args.fps, unit)
    plot_speed(out / "speed.png", series, args.fps, unit, thr, events)
    plot_occupancy(out / "occupancy.png", series, args.fps, unit)
    w = max(len(d["target"]) for d in summary)
    sys.stdout.write(
        f"{'target'.ljust(w)}  distance ({unit})  mean speed ({unit}/s)  median  "
        f"moving (> {thr:.3g} {unit}/s)\n"
    )
    for d in summary:
        sys.stdout.write(
            f"{d['target'].ljust(w)}  {d['distance']:>13.1f}  {d['mean_speed']:>19.2f}  "
            f"{d['speed_median']:>6.2f}  {100 * d['fraction_moving']:>5.1f}%\n"
        )
    sys.stdout.write(f"wrote speed.csv, summary.csv and 3 plots to {out}\n")
    return 0
