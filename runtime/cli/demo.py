"""``steptrack demo [--out DIR] [--quiet]``: track the bundled sample clip.

The clip (150 frames of two flies, see ``steptrack/data/README.md``) is tracked from its
boxes file with the default bundle, exactly as ``steptrack track`` would: the outputs are
``DIR/demo.tracks.csv`` and ``DIR/demo.overlay.mp4``.
"""

from __future__ import annotations

import argparse
from contextlib import ExitStack
from importlib import resources

from ..io.outputs import claim_container
from . import track
from .common import add_overwrite


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``demo`` arguments."""
    parser.add_argument(
        "--out", metavar="DIR", default=".", help="output folder (created; default: here)"
    )
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted demo (as `steptrack track --resume`)")
    add_overwrite(parser, "demo.tracks.csv and demo.overlay.mp4 of an earlier demo")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def run(args: argparse.Namespace) -> int:
    """Track the sample clip into ``--out``; returns the exit status of the run."""
    from ..data import DEMO_BOXES, DEMO_VIDEO

    out = claim_container(args.out)
    data = resources.files("steptrack.data")
    with ExitStack() as stack:
        video = stack.enter_context(resources.as_file(data / DEMO_VIDEO))
        boxes = stack.enter_context(resources.as_file(data / DEMO_BOXES))
        argv = [
            str(video), "--boxes", str(boxes), "--out", str(out / "demo.tracks.csv"),
            "--video-out", str(out / "demo.overlay.mp4"), *(["--quiet"] if args.quiet else []),
            *(["--overwrite"] if args.overwrite else []), *(["--resume"] if args.resume else []),
        ]  # fmt: skip
        parser = argparse.ArgumentParser(prog="steptrack demo")
        track.add_arguments(parser)
        return track.run(parser.parse_args(argv))
