"""``steptrack track``: track targets through a video from first-frame boxes.

parse -> :class:`TrackJob` -> :func:`steptrack.pipeline.run`. Everything the run needs is
checked while the job is built, before any output file exists: the video opens, the boxes
parse and lie on the start frame, the model loads and every output folder is writable.
Rows stream to ``<out>.partial``, renamed to ``<out>`` when the run completes; an
interrupted run (Ctrl-C, SIGTERM: exit status 130) leaves the ``.partial`` for ``--resume``.

``--resume`` replays the frames already in the ``.partial`` through the tracker without
writing them (this costs as much as tracking them again, but rebuilds the tracker's memory
exactly), then appends the rest, so the final CSV equals an uninterrupted run's.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bundle import DEFAULT_MODEL, Bundle
from ..errors import InputError
from ..io.boxes import BoxSpec
from ..io.video import VideoReader
from ..pipeline import RunStats, Sink, SteppingTracker
from .track_checks import (
    Outputs,
    check_boxes,
    check_numbers,
    check_outputs,
    check_partial,
    given_boxes,
    load_reinit,
    resolve_start_frame,
)

log = logging.getLogger(__name__)

OVERLAY_PCUTOFF = 0.5  # keypoints below this are drawn hollow when --pcutoff is not given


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
        "--model",
        metavar="NAME|DIR",
        help=f"shipped model name or bundle folder (default: {DEFAULT_MODEL})",
    )
    parser.add_argument("--precision", metavar="P", help="graph precision, e.g. fp32 or int8")
    out = parser.add_argument_group("outputs")
    out.add_argument(
        "--out", metavar="CSV", help="tidy tracks CSV (default: ./<video stem>.tracks.csv)"
    )
    out.add_argument("--dlc", metavar="FILE", help="also write DeepLabCut .h5 or .csv")
    out.add_argument("--slp", metavar="FILE", help="also write a SLEAP .slp")
    out.add_argument(
        "--video-out",
        metavar="FILE",
        help=f"also write an overlay video (keypoints under --pcutoff, default {OVERLAY_PCUTOFF}, hollow)",
    )
    parser.add_argument("--start-frame", type=int, metavar="N", help="first frame (default 0)")
    parser.add_argument("--max-frames", type=int, metavar="N", help="track at most N frames")
    parser.add_argument(
        "--pcutoff",
        type=float,
        metavar="P",
        help="write keypoints scoring below P as NaN (scores kept)",
    )
    parser.add_argument("--threads", type=int, metavar="N", help="onnxruntime threads")
    parser.add_argument("--tau", type=float, metavar="T", help="memory-update threshold")
    parser.add_argument(
        "--min-update-interval",
        type=int,
        metavar="N",
        help="at most one memory update every N frames (default: the bundle's)",
    )
    parser.add_argument(
        "--reinit",
        metavar="FILE",
        help='JSON [{"id": ..., "frame": F, "box": [x, y, w, h]}]: restart targets there',
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run from <out>.partial (replays finished frames)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


# -- the job: everything validated, nothing written ---------------------------------------


@dataclass(frozen=True)
class TrackJob:
    """One validated ``steptrack track`` run."""

    video: Path
    start: int  # the frame the boxes are on
    max_frames: int | None
    bundle: Bundle
    precision: str
    ids: tuple[str, ...]
    boxes: np.ndarray  # (T, 4) xywh on the start frame
    outputs: Outputs
    pcutoff: float | None = None
    threads: int | None = None
    tau: float | None = None
    min_update_interval: int | None = None
    reinit: dict[int, dict[str, np.ndarray]] | None = None  # {frame: {id: xywh}}
    resume_after: int | None = None  # last frame already in the .partial
    quiet: bool = False


def make_tracker(job: TrackJob) -> SteppingTracker:
    """The tracker of a job (the seam tests replace with a fake)."""
    from ..tracker import Tracker

    return Tracker(
        job.bundle,
        threads=job.threads,
        tau=job.tau,
        precision=job.precision,
        min_update_interval=job.min_update_interval,
    )


def build_job(
    args: argparse.Namespace, specs: list[BoxSpec] | None, start: int, reader: VideoReader
) -> TrackJob:
    """Validate the rest of the arguments against the open video; creates no file."""
    from .. import bundle as bundles
    from ..io.tracks import partial_path

    if specs is not None:
        check_boxes(specs, reader.width, reader.height, start)
    outputs = check_outputs(args, reader.path)
    bundle = bundles.load(args.model or bundles.DEFAULT_MODEL)
    precision = args.precision or bundle.spec.default_precision
    bundle.graph("frame", precision)  # BundleError when the bundle lacks that precision
    if specs is None:
        from ..autoinit import find_targets

        found = find_targets(
            str(reader.path), int(args.targets), init_frame=start, box_rule=bundle.spec.box_rule
        )
        specs = [
            BoxSpec(str(i), b) for i, b in enumerate(np.asarray(found, np.float64).reshape(-1, 4))
        ]
        check_boxes(specs, reader.width, reader.height, start)
    ids = [s.target_id for s in specs]
    reinit = load_reinit(args.reinit, ids, start, reader.width, reader.height) if args.reinit else {}
    resume_after = None
    part = partial_path(outputs.tracks)
    if args.resume and part.exists():
        resume_after = check_partial(part, ids, bundle.spec.keypoints, start, reader.expected_frames)
    elif args.resume:
        log.debug("no %s to resume; starting from the beginning", part)
    return TrackJob(
        video=reader.path,
        start=start,
        max_frames=args.max_frames,
        bundle=bundle,
        precision=precision,
        ids=tuple(ids),
        boxes=np.stack([s.box for s in specs]),
        outputs=outputs,
        pcutoff=args.pcutoff,
        threads=args.threads,
        tau=args.tau,
        min_update_interval=args.min_update_interval,
        reinit=reinit,
        resume_after=resume_after,
        quiet=bool(args.quiet),
    )


# -- the run -------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    """Entry point of ``steptrack track``: build the job, make the tracker, run it."""
    check_numbers(args)
    specs = given_boxes(args)
    start = resolve_start_frame(args, specs)
    with VideoReader(Path(args.video), start_frame=start, max_frames=args.max_frames) as reader:
        job = build_job(args, specs, start, reader)
        return execute(job, reader, make_tracker(job))


def execute(job: TrackJob, reader: VideoReader, tracker: SteppingTracker) -> int:
    """Track ``reader`` into the job's outputs; returns the exit status."""
    from tqdm import tqdm

    from .. import pipeline
    from ..io.sinks import OverlaySink, TracksSink

    logging.getLogger("steptrack").setLevel(logging.WARNING if job.quiet else logging.INFO)
    if job.resume_after is not None:
        log.info(
            "resuming after frame %d: replaying %d finished frame(s) without writing",
            job.resume_after,
            job.resume_after - job.start + 1,
        )
    spec, out = job.bundle.spec, job.outputs
    with ExitStack() as stack:
        overlay = None
        if out.overlay is not None:  # first: a codec failure must not leave a .partial behind
            draw_cut = job.pcutoff if job.pcutoff is not None else OVERLAY_PCUTOFF
            overlay = OverlaySink(
                out.overlay, reader.fps, (reader.width, reader.height), spec.skeleton, draw_cut
            )
            pipeline.managed(stack, overlay)
        tracks = TracksSink(out.tracks, spec.keypoints, job.ids, job.pcutoff, job.resume_after)
        stack.push(_warn_when_stopped(tracks.writer.partial))  # after tracks.abort()
        pipeline.managed(stack, tracks)
        bar = stack.enter_context(
            tqdm(
                total=reader.expected_frames,
                disable=job.quiet,
                unit="frame",
                file=sys.stderr,
                mininterval=0.5,
                dynamic_ncols=True,
            )
        )
        sinks: list[Sink] = [tracks] if overlay is None else [tracks, overlay]
        stats = pipeline.run(
            reader, tracker, sinks, job.boxes, job.ids, reinit=job.reinit, progress=bar.update
        )
        if job.resume_after is not None and (
            stats.last_index is None or stats.last_index < job.resume_after
        ):
            raise InputError(f"{reader.path}: ended before frame {job.resume_after} of the .partial")
    for f in stats.reinit_unreached:
        log.warning("reinit at frame %d was never reached", f)
    if stats.reinit_unapplied:
        log.warning(
            "reinit of %s never applied (no decodable frame followed)",
            ", ".join(stats.reinit_unapplied),
        )
    written = [str(out.tracks)]
    if out.dlc is not None or out.slp is not None:
        written += _write_extras(job)
    if overlay is not None:
        written.append(str(overlay.path))
    _log_summary(len(job.ids), stats, written)
    return 0


