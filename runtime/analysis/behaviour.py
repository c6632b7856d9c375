"""Speeds, distance travelled, time moving and plots from tracks.

The position of a target on a frame is its box centre, or one keypoint. Frames where the
target is lost, failed to decode, or has no position (NaN) have no position: nothing is
interpolated across them. A speed is computed only between two consecutive CSV frames that
both have a position and are at most the usual frame step of the CSV apart (1 for a normal
run), so a gap never becomes one long, fast step. Smoothing over N frames averages
positions over a centred window of N frames (odd; an even N is rounded up) that never
reaches across such a gap: the window shrinks at the ends of each stretch of valid frames.

Files: :func:`write_speed_csv` (frame, time_s, target, x, y, speed, moving; tidy, one row
per frame and target) and :func:`write_summary_csv` (one row per target); the plots are in
:mod:`steptrack.analysis.plots`.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError, ParameterError
from ..files.atomic import write_text

if TYPE_CHECKING:
    from ..io.tracks_read import Tracks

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


def positions(tracks: Tracks, keypoint: str | None = None) -> np.ndarray:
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


def body_length_px(tracks: Tracks) -> float:
    """Median box size sqrt(w * h) in pixels over valid frames of all targets."""
    b = np.asarray(tracks.boxes, dtype=np.float64)
    w, h = b[..., 2] - b[..., 0], b[..., 3] - b[..., 1]
    ok = np.isfinite(w) & np.isfinite(h) & (w > 0) & (h > 0) & ~np.asarray(tracks.lost, bool)
    return float(np.median(np.sqrt(w[ok] * h[ok]))) if np.any(ok) else math.nan


def check_settings(
    fps: float,
    px_per_unit: float | None = None,
    moving_threshold: float | None = None,
    smooth_frames: int = 1,
) -> None:
    """The settings of :func:`analyze_tracks` are usable, else ParameterError names the bad one."""
    if not (fps > 0 and math.isfinite(fps)):
        raise ParameterError("fps", f"{{name}} must be a positive number, got {fps}")
    if px_per_unit is not None and not (px_per_unit > 0 and math.isfinite(px_per_unit)):
        raise ParameterError(
            "px_per_unit", f"{{name}} must be a positive number, got {px_per_unit}"
        )
    if smooth_frames < 1:
        raise ParameterError(
            "smooth_frames", f"{{name}} must be at least 1 frame, got {smooth_frames}"
        )
    if moving_threshold is not None and not (
        moving_threshold >= 0 and math.isfinite(moving_threshold)
    ):  # NaN compares False with everything: it would mean "never moving"
        raise ParameterError("moving_threshold", f"{{name}} must be >= 0, got {moving_threshold}")


def analyze_tracks(
    tracks: Tracks,
    fps: float,
    *,
    px_per_unit: float | None = None,
    keypoint: str | None = None,
    moving_threshold: float | None = None,
    smooth_frames: int = 1,
) -> tuple[list[TargetSeries], list[dict[str, Any]]]:
    """Per-target series and summaries of a :class:`steptrack.io.tracks_read.Tracks`.

    Args:
        tracks: the tracks.
        fps: frames per second of the video.
        px_per_unit: pixels per output unit (None: pixels).
        keypoint: keypoint name for the position (None: box centre).
        moving_threshold: units/s above which a target moves; default
            :data:`DEFAULT_MOVING_BODY_LENGTHS_PER_S` body lengths per second.
        smooth_frames: moving-average window in frames (1: none).

    Raises:
        ParameterError: a bad value (see :func:`check_settings`).
        InputError: unknown keypoint, no rows.
    """
    check_settings(fps, px_per_unit, moving_threshold, smooth_frames)
    if len(tracks.frames) == 0 or not tracks.target_ids:
        raise InputError("the tracks CSV has no rows")
    scale = 1.0 / px_per_unit if px_per_unit else 1.0
    if moving_threshold is None:
        bl = body_length_px(tracks)
        if not math.isfinite(bl):
            bl = 0.0
        moving_threshold = DEFAULT_MOVING_BODY_LENGTHS_PER_S * bl * scale
        log.info("moving threshold: %.3g units/s (half a body length per second)", moving_threshold)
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
