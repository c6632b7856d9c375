"""``steptrack track``: track targets through a video from first-frame boxes.

The command line is parsed into a :class:`steptrack.job.TrackJob` and run by
:func:`steptrack.job.run`, which checks everything before any output file exists, locks
the outputs, writes the run record and resumes (see :mod:`steptrack.job.execute`). A bad
value is reported under its option (``--tau``), in one line.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError, ParameterError
from ..io.boxes import BoxSpec, parse_box
from ..job import TrackJob
from ..model.bundle import DEFAULT_MODEL
from .common import log_level
from .track_args import add_arguments, option
from .tracker_args import settings_of

__all__ = ["add_arguments", "job_from_args", "run"]


def job_from_args(args: argparse.Namespace) -> TrackJob:
    """The job of parsed ``steptrack track`` arguments (its values checked by TrackJob)."""
    given = [n for n, v in (("--box", args.box), ("--boxes", args.boxes), ("--init", args.init))
             if v]  # fmt: skip
    if len(given) != 1:
        raise InputError(
            "give the targets with exactly one of --box, --boxes or --init auto"
            + (f" (got {' and '.join(given)})" if given else "")
        )
    if args.init and (args.targets is None or args.targets < 1):
        raise InputError("--init auto needs --targets N (N >= 1)")
    if not args.init and (args.targets is not None or args.init_frame is not None):
        raise InputError("--targets and --init-frame go with --init auto")
    boxes: Path | tuple[BoxSpec, ...] | None = Path(args.boxes) if args.boxes else None
    if args.box:
        boxes = tuple(BoxSpec(str(i), parse_box(b.replace(" ", "").split(","), f"--box {b!r}"))
                      for i, b in enumerate(args.box))  # fmt: skip
    return TrackJob(
        source=Path(args.video), boxes=boxes, targets=args.targets, init_frame=args.init_frame,
        model=args.model or DEFAULT_MODEL, precision=args.precision,
        threads=args.threads, out=args.out,
        dlc=args.dlc, slp=args.slp, video_out=args.video_out, start_frame=args.start_frame,
        max_frames=args.max_frames, reinit=args.reinit, static_camera=bool(args.static_camera),
        resume=bool(args.resume), overwrite=bool(args.overwrite), quiet=bool(args.quiet),
        settings=settings_of(args),
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Entry point of ``steptrack track``: parse into a job and run it; the exit status."""
    from ..job import run as run_job

    log_level(bool(getattr(args, "quiet", False)))
    try:
        run_job(job_from_args(args))
    except ParameterError as e:
        raise InputError(e.named(option(e.parameter))) from None
    return 0
