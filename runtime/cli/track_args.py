"""The arguments of ``steptrack track``; the tracker's options come from its settings
(:mod:`steptrack.cli.tracker_args`, shared with ``steptrack live``).

Every :class:`~steptrack.TrackerConfig` setting declared with ``cli=True`` is an option
(``--`` + its name with dashes), with the setting's help text: declaring one adds it here.
"""

from __future__ import annotations

import argparse

from ..job.execute import OVERLAY_PCUTOFF
from ..model.bundle import DEFAULT_MODEL
from .common import add_overwrite
from .tracker_args import add_settings, option

__all__ = ["add_arguments", "add_settings", "option"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``track`` arguments."""
    parser.add_argument("video", metavar="VIDEO", help="video file or folder of images")
    init = parser.add_argument_group("targets (one of)")
    init.add_argument(
        "--box",
        action="append",
        metavar="X,Y,W,H",
        help="a target's box on the start frame (repeat for more targets; ids 0, 1, ...); "
        "write --box=-5,10,40,40 when x is negative",
    )
    init.add_argument(
        "--boxes",
        metavar="FILE",
        help='JSON [{"id": "male", "box": [x, y, w, h], "frame": F}] or CSV id,x,y,w,h',
    )
    init.add_argument(
        "--init", choices=["auto"], help="find the animals on the start frame automatically"
    )
    init.add_argument("--targets", type=int, metavar="N", help="number of animals (--init auto)")
    init.add_argument(
        "--init-frame", type=int, metavar="F", help="frame to auto-initialise on (default: start)"
    )
    parser.add_argument(
        "--static-camera",
        action="store_true",
        help="the camera does not move: a lost target is looked for first on the foreground "
        "blobs of a background model (refused when the video does not look static)",
    )
    parser.add_argument(
        "--model",
        metavar="NAME|DIR",
        help=f"shipped model name or bundle folder (default: {DEFAULT_MODEL})",
    )
    parser.add_argument("--precision", metavar="P", help="graph precision, e.g. fp32 or int8")
    parser.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="onnxruntime threads, 1 to 4 x the CPU count (default: the CPU count, at most 8)",
    )
    out = parser.add_argument_group("outputs")
    out.add_argument(
        "--out", metavar="CSV", help="tidy tracks CSV (default: ./<video stem>.tracks.csv)"
    )
    out.add_argument("--dlc", metavar="FILE", help="also write DeepLabCut .h5 or .csv")
    out.add_argument("--slp", metavar="FILE", help="also write a SLEAP .slp")
    out.add_argument(
        "--video-out",
        metavar="FILE",
        help="also write an overlay video (keypoints under the pcutoff drawn hollow; "
        f"{OVERLAY_PCUTOFF} when none applies)",
    )
    parser.add_argument("--start-frame", type=int, metavar="N", help="first frame (default 0)")
    parser.add_argument("--max-frames", type=int, metavar="N", help="track at most N frames")
    add_settings(parser)
    parser.add_argument(
        "--reinit",
        metavar="FILE",
        help='JSON [{"id": ..., "frame": F, "box": [x, y, w, h]}]: restart targets there',
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run from <out>.partial (replays finished frames); "
        "refused when the video, model, boxes or an option differ from that run's",
    )
    add_overwrite(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")
