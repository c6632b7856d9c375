"""``steptrack track``: track targets through a video from first-frame boxes.

parse -> :class:`TrackJob` -> :func:`steptrack.pipeline.run`. Everything the run needs is
checked while the job is built, before any output file exists: the video opens, the boxes
parse and lie on the start frame, the model loads, every output folder is writable and no
output (nor its ``.partial``, run record or lock file) is an input or another output. Then
every output is locked for this run (``<output>.lock``, see
:class:`~steptrack.io.atomic.OutputLock`): a second run on one of them is refused.

Rows stream to ``<out>.partial`` beside a run record ``<out>.partial.json``; when every
frame is tracked the overlay is checked, an image folder's frame record (which file each
frame is, ``<out stem>.frames.json``) is written, the overlay and then the CSV are renamed,
then the DLC / SLEAP files are written from the finished CSV and the run record is removed. An interrupted run
(Ctrl-C, SIGTERM: exit status 130; a failed write: status 2) leaves the ``.partial`` and its
record for ``--resume``.

``--resume`` refuses a ``.partial`` whose run record differs from this run (another video,
model, boxes or option), replays the frames already in it through the tracker without
writing them (this costs as much as tracking them again, but rebuilds the tracker's memory
exactly), then appends the rest, so the final CSV equals an uninterrupted run's. A finished
CSV keeps its run record as ``<out>.run.json``: ``--resume`` on it checks that record like
any resume, then says it is complete and does nothing. An existing output is replaced only
with ``--overwrite`` (:mod:`steptrack.io.outputs`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..bundle import Bundle
from ..errors import InputError, OutputError, StepError
from ..io.atomic import OutputLock
from ..io.boxes import BoxSpec
from ..io.tracks import partial_path
from ..io.video import VideoReader
from ..pipeline import RunStats, Sink, SteppingTracker
from .track_args import OVERLAY_PCUTOFF, add_arguments
from .track_checks import (
    Outputs,
    check_boxes,
    check_numbers,
    check_outputs,
    check_partial,
    given_boxes,
    input_paths,
    load_reinit,
    recorded_pcutoff,
    resolve_start_frame,
)
from .track_outputs import write_extras, write_sources
from .track_record import (
    check_done_record,
    check_record,
    finish_record,
    make_record,
    record_path,
    video_identity,
)

__all__ = ["TrackJob", "add_arguments", "build_job", "execute", "make_tracker", "run"]

log = logging.getLogger(__name__)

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
    static_camera: bool = False  # blob proposals for lost targets (steptrack.proposals)
    resume: bool = False  # --resume given
    record: dict[str, Any] = field(default_factory=dict)  # the run record (see track_record)
    reserved: frozenset[Path] = frozenset()  # inputs and every path the run writes
    finished: bool = False  # resumed with the CSV complete: only DLC / SLEAP left to write


def make_tracker(job: TrackJob) -> SteppingTracker:
    """The tracker of a job (the seam tests replace with a fake)."""
    from ..tracker import Tracker

    proposer = None
    if job.static_camera:
        from ..proposals import BlobProposer

        proposer = BlobProposer.from_video(job.video, job.start)
    return Tracker(
        job.bundle,
        threads=job.threads,
        tau=job.tau,
        precision=job.precision,
        min_update_interval=job.min_update_interval,
        proposer=proposer,
    )


def build_job(
    args: argparse.Namespace, specs: list[BoxSpec] | None, start: int, reader: VideoReader
) -> TrackJob:
    """Validate the rest of the arguments against the open video; creates no file."""
    from .. import bundle as bundles
    from ..session import default_threads

    if specs is not None:
        check_boxes(specs, reader.width, reader.height, start)
    bundle = bundles.load(args.model or bundles.DEFAULT_MODEL)
    precision = args.precision or bundle.spec.default_precision
    bundle.graph("frame", precision)  # BundleError when the bundle lacks that precision
    inputs = input_paths(args, bundle, precision)
    outputs = check_outputs(args, reader.path, inputs)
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
    boxes = np.stack([s.box for s in specs])
    pcutoff = args.pcutoff
    if pcutoff is None:
        pcutoff = recorded_pcutoff(bundle.spec)
        if pcutoff is not None:
            log.info("keypoints scoring below %g are written as NaN: the pcutoff model %r "
                     "recorded (--pcutoff changes it)", pcutoff, bundle.name)
    record = make_record(
        video=video_identity(reader.path, reader.frame_count), bundle=bundle,
        precision=precision, start=start, ids=ids, boxes=boxes,
        init="auto" if args.init else "boxes", pcutoff=pcutoff, tau=args.tau,
        min_update_interval=args.min_update_interval,
        threads=args.threads or default_threads(), reinit=reinit,
        static_camera=bool(args.static_camera),
    )  # fmt: skip
    reserved = {reader.path, *(p for _, p in inputs), *(p for _, p in outputs.every_path())}
    return TrackJob(
        video=reader.path,
        start=start,
        max_frames=args.max_frames,
        bundle=bundle,
        precision=precision,
        ids=tuple(ids),
        boxes=boxes,
        outputs=outputs,
        pcutoff=pcutoff,
        threads=args.threads,
        tau=args.tau,
        min_update_interval=args.min_update_interval,
        reinit=reinit,
        quiet=bool(args.quiet),
        static_camera=bool(args.static_camera),
        resume=bool(args.resume),
        record=record,
        reserved=frozenset(reserved),
    )


def resolve_resume(job: TrackJob, reader: VideoReader) -> TrackJob | None:
    """What ``--resume`` continues (under the run's locks); None: the output is complete.

    Raises:
        InputError: the ``.partial`` (or the finished CSV) belongs to another run.
    """
    if not job.resume:
        return job
    tracks = job.outputs.tracks
    part = partial_path(tracks)
    if part.exists():
        check_record(tracks, job.record, part)
        last = check_partial(part, list(job.ids), job.bundle.spec.keypoints, job.start,
                             reader.expected_frames)  # fmt: skip
        return dataclasses.replace(job, resume_after=last)
    if tracks.exists():
        if record_path(tracks).exists():  # the CSV is done; its DLC / SLEAP files are not
            check_record(tracks, job.record, tracks)
            return dataclasses.replace(job, finished=True)
        _check_finished(job)
        log.warning("%s is already complete: nothing to resume", tracks)
        return None
    log.debug("no %s to resume; starting from the beginning", part)
    return job


def _check_finished(job: TrackJob) -> None:
    """A finished tracks CSV is this run's (keypoints, targets, start) and nothing is missing."""
    from ..io.tracks_read import read_tracks

    out = job.outputs
    check_done_record(out.tracks, job.record, job.max_frames)
    t = read_tracks(out.tracks)
    if t.keypoint_names != tuple(job.bundle.spec.keypoints) or t.target_ids != list(job.ids) or (
        len(t.frames) and int(t.frames[0]) != job.start
    ):
        raise InputError(f"{out.tracks}: a finished run with other keypoints, targets or start "
                         "frame; drop --resume to track again")
    for what, p in out.finals()[1:]:
        if not p.exists() and not (what == "overlay video" and p.with_suffix(".avi").exists()):
            raise InputError(f"{out.tracks} is complete but {p} was never written; drop "
                             "--resume to track again")


# -- the run -------------------------------------------------------------------------------


def run(
    args: argparse.Namespace,
    tracker_factory: Callable[[TrackJob], SteppingTracker] | None = None,
) -> int:
    """Entry point of ``steptrack track``: build the job, lock its outputs, run it.

    ``tracker_factory`` (default :func:`make_tracker`) lets a caller that tracks many videos
    in one process reuse a loaded model (``steptrack batch``).
    """
    quiet = bool(getattr(args, "quiet", False))
    logging.getLogger("steptrack").setLevel(logging.WARNING if quiet else logging.INFO)
    check_numbers(args)
    specs = given_boxes(args)
    start = resolve_start_frame(args, specs)
    with VideoReader(Path(args.video), start_frame=start, max_frames=args.max_frames) as reader:
        job = build_job(args, specs, start, reader)
        with ExitStack() as locks:
            for _, p in job.outputs.finals():
                locks.enter_context(OutputLock(p))
            job.outputs.claim(bool(getattr(args, "overwrite", False)), job.resume)
            todo = resolve_resume(job, reader)
            if todo is None:
                return 0
            return execute(todo, reader, (tracker_factory or make_tracker)(todo))


def execute(job: TrackJob, reader: VideoReader, tracker: SteppingTracker) -> int:
    """Track ``reader`` into the job's outputs (locked by the caller); the exit status."""
    from tqdm import tqdm

    from .. import pipeline
    from ..io.atomic import write_text
    from ..io.sinks import OverlaySink, TracksSink

    logging.getLogger("steptrack").setLevel(logging.WARNING if job.quiet else logging.INFO)
    spec, out = job.bundle.spec, job.outputs
    record, part = record_path(out.tracks), partial_path(out.tracks)
    if job.finished:
        log.info("%s is complete; writing the rest of the outputs", out.tracks)
        write_sources(out, reader)
        written = write_extras(out, job.bundle, job.video, job.reserved)
        finish_record(out.tracks, [p for _, p in out.extras()], job.record, job.max_frames)
        log.info("wrote %s", ", ".join(written))
        return 0
    fresh = job.resume_after is None
    if job.resume_after is None:
        write_text(record, json.dumps(job.record, indent=1) + "\n")
    else:
        log.info(
            "resuming after frame %d: replaying %d finished frame(s) without writing",
            job.resume_after,
            job.resume_after - job.start + 1,
        )
    overlay: OverlaySink | None = None
    tracks: TracksSink | None = None
    try:
        if out.overlay is not None:  # first: a codec failure must not leave a .partial behind
            draw_cut = job.pcutoff if job.pcutoff is not None else OVERLAY_PCUTOFF
            overlay = OverlaySink(out.overlay, reader.fps, (reader.width, reader.height),
                                  spec.skeleton, draw_cut, reserved=job.reserved)  # fmt: skip
        tracks = TracksSink(out.tracks, spec.keypoints, job.ids, job.pcutoff, job.resume_after)
        sinks: list[Sink] = [tracks] if overlay is None else [tracks, overlay]
        with tqdm(total=reader.expected_frames, disable=job.quiet, unit="frame",
                  file=sys.stderr, mininterval=0.5, dynamic_ncols=True) as bar:  # fmt: skip
            stats = pipeline.run(
                reader, tracker, sinks, job.boxes, job.ids, reinit=job.reinit,
                progress=bar.update,
            )  # fmt: skip
        if job.resume_after is not None and (
            stats.last_index is None or stats.last_index < job.resume_after
        ):
            raise InputError(f"{reader.path}: ended before frame {job.resume_after} of the .partial")
        # Check every streamed output before renaming any.
        if overlay is not None:
            overlay.finish()
        tracks.finish()
        write_sources(out, reader)  # before the CSV's rename: a finished CSV has its record
        if overlay is not None:
            overlay.commit()
        tracks.commit()
    except KeyboardInterrupt:
        _abort(overlay, tracks)
        log.warning("stopped; %s keeps the finished frames: rerun with --resume to continue", part)
        raise
    except OutputError as e:
        _abort(overlay, tracks)
        raise OutputError(f"{e}; {part} keeps the finished frames: rerun with --resume once "
                          "it can be written") from None
    except BaseException as e:
        _abort(overlay, tracks)
        if fresh and isinstance(e, StepError):  # the same input fails the same way again
            part.unlink(missing_ok=True)
            record.unlink(missing_ok=True)
        raise
    for f in stats.reinit_unreached:
        log.warning("reinit at frame %d was never reached", f)
    if stats.reinit_unapplied:
        log.warning(
            "reinit of %s never applied (no decodable frame followed)",
            ", ".join(stats.reinit_unapplied),
        )
    written = [str(out.tracks)] + ([str(out.frames)] if out.frames is not None else [])
    if out.dlc is not None or out.slp is not None:
        written += write_extras(out, job.bundle, job.video, job.reserved)
    finish_record(out.tracks, [p for _, p in out.extras()], job.record, job.max_frames)
    if overlay is not None:
        written.append(str(overlay.path))
    _log_summary(len(job.ids), stats, written)
    return 0


def _abort(overlay: Sink | None, tracks: Sink | None) -> None:
    """Delete the overlay's temp file and keep the ``.partial``; never raises."""
    for sink in (overlay, tracks):
        if sink is not None:
            try:
                sink.abort()
            except Exception as e:  # noqa: BLE001 - the first failure is the one to report
                log.debug("abort: %s", e)


def _log_summary(n_targets: int, s: RunStats, outputs: list[str]) -> None:
    fps = s.frames / s.seconds if s.seconds > 0 else math.nan
    rate = s.updates / s.target_frames if s.target_frames else 0.0
    log.info(
        "%d frames x %d targets in %.1f s (%.1f FPS); memory updates %.1f%%; "
        "lost %d target-frames; re-acquired %d time(s); %d frame(s) failed to decode",
        s.frames,
        n_targets,
        s.seconds,
        fps,
        100.0 * rate,
        s.lost,
        s.reacquired,
        s.failed,
    )
    log.info("wrote %s", ", ".join(outputs))
