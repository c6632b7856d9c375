"""Plots of :mod:`steptrack.analysis.behaviour` series: trajectories, speed, occupancy.

Needs matplotlib (``pip install 'steptrack[plots]'``); :func:`pyplot` says so when it is
missing.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import MissingDependencyError
from ..files.atomic import atomic_output
from .behaviour import Event, TargetSeries, frame_step


def pyplot():
    """matplotlib.pyplot on the Agg backend; MissingDependencyError when not installed."""
    try:
        import matplotlib
    except ModuleNotFoundError as e:
        raise MissingDependencyError("matplotlib", "plots", "plotting") from e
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


def _save(fig, path: str | Path) -> None:
    """Save a figure as PNG whole or not at all (a temp file renamed into place)."""
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def plot_trajectories(path: Path, series: Sequence[TargetSeries], fps: float, unit: str) -> None:
    """Trajectories coloured by time, one panel per target (image orientation: y down)."""
    plt = pyplot()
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
    _save(fig, path)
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
    plt = pyplot()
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
    _save(fig, path)
    plt.close(fig)


def plot_occupancy(
    path: Path, series: Sequence[TargetSeries], fps: float, unit: str, bins: int = 40
) -> None:
    """Time spent per spatial bin (seconds), one panel per target."""
    plt = pyplot()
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
    _save(fig, path)
    plt.close(fig)
