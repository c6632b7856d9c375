"""Run a :class:`~steptrack.job.TrackJob`: plan it, lock its outputs, resume, track, write.

:func:`run` is the whole job behind ``steptrack track``, ``batch`` and ``demo``. Every
output is locked for the run (``<output>.lock``, :class:`~steptrack.files.locks.OutputLock`):
a second run on one of them is refused. Rows stream to ``<out>.partial`` beside a run
record ``<out>.partial.json``; when every frame is tracked the overlay is checked, an image
folder's frame record (``<out stem>.frames.json``) is written, the overlay and then the CSV
are renamed, then the DLC / SLEAP files are written from the finished CSV and the run
record is removed. An interrupted run (Ctrl-C, SIGTERM; a failed write) leaves the
``.partial`` and its record for ``resume``, which refuses a record that differs from this
run's, replays the frames already in the ``.partial`` through the tracker without writing
them (rebuilding the tracker's memory exactly), then appends the rest, so the final CSV
equals an uninterrupted run's.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from contextlib import ExitStack
from typing import TYPE_CHECKING, Any

from ..errors import InputError, OutputError, ParameterError, StepError
from ..files.locks import OutputLock
from ..io.tracks import partial_path
from ..io.video import VideoReader
from ..tracking.pipeline import RunStats, Sink, SteppingTracker
from .checks import given_boxes, resolve_start_frame
from .extras import write_extras, write_sources
from .plan import Plan, build_plan, resolve_resume
from .record import finish_record, finished_record, record_path
from .request import RunSummary, TrackJob

if TYPE_CHECKING:  # onnxruntime loads when a tracker is made, not on import
    from ..model.session import RunnerCache

__all__ = ["OVERLAY_PCUTOFF", "make_tracker", "run", "track"]

log = logging.getLogger(__name__)

OVERLAY_PCUTOFF = 0.5  # keypoints below this are drawn hollow when no pcutoff applies


def make_tracker(plan: Plan, runners: RunnerCache | None = None) -> SteppingTracker:
    """The tracker of a plan, on a runner from ``runners`` (loaded once per model) or a
    freshly loaded one (the seam tests replace with a fake)."""
    from ..model.session import RunnerCache
    from ..tracking.tracker import Tracker

    proposer = None
    if plan.static_camera:
        from ..autoinit.proposals import BlobProposer

        proposer = BlobProposer.from_video(plan.video, plan.start)
    runners = runners if runners is not None else RunnerCache(size=0)
    runner = runners.get(plan.bundle, threads=plan.threads, precision=plan.precision)
    return Tracker(runner, plan.config, proposer)


def track(source: Any = None, boxes: Any = None, **options: Any) -> RunSummary:
    """Track ``source`` (a video or an image folder) from ``boxes`` into a tracks CSV.

    ``source`` (or ``video=``): a path. ``boxes``: ``{id: [x, y, w, h]}``, (N, 4) boxes,
    or a boxes file; omitted, give ``targets=N`` to find the animals automatically.
    ``options``: the other
    :class:`TrackJob` fields (``model``, ``out``, ``dlc``, ``slp``, ``video_out``,
    ``start_frame``, ``max_frames``, ``resume``, ...) and any
    :class:`~steptrack.TrackerConfig` setting (``tau=0.5``, ``pcutoff=0.3``, ...).

    Example:
        >>> steptrack.track("flies.mp4", {"male": [650, 170, 110, 110]}, out="flies.csv")

    Raises:
        ParameterError: a bad value, named. InputError, BundleError, OutputError: an input
            that cannot be used or an output that cannot be written (nothing is left half
            written; see :func:`run`).
    """
    from dataclasses import fields

    if "video" in options:  # the name the docs use for it: an alias of source
        if source is not None:
            raise ParameterError("video", "give the video once, as source or as {name}")
        source = options.pop("video")
        if source is None or not isinstance(source, str | os.PathLike):
            raise ParameterError(
                "video",
                "{name} must be a video file or a folder of images "
                f"(a str or Path), got {source!r}",
            )
    own = {f.name for f in fields(TrackJob)} - {"source", "boxes", "settings"}
    job_args = {"quiet": True, **{k: options.pop(k) for k in list(options) if k in own}}
    return run(TrackJob(source, boxes, settings=options, **job_args))


def run(job: TrackJob, runners: RunnerCache | None = None) -> RunSummary:
    """Check ``job``, lock its outputs and track (or resume); what was done.

    ``runners`` keeps loaded models between jobs (a batch worker's videos); by default the
    model is loaded for this job.
    """
    specs = given_boxes(job)
    start = resolve_start_frame(job, specs)
    with VideoReader(job.source, start_frame=start, max_frames=job.max_frames) as reader:
        plan = build_plan(job, specs, start, reader)
        with ExitStack() as locks:
            for _, p in plan.outputs.finals():
                locks.enter_context(OutputLock(p))
            plan.outputs.claim(job.overwrite, job.resume)  # the output rule, under the locks
            todo = resolve_resume(plan, reader)
            if todo is None:
                return RunSummary(plan.outputs.tracks, status="complete", targets=len(plan.targets))
            return execute(todo, reader, make_tracker(todo, runners))


def execute(plan: Plan, reader: VideoReader, tracker: SteppingTracker) -> RunSummary:
    """Track ``reader`` into the plan's outputs (locked by the caller)."""
    from tqdm import tqdm

    from ..files.atomic import write_text
    from ..io.sinks import OverlaySink, TracksSink
    from ..tracking import pipeline

    spec, out, job = plan.bundle.spec, plan.outputs, plan.job
    record, part = record_path(out.tracks), partial_path(out.tracks)
    if plan.finished:
        log.info("%s is complete; writing the rest of the outputs", out.tracks)
        write_sources(out, reader)
        written = write_extras(out, plan.bundle, plan.video, plan.reserved)
        finish_record(out.tracks, [p for _, p in out.extras()], plan.record, job.max_frames)
        log.info("wrote %s", ", ".join(map(str, written)))
        return RunSummary(out.tracks, tuple(written), "extras", targets=len(plan.targets))
    fresh = plan.resume_after is None
    if fresh:
        write_text(record, json.dumps(plan.record, indent=1) + "\n")
    else:
        log.info("resuming after frame %d: replaying %d finished frame(s) without writing",
                 plan.resume_after, (plan.resume_after or 0) - plan.start + 1)  # fmt: skip
    overlay: OverlaySink | None = None
    tracks: TracksSink | None = None
    pcutoff = plan.config.pcutoff
    try:
        if out.overlay is not None:  # first: a codec failure must not leave a .partial behind
            draw_cut = pcutoff if pcutoff is not None else OVERLAY_PCUTOFF
            overlay = OverlaySink(out.overlay, reader.fps, (reader.width, reader.height),
                                  spec.skeleton, draw_cut, reserved=plan.reserved)  # fmt: skip
        tracks = TracksSink(out.tracks, spec.keypoints, plan.targets, pcutoff, plan.resume_after)
        sinks: list[Sink] = [tracks] if overlay is None else [tracks, overlay]
        with tqdm(total=reader.expected_frames, disable=job.quiet, unit="frame",
                  file=sys.stderr, mininterval=0.5, dynamic_ncols=True) as bar:  # fmt: skip
            stats = pipeline.run(reader, tracker, sinks, plan.boxes, plan.targets,
                                 reinit=plan.reinit, progress=bar.update)  # fmt: skip
        if plan.resume_after is not None and (
            stats.last_index is None or stats.last_index < plan.resume_after
        ):
            raise InputError(
                f"{reader.path}: ended before frame {plan.resume_after} of the .partial"
            )
        # Check every streamed output before renaming any.
        if overlay is not None:
            overlay.finish()
        tracks.finish()
        write_sources(out, reader)  # before the CSV's rename: a finished CSV has its record
        # The run record names the CSV this run finished (its size) before the rename: a
        # later --resume that finds a CSV beside the record writes only the DLC / SLEAP
        # files of this one, never of a CSV another command put there.
        write_text(record, json.dumps(finished_record(plan.record, part), indent=1) + "\n")
        if overlay is not None:
            overlay.commit()
        tracks.commit()
    except KeyboardInterrupt:
        _abort(overlay, tracks)
        log.warning("stopped; %s keeps the finished frames: rerun with --resume to continue", part)
        raise
    except OutputError as e:
        _abort(overlay, tracks)
        raise OutputError(
            f"{e}; {part} keeps the finished frames: rerun with --resume once it can be written"
        ) from None
    except BaseException as e:
        _abort(overlay, tracks)
        if fresh and isinstance(e, StepError):  # the same input fails the same way again
            part.unlink(missing_ok=True)
            record.unlink(missing_ok=True)
        raise
    for f in stats.reinit_unreached:
        log.warning("reinit at frame %d was never reached", f)
    if stats.reinit_unapplied:
        log.warning("reinit of %s never applied (no decodable frame followed)",
                    ", ".join(stats.reinit_unapplied))  # fmt: skip
    written = [out.tracks] + ([out.frames] if out.frames is not None else [])
    if out.dlc is not None or out.slp is not None:
        written += write_extras(out, plan.bundle, plan.video, plan.reserved)
    finish_record(out.tracks, [p for _, p in out.extras()], plan.record, job.max_frames)
    if overlay is not None:
        written.append(overlay.path)
    summary = _summary(out.tracks, written, len(plan.targets), stats)
    _log_summary(summary, stats.target_frames)
    return summary


def _abort(overlay: Sink | None, tracks: Sink | None) -> None:
    """Delete the overlay's temp file and keep the ``.partial``; never raises."""
    for sink in (overlay, tracks):
        if sink is not None:
            try:
                sink.abort()
            except Exception as e:  # noqa: BLE001 - the first failure is the one to report
                log.debug("abort: %s", e)


def _summary(tracks: Any, written: list[Any], n_targets: int, s: RunStats) -> RunSummary:
    return RunSummary(tracks, tuple(written), "done", s.frames, n_targets, s.seconds,
                      s.updates, s.lost, s.reacquired, s.failed, s.reused)  # fmt: skip


def _log_summary(s: RunSummary, target_frames: int) -> None:
    rate = s.updates / target_frames if target_frames else 0.0
    reused = f"; reused {s.reused} target-frames (change test)" if s.reused else ""
    log.info("%d frames x %d targets in %.1f s (%.1f FPS); memory updates %.1f%%; "
             "lost %d target-frames; re-acquired %d time(s); %d frame(s) failed to decode%s",
             s.frames, s.targets, s.seconds, s.fps, 100.0 * rate, s.lost, s.reacquired,
             s.failed, reused)  # fmt: skip
    log.info("wrote %s", ", ".join(map(str, s.written)))
