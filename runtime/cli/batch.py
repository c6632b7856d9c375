"""``steptrack batch MANIFEST --out DIR``: many videos on a Dask cluster (needs steptrack[batch]).

MANIFEST is a CSV (``video`` plus optional ``boxes``, ``init``, ``targets``, ``model``,
``start_frame``, ``max_frames``), a folder of videos or a glob; ``--boxes``, ``--init auto
--targets N``, ``--model``, ``--start-frame`` and ``--max-frames`` fill what a row leaves
empty. Each video is one tracking job (:class:`steptrack.job.TrackJob`, what
``steptrack track`` runs) on a worker; ``DIR/summary.csv`` has a row
per video. Exit status 0 when every video is done or skipped, 1 when any failed, 2 on bad
input (a one-line error, nothing tracked).
"""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path

from ..errors import InputError
from .common import add_overwrite, log_level

log = logging.getLogger("steptrack.batch")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``batch`` arguments."""
    parser.add_argument(
        "manifest", metavar="MANIFEST", help="manifest CSV, folder of videos, or quoted glob"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    cluster = parser.add_argument_group("cluster")
    cluster.add_argument(
        "--workers", type=int, metavar="N",
        help="worker processes of the local cluster (default: cores / threads per worker)",
    )  # fmt: skip
    cluster.add_argument(
        "--threads-per-worker", type=int, default=1, metavar="T",
        help="onnxruntime threads of each worker's tracker (default 1)",
    )  # fmt: skip
    cluster.add_argument(
        "--scheduler", metavar="ADDRESS",
        help="use the running Dask cluster at ADDRESS (e.g. tcp://host:8786) instead",
    )  # fmt: skip
    cluster.add_argument(
        "--retries", type=int, default=2, metavar="R",
        help="tries after a task failed or its worker died (default 2)",
    )  # fmt: skip
    parser.add_argument(
        "--resume", action="store_true",
        help="skip videos whose outputs are complete and made from the same inputs",
    )  # fmt: skip
    fmt = parser.add_argument_group("outputs besides DIR/<video>.tracks.csv")
    fmt.add_argument(
        "--dlc", nargs="?", const="h5", choices=["h5", "csv"],
        help="DeepLabCut DIR/<video>.dlc.h5 (or .dlc.csv with --dlc csv)",
    )  # fmt: skip
    fmt.add_argument("--slp", action="store_true", help="SLEAP DIR/<video>.slp")
    fmt.add_argument("--video-out", action="store_true", help="overlay DIR/<video>.overlay.mp4")
    each = parser.add_argument_group("defaults for every video (a manifest cell wins)")
    each.add_argument("--boxes", metavar="FILE", help="boxes file")
    each.add_argument("--init", choices=["auto"], help="find the animals automatically")
    each.add_argument("--targets", type=int, metavar="N", help="number of animals (--init auto)")
    each.add_argument("--model", metavar="NAME|DIR", help="shipped model name or bundle folder")
    each.add_argument("--start-frame", type=int, metavar="N", help="first frame")
    each.add_argument("--max-frames", type=int, metavar="N", help="track at most N frames")
    each.add_argument(
        "--static-camera", action="store_true",
        help="the cameras do not move: lost targets are looked for on background blobs first",
    )  # fmt: skip
    add_overwrite(parser, "outputs in --out (each video's, and summary.csv)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def _check(args: argparse.Namespace) -> None:
    for flag, value, low in (
        ("--workers", args.workers, 1), ("--threads-per-worker", args.threads_per_worker, 1),
        ("--retries", args.retries, 0), ("--targets", args.targets, 1),
        ("--start-frame", args.start_frame, 0), ("--max-frames", args.max_frames, 1),
    ):  # fmt: skip
        if value is not None and value < low:
            raise InputError(f"{flag} must be >= {low}, got {value}")
    if args.scheduler and args.workers is not None:
        raise InputError("--workers sets up a local cluster; --scheduler uses a running one")
    if args.boxes and args.init:
        raise InputError("give --boxes or --init auto, not both")
    if args.targets is not None and not args.init:
        raise InputError("--targets goes with --init auto")


def _check_formats(args: argparse.Namespace, out: Path) -> None:
    """Fail before any tracking when a chosen format's package is missing here."""
    from ..io.dlc import check_dlc_path
    from ..io.slp import check_slp_path

    if args.dlc:
        check_dlc_path(out / f"check.dlc.{args.dlc}")
    if args.slp:
        check_slp_path(out / "check.slp")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``steptrack batch``; 0 all done or skipped, 1 some failed."""
    from ..batch.run import BatchOptions, require_distributed, run_batch
    from ..batch.tasks import Formats
    from ..batch.videos import Entry, load_entries

    require_distributed()
    log_level(args.quiet)
    _check(args)
    defaults = Entry(
        video=Path(),
        boxes=Path(args.boxes).resolve() if args.boxes else None,
        init=args.init,
        targets=args.targets,
        model=(
            str(Path(args.model).resolve())
            if args.model and Path(args.model).is_dir()
            else args.model
        ),  # fmt: skip
        start_frame=args.start_frame,
        max_frames=args.max_frames,
    )
    entries = load_entries(args.manifest, defaults)
    out = Path(args.out)
    _check_formats(args, out)
    threads = args.threads_per_worker
    workers = args.workers or max(1, (os.cpu_count() or 1) // threads)
    options = BatchOptions(
        out_dir=out,
        workers=workers,
        threads_per_worker=threads,
        scheduler=args.scheduler,
        resume=args.resume,
        retries=args.retries,
        formats=Formats(dlc=args.dlc, slp=args.slp, overlay=args.video_out),
        static_camera=args.static_camera,
        quiet=args.quiet,
        overwrite=args.overwrite,
    )
    result = run_batch(entries, options)
    done, failed, skipped = (result.count(s) for s in ("done", "failed", "skipped"))
    log.info(
        "%d video(s): %d done, %d failed, %d skipped in %.1f s; wrote %s",
        len(result.rows), done, failed, skipped, result.seconds, result.summary,
    )  # fmt: skip
    for row in result.rows:
        if row["status"] == "failed":
            log.warning("%s failed: %s", row["video"], row["error"])
    return 1 if failed else 0
