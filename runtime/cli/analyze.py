"""``steptrack analyze``: speeds, distance travelled, time moving and plots from a tracks CSV.

Outputs in ``--out``: ``speed.csv``, ``summary.csv``, ``trajectories.png``, ``speed.png``
and ``occupancy.png`` (see :mod:`steptrack.analysis.behaviour`).
"""

from __future__ import annotations

import argparse
import sys

from ..errors import InputError
from ..files.outputs import ANALYSIS, claim_container, claim_in_folder
from .common import add_overwrite, option_names

#: What analyze writes into --out (nothing else there is touched).
OUTPUT_NAMES = ["speed.csv", "summary.csv", "trajectories.png", "speed.png", "occupancy.png"]

OPTIONS = {
    "fps": "--fps",
    "px_per_unit": "--px-per-unit",
    "moving_threshold": "--moving-threshold",
    "smooth_frames": "--smooth",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``analyze`` arguments."""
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
    add_overwrite(parser, "analysis files in --out")


def run(args: argparse.Namespace) -> int:
    """Write the tables and plots to ``--out`` and print a summary; returns 0."""
    from ..analysis import behaviour as B
    from ..analysis import plots
    from ..io.tracks_read import read_tracks

    claim_in_folder(args.out, OUTPUT_NAMES, ANALYSIS, args.overwrite)  # before any work
    if args.unit and not args.px_per_unit:
        raise InputError("--unit needs --px-per-unit (pixels per unit)")
    with option_names(OPTIONS):
        B.check_settings(args.fps)
        unit = (args.unit or "unit") if args.px_per_unit else "px"
        plots.pyplot()  # fail before writing anything when matplotlib is missing
        tracks = read_tracks(args.tracks)
        events = B.read_events(args.events, args.fps) if args.events else []
        series, summary = B.analyze_tracks(
            tracks,
            args.fps,
            px_per_unit=args.px_per_unit,
            keypoint=args.keypoint,
            moving_threshold=args.moving_threshold,
            smooth_frames=args.smooth,
        )
    thr = summary[0]["moving_threshold"]
    out = claim_container(args.out)
    B.write_speed_csv(out / "speed.csv", series, args.fps, thr)
    B.write_summary_csv(out / "summary.csv", summary, unit)
    plots.plot_trajectories(out / "trajectories.png", series, args.fps, unit)
    plots.plot_speed(out / "speed.png", series, args.fps, unit, thr, events)
    plots.plot_occupancy(out / "occupancy.png", series, args.fps, unit)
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
