"""A live run: source, tracker and sinks built in one place, then :func:`steptrack.tracking.pipeline.run`.

:func:`build` makes every part from :class:`LiveOptions` (the one function a front end or
the library job re-wires); :func:`run_live` locks the output folder, runs the pipeline and
finishes or aborts every sink. The folder holds the segments (with ``--record-video`` a
video beside each), ``live.json`` (the run record: source, model, ids, boxes, segments,
videos, starts and ends) and ``state.npz`` (the snapshot ``--resume`` continues from).
The parts have modules of their own: the options and their bounds
(:mod:`steptrack.live.options`), where the run starts (:mod:`steptrack.live.startup`), its
sinks (:mod:`steptrack.live.sinks`), the DLC / SLEAP worker (:mod:`steptrack.live.extras`)
and the stop signals (:mod:`steptrack.live.signals`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ProcessorError, StepError
from ..files.atomic import write_text
from ..files.locks import OutputLock
from ..files.outputs import check_live_files, claim_live_folder, remove_made
from ..files.records import LIVE_RECORD
from ..io.cvlog import quiet_opencv
from ..io.redact import install_filter, redact, remove_filter
from ..model.bundle import Bundle
from ..tracking.pipeline import RunStats, Sink, SteppingTracker
from .capture import LiveSource
from .extras import Extras as Extras  # (there now: importable from here too)
from .options import MAX_QUEUE as MAX_QUEUE  # (there now: importable from here too)
from .options import MIN_SEGMENT_S as MIN_SEGMENT_S
from .options import LiveOptions as LiveOptions
from .options import check_options
from .recorder import VideoRecorder
from .segments import SegmentedTracks
from .signals import terminate_as_interrupt
from .sinks import RecordHooks, make_sinks
from .sources import Reusing, SourceStopped, wait_open
from .startcheck import StartCheck
from .startup import (
    find_targets,
    last_frame_of,
    load_tracker,
    open_capture_at,
    pick_on_page,
    start_extras,
    starting_point,
)
from .status import StatusBoard, StatusServer, parse_serve
from .timing import FrameClock
from .triggers import TriggerSink

log = logging.getLogger(__name__)

RECORD = LIVE_RECORD  # io/records.py names the record files


@dataclass
class Live:
    """The built parts of a run."""

    options: LiveOptions
    bundle: Bundle
    source: LiveSource
    tracker: SteppingTracker
    sinks: list[Sink]
    boxes: np.ndarray
    ids: list[str]
    clock: FrameClock
    segments: SegmentedTracks
    board: StatusBoard | None = None
    record: dict[str, Any] = field(default_factory=dict)
    extras: Any = None
    resumed: bool = False  # continues an earlier run of the folder
    recorder: VideoRecorder | None = None
    start: StartCheck | None = None  # targets lost at start
    triggers: TriggerSink | None = None  # --triggers: its counters go to live.json
    server: StatusServer | None = None  # --init page: the page's server, up already


def build(options: LiveOptions) -> Live:
    """Source, tracker and sinks of a live run; the output folder must exist and be locked.

    Nothing is written here (``run_live`` writes ``live.json`` once everything started).
    The steps: the model and tracker (:func:`load_tracker`), where the run starts
    (:func:`starting_point`: resumed or fresh), the capture (:func:`open_capture_at`, with
    ``--init auto`` :func:`find_targets`), the DLC / SLEAP worker (:func:`start_extras`), the
    sinks (:func:`make_sinks`).
    """
    o, out = options, Path(options.out_dir)
    bundle, tracker = load_tracker(o, out)
    start = starting_point(o, out, bundle, tracker)
    capture = open_capture_at(o, start)
    camera = getattr(capture, "camera", None)  # a GenICam camera's settings, read back
    if camera is not None:
        start.record["runs"][-1]["camera"] = camera
    server = None
    if o.auto_targets and not start.resuming:
        find_targets(capture, o, bundle, start)
    elif o.page and not start.resuming:
        server = pick_on_page(capture, o, start, tracker)
    try:
        source = LiveSource(capture)
        clock = FrameClock(source, clock=o.clock)
        extras = start_extras(o, out, bundle, start)
        hooks = RecordHooks(out / RECORD, start.record, extras)
        made = make_sinks(o, out, bundle, tracker, source, clock, start, hooks)
    except BaseException:
        if server is not None:
            server.stop()
            capture.join()
        raise
    # live.json is written by run_live once the status server listens: a start that fails
    # leaves the folder as it found it.
    return Live(o, bundle, source, start.tracker, made.sinks, start.boxes, start.ids, clock,
                made.segments, made.board, start.record, extras, start.resuming,
                made.recorder, start=made.start, triggers=made.triggers,
                server=server)  # fmt: skip


@dataclass(frozen=True)
class LiveSummary:
    """What a finished live run did."""

    stats: RunStats
    latency: dict[str, Any]
    segments: tuple[Path, ...]
    captured: int
    dropped: int
    gap_frames: int
    reconnects: int
    stopped_by: str | None
    videos: tuple[Path, ...] = ()  # --record-video: this run's finished videos
    video: dict[str, Any] = field(default_factory=dict)  # the recorder's counters


def _close_all(live: Live) -> None:
    """Close every sink (then the DLC / SLEAP worker) even when one fails; the first error
    is raised after the rest are closed."""
    error: BaseException | None = None
    for s in live.sinks:
        try:
            s.close()
        except Exception as e:  # noqa: BLE001 - re-raised below, once the rest are closed
            error = error or e
    if live.extras is not None:
        live.extras.close()
    if error is not None:
        raise error


def _end_record(live: Live, error: StepError | None = None) -> None:
    """This run's end in the run record: ended_utc, the capture's counters, targets lost at
    start, the error."""
    run = live.record["runs"][-1]
    run["ended_utc"] = time.time()
    cap = live.source.capture
    run["capture"] = {"captured": cap.captured, "dropped": cap.dropped, "lost": cap.lost,
                      "gap_frames": cap.gap_frames, "reconnects": cap.reconnects}  # fmt: skip
    if getattr(cap, "camera", None) is not None:  # after a reconnect: the camera opened last
        run["camera"] = cap.camera
    if live.start is not None and live.start.lost_at_start:
        run["lost_at_start"] = dict(live.start.lost_at_start)
    if live.triggers is not None:
        run["triggers"] = live.triggers.status()
    if error is not None:
        run["error"] = str(error)


def _processor_failed(live: Live, out: Path, error: ProcessorError) -> None:
    """A processor raised: stop the source, finish every sink (no .partial is left) and
    record the error in ``live.json``."""
    live.source.stop("processor error")
    live.source.capture.join()
    try:
        _close_all(live)
    except Exception as e:  # noqa: BLE001 - the processor's error is the one raised
        if e is not error:
            log.warning("%s", e)
    last = last_frame_of(live.segments.finished)
    if last >= 0:
        live.record["last_frame"] = max(last, int(live.record.get("last_frame", -1)))
    _end_record(live, error)
    write_text(out / RECORD, json.dumps(live.record, indent=1) + "\n")


def _discard(live: Live) -> None:
    """Undo a built run that never started: sinks aborted, workers stopped, source closed."""
    for sink in live.sinks:
        try:
            sink.abort()
        except Exception as e:  # noqa: BLE001 - the start's own failure is the one reported
            log.debug("abort: %s", e)
    if live.extras is not None:
        live.extras.close()
    capture = live.source.capture
    capture.join()
    cap = getattr(capture, "_cap", None)  # opened, reader thread never started
    if cap is not None:
        cap.release()


def run_live(options: LiveOptions) -> LiveSummary:
    """Run ``steptrack live``: lock the folder, build, track until the end, finish the sinks.

    The source's credentials never reach the log or an error message (:mod:`steptrack.io.redact`).
    Start-up order (a start that fails, or is stopped, leaves the folder as it found it):
    the options' bounds and ``--serve`` address; the folder claimed (made when missing);
    its lock; its ``live.json`` / ``state.npz`` checked; the model, source and sinks; the
    status server bound; only then ``live.json`` written.

    Raises:
        InputError / OutputError: bad options, a source that does not open (with
            ``resume`` or ``wait_for_source``, a camera or stream is waited for: a signal
            then ends the run with nothing tracked), a folder in use.
        ProcessorError: a processor raised (the segments are finished, live.json says so).
        KeyboardInterrupt: a second Ctrl-C / SIGTERM (the first one ends the run cleanly).
    """
    installed = install_filter()
    try:
        return _run_live(options)
    except StepError as e:
        e.args = (redact(str(e)),)
        raise
    finally:
        remove_filter(installed)


def _run_live(options: LiveOptions) -> LiveSummary:
    """:func:`run_live`, its credentials filter aside."""
    from tqdm import tqdm

    from ..tracking import pipeline

    check_options(options)
    serve = parse_serve(options.serve) if options.serve is not None else None
    out = Path(options.out_dir)
    wrote = False
    stopped: str | None = None  # a signal while the source was waited for
    with ExitStack() as outer:
        outer.enter_context(quiet_opencv())
        with terminate_as_interrupt():
            made = claim_live_folder(out)
            try:
                with ExitStack() as start:
                    start.enter_context(OutputLock(out / "live", subject=f"{out} (a live run)"))
                    check_live_files(out)  # again, under the lock
                    reuse = None
                    if options.resume or options.wait_for_source:  # (a service restarts it)
                        try:
                            cap = wait_open(options.source, options.capture, options.opener,
                                            options.clock)  # fmt: skip
                            reuse = Reusing(cap, options.opener)
                            options = dataclasses.replace(options, opener=reuse)
                        except SourceStopped as e:
                            stopped = e.reason
                    if stopped is None:
                        try:
                            live = build(options)
                        finally:
                            if reuse is not None:
                                reuse.release_unused()
                        try:
                            if serve is not None and live.board is not None:
                                server = live.server or StatusServer(live.board, *serve)
                                server.board = live.board  # (--init page: the picker's)
                                start.callback(server.stop)
                            write_text(out / RECORD, json.dumps(live.record, indent=1) + "\n")
                        except BaseException:
                            _discard(live)
                            raise
                        wrote = True
                        stack = start.pop_all()
            except BaseException:
                remove_made(made)
                raise
            if stopped is not None:  # nothing was written: the folder as it was found
                remove_made(made)
                return LiveSummary(RunStats(), {}, (), 0, 0, 0, 0, stopped)
        outer.enter_context(stack)
        try:
            with tqdm(disable=options.quiet, unit="frame", file=sys.stderr, mininterval=1.0,
                      dynamic_ncols=True) as bar:  # fmt: skip
                stats = pipeline.run(live.source, live.tracker, live.sinks, live.boxes, live.ids,
                                     progress=bar.update)  # fmt: skip
        except ProcessorError as e:
            _processor_failed(live, out, e)
            raise
        except BaseException as e:
            for s in live.sinks:
                s.abort()
            if live.extras is not None:
                if isinstance(e, KeyboardInterrupt):
                    live.extras.stop()
                else:
                    live.extras.close()
            if (
                wrote
                and isinstance(e, StepError)
                and not live.resumed
                and live.segments.path is None
                and not live.record["segments"]
            ):
                (out / RECORD).unlink(missing_ok=True)  # nothing tracked: no run to resume
                stack.close()
                remove_made(made)
            raise
        try:
            _close_all(live)
        except ProcessorError as e:  # a processor's close(): the rest are closed
            if stats.last_index is not None:
                live.record["last_frame"] = int(stats.last_index)
            _end_record(live, e)
            write_text(out / RECORD, json.dumps(live.record, indent=1) + "\n")
            raise
        if stats.last_index is not None:
            live.record["last_frame"] = int(stats.last_index)
        _end_record(live)
        if live.recorder is not None:  # this run's overflows, repeated and black frames
            live.record["runs"][-1]["video"] = live.recorder.status()
        write_text(out / RECORD, json.dumps(live.record, indent=1) + "\n")
    cap = live.source.capture
    summary = LiveSummary(stats, live.clock.latencies.summary(), tuple(live.segments.finished),
                          cap.captured, cap.dropped, cap.gap_frames, cap.reconnects,
                          live.source.stopped_by)  # fmt: skip
    if live.recorder is not None:
        summary = dataclasses.replace(
            summary, videos=tuple(out / e["video"] for e in live.recorder.finished),
            video=live.recorder.status())  # fmt: skip
    log.info("%d frames (%d dropped, %d in gaps, %d reconnect(s)); capture->pose p50 %s ms, "
             "p95 %s ms; %d segment(s) in %s", stats.frames, cap.dropped, cap.gap_frames,
             cap.reconnects, summary.latency.get("pose_p50_ms"),
             summary.latency.get("pose_p95_ms"), len(summary.segments), out)  # fmt: skip
    return summary