def _warn_when_stopped(partial: Path) -> Callable[..., bool]:
    """An exit callback: on failure, say where the finished frames are and how to resume."""

    def warn(exc_type: type[BaseException] | None, exc: object, tb: object) -> bool:
        if exc_type is not None:
            log.warning(
                "stopped; %s keeps the finished frames: rerun with --resume to continue", partial
            )
        return False

    return warn


def _write_extras(job: TrackJob) -> list[str]:
    """DLC / SLEAP files, made from the finished tracks CSV (so --resume needs no state)."""
    from ..io.tracks import read_tracks

    out, spec = job.outputs, job.bundle.spec
    t = read_tracks(out.tracks)
    done = []
    if out.dlc is not None:
        from ..io.dlc import scorer_name, write_dlc

        write_dlc(
            out.dlc, t.frames, t.keypoints, t.target_ids, t.keypoint_names,
            scorer_name(job.bundle.name),
        )  # fmt: skip
        done.append(str(out.dlc))
    if out.slp is not None:
        from ..io.slp import write_slp

        write_slp(
            out.slp, t.frames, t.keypoints, t.box_score, t.target_ids, t.keypoint_names,
            spec.skeleton, job.video, skeleton_name=job.bundle.name,
        )  # fmt: skip
        done.append(str(out.slp))
    return done


def _log_summary(n_targets: int, s: RunStats, outputs: list[str]) -> None:
    fps = s.frames / s.seconds if s.seconds > 0 else math.nan
    rate = s.updates / s.target_frames if s.target_frames else 0.0
    log.info(
        "%d frames x %d targets in %.1f s (%.1f FPS); memory updates %.1f%%; "
        "lost %d target-frames; %d frame(s) failed to decode",
        s.frames,
        n_targets,
        s.seconds,
        fps,
        100.0 * rate,
        s.lost,
        s.failed,
    )
    log.info("wrote %s", ", ".join(outputs))
