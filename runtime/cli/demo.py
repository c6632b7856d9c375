"""``steptrack demo [--out DIR] [--resume] [--overwrite] [--quiet]``: track the bundled sample clip.

The clip (150 frames of two flies, see ``steptrack/data/README.md``) is tracked from its
boxes file with the default bundle by the job ``steptrack track`` runs
(:func:`steptrack.job.run`): the outputs are ``DIR/demo.tracks.csv`` and
``DIR/demo.overlay.mp4``.
"""

from __future__ import annotations

import argparse
from contextlib import ExitStack
from importlib import resources

from ..files.outputs import claim_container
from .common import add_overwrite, log_level


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``demo`` arguments."""
    parser.add_argument(
        "--out", metavar="DIR", default=".", help="output folder (created; default: here)"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted demo (as `steptrack track --resume`)",
    )
    add_overwrite(parser, "demo.tracks.csv and demo.overlay.mp4 of an earlier demo")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def run(args: argparse.Namespace) -> int:
    """Track the sample clip into ``--out``; returns the exit status of the run."""
    from ..data import DEMO_BOXES, DEMO_VIDEO
    from ..job import TrackJob, run

    out = claim_container(args.out)
    data = resources.files("steptrack.data")
    with ExitStack() as stack:
        video = stack.enter_context(resources.as_file(data / DEMO_VIDEO))
        boxes = stack.enter_context(resources.as_file(data / DEMO_BOXES))
        log_level(bool(args.quiet))
        run(
            TrackJob(
                video,
                boxes,
                out=out / "demo.tracks.csv",
                video_out=out / "demo.overlay.mp4",
                quiet=bool(args.quiet),
                resume=bool(args.resume),
                overwrite=bool(args.overwrite),
            )
        )
        return 0
