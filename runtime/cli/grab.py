"""``steptrack grab SOURCE frame.png``: one frame of a camera, stream or video file.

For a headless station: see the picture (and draw ``--boxes`` on it) before ``steptrack
live``; SOURCE is anything ``steptrack live`` opens. See :mod:`steptrack.live.grab`.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import InputError
from .common import add_overwrite


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``grab`` arguments."""
    parser.add_argument(
        "source", metavar="SOURCE", help="camera index or device, stream URL, or video file"
    )
    parser.add_argument("out", metavar="FRAME.png", help="the PNG to write")
    parser.add_argument(
        "--skip",
        type=int,
        default=0,
        metavar="N",
        help="read and drop N frames first (a camera's first frames may be dark)",
    )
    parser.add_argument(
        "--timeout", type=float, default=5.0, metavar="S", help="open/read timeout of a stream (5)"
    )
    add_overwrite(parser, "FRAME.png (a PNG steptrack grab wrote)")


def run(args: argparse.Namespace) -> int:
    """Write the frame; print its path and size; returns 0."""
    from ..io.redact import redact
    from ..live.grab import grab_frame, write_png

    if not args.out.lower().endswith(".png"):
        raise InputError(f"{args.out}: grab writes a PNG; give a path ending in .png")
    if args.skip < 0:
        raise InputError(f"--skip must be >= 0, got {args.skip}")
    if not args.timeout > 0:
        raise InputError(f"--timeout must be > 0 s, got {args.timeout}")
    from ..files.outputs import claim_output
    from ..live.grab import GRAB_PNG

    claim_output(args.out, GRAB_PNG, args.overwrite, "output PNG")  # before the source opens
    frame = grab_frame(args.source, args.skip, args.timeout)
    write_png(args.out, frame, args.source, args.overwrite)
    h, w = frame.shape[:2]
    sys.stdout.write(f"{args.out}: {w}x{h} frame of {redact(args.source)}\n")
    return 0
