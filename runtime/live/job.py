"""A live run: source, tracker and sinks built in one place, then :func:`steptrack.pipeline.run`.

:func:`build` makes every part from :class:`LiveOptions` (the one function a front end or
the library job re-wires); :func:`run_live` locks the output folder, runs the pipeline and
finishes or aborts every sink. The folder holds the segments (with ``--record-video`` a
video beside each), ``live.json`` (the run record: source, model, ids, boxes, segments,
videos, starts and ends) and ``state.npz`` (the snapshot ``--resume`` continues from).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import queue
import sys
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..bundle import Bundle
from ..errors import InputError, StepError
from ..io.atomic import OutputLock, write_text
from ..io.boxes import BoxSpec
from ..pipeline import RunStats, Sink, SteppingTracker
from .capture import (
    Capture,
    CaptureConfig,
    LiveSource,
    Opener,
    Reusing,
    SourceStopped,
    open_capture,
    wait_open,
)
from .clock import REAL_CLOCK, Clock
from .publish import ProcessorSink, UdpPublisher, load_processor
from .record import KEEP_DROPPED, VideoRecorder, check_codec, recover_videos
from .segments import SUFFIX, SegmentedTracks, last_row, recover_partials
from .snapshot import STATE_FILE, ResumedTracker, SnapshotSink, load_state
from .status import StatusBoard, StatusServer, parse_serve
from .timing import FrameClock

log = logging.getLogger(__name__)

RECORD = "live.json"


@dataclass(frozen=True)
class LiveOptions:
    """Everything one live run needs (the command's options, checked)."""

    source: str
    out_dir: Path
    boxes: tuple[BoxSpec, ...] = ()  # on the first frame; empty with resume
    model: str | None = None
    precision: str | None = None
    threads: int | None = None
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    segment_s: float = 3600.0
    publish: tuple[str, ...] = ()  # udp://HOST:PORT
    processors: tuple[str, ...] = ()  # module:Class
    serve: str | None = None  # [HOST:]PORT
    dlc: str | None = None  # "h5" or "csv": a DeepLabCut file per finished segment
    slp: bool = False  # a SLEAP file per finished segment
    resume: bool = False
    auto_targets: int | None = None  # --init auto --targets N: find the animals first
    auto_seconds: float = 10.0  # how long auto-init watches the scene
    snapshot_s: float = 5.0
    pcutoff: float | None = None
    quiet: bool = False
    record_video: bool = False  # an MP4 beside each segment, frame k = row frame k
    wait_for_source: bool = False  # a camera or stream down at start is waited for (resume too)
    clock: Clock = field(default=REAL_CLOCK, compare=False, repr=False)  # tests: a fake one
    opener: Opener = field(default=open_capture, compare=False, repr=False)  # tests: fakes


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


def _unstarted(out: Path, record: dict[str, Any]) -> bool:
    """A recorded run killed before its first snapshot: no ``state.npz`` and no row yet
    (its record has the boxes to start from again)."""
    if (out / STATE_FILE).exists() or not record.get("boxes"):
        return False
    return last_row(sorted(out.glob(f"*{SUFFIX}*"))) is None


class Extras:
    """DLC / SLEAP files of finished segments, written by one worker thread."""

    def __init__(self, bundle: Bundle, options: LiveOptions) -> None:
        self.bundle, self.options = bundle, options
        self.jobs: queue.Queue[Path | None] = queue.Queue()
        self.thread = threading.Thread(target=self._work, daemon=True, name="steptrack-extras")
        self.thread.start()

    def _work(self) -> None:
        while (path := self.jobs.get()) is not None:
            try:
                self.write(path)
            except Exception as e:  # noqa: BLE001 - the CSV is safe; say what is missing
                log.error("%s: DLC/SLEAP files not written (%s)", path, e)

    def write(self, path: Path) -> None:
        from ..io.tracks_read import read_tracks

        t, o, stem = read_tracks(path), self.options, path.name[: -len(".tracks.csv")]
        if o.dlc:
            from ..io.dlc import scorer_name, write_dlc

            write_dlc(path.with_name(f"{stem}.dlc.{o.dlc}"), t.frames, t.keypoints, t.target_ids,
                      t.keypoint_names, scorer_name(self.bundle.name))  # fmt: skip
        if o.slp:
            from ..io.slp import write_slp

            write_slp(path.with_name(f"{stem}.slp"), t.frames, t.keypoints, t.box_score,
                      t.target_ids, t.keypoint_names, self.bundle.spec.skeleton, o.source,
                      skeleton_name=self.bundle.name)  # fmt: skip

    def close(self) -> None:
        self.jobs.put(None)
        self.thread.join()


def build(options: LiveOptions) -> Live:
    """Source, tracker and sinks of a live run; the output folder must exist and be locked."""
    from .. import bundle as bundles
    from ..tracker import Tracker

    o, out = options, Path(options.out_dir)
    if o.record_video:
        check_codec(out)
    bundle = bundles.load(o.model or bundles.DEFAULT_MODEL)
    tracker = Tracker(bundle, threads=o.threads, precision=o.precision)
    stepping: SteppingTracker = tracker
    record_path = out / RECORD
    resuming = o.resume and (record_path.exists() or not (o.boxes or o.auto_targets))
    after: tuple[int, float] | None = None  # a resumed run's last row: its gap starts there
    video_size: tuple[int, int] | None = None
    if resuming:  # (--resume with boxes or --init auto starts afresh when there is no run)
        if not record_path.exists():
            raise InputError(f"{out}: no {RECORD} of an earlier live run to resume")
        record = json.loads(record_path.read_text(encoding="utf-8"))
        if _unstarted(out, record):  # killed before its first snapshot: from its boxes again
            meta: dict[str, Any] = {"frame": -1}
            ids, boxes = list(record["ids"]), np.asarray(record["boxes"], float).reshape(-1, 4)
        else:
            meta, states = load_state(out / STATE_FILE)
            stepping = ResumedTracker(tracker, meta, states)
            ids = [s.target_id for s in states]
            boxes = np.zeros((len(ids), 4))
            video_size = (int(meta["width"]), int(meta["height"]))
        recover_partials(out, len(ids))
        # every finished segment in the folder: a run killed between finishing one and
        # writing its record has not listed it (its rows count, or their numbers come twice)
        on_disk = (p.name for p in out.glob(f"*{SUFFIX}"))
        record["segments"] = sorted({*record.get("segments", []), *on_disk})
        # (no row at all: the numbers from 0 up to the snapshot's are gaps)
        after = last_row([out / n for n in record["segments"]]) or (-1, math.nan)
        first = max(int(meta["frame"]), after[0], int(record.get("last_frame", -1))) + 1
        record.setdefault("runs", []).append({"started_utc": time.time(), "first_frame": first})
        videos = recover_videos(out)  # a killed run's video temps (--record-video)
        if videos or "videos" in record:
            record["videos"] = [*record.get("videos", []), *videos]
        log.info("resuming %s from frame %d with targets %s", out, first, ", ".join(ids))
    else:
        if record_path.exists():
            raise InputError(f"{out} holds a live run already: --resume to continue it, or "
                             "choose another --out")  # fmt: skip
        if not o.boxes and not o.auto_targets:
            raise InputError("live needs --boxes (or --box) for the first frame, --init auto "
                             "--targets N, or --resume")  # fmt: skip
        ids, first = [b.target_id for b in o.boxes], 0
        boxes = np.stack([b.box for b in o.boxes]) if o.boxes else np.zeros((0, 4))
        record = {"record": 1, "steptrack": __version__, "source": o.source,
                  "model": {"name": bundle.name, "path": str(bundle.path)},
                  "ids": ids, "boxes": boxes.tolist(), "segment_s": o.segment_s,
                  "runs": [{"started_utc": time.time(), "first_frame": 0}], "segments": []}  # fmt: skip
    if o.record_video:
        record.setdefault("videos", [])
    cfg = o.capture
    if o.record_video and not cfg.keep_dropped:  # dropped frames' images go to the video
        cfg = dataclasses.replace(cfg, keep_dropped=KEEP_DROPPED)
    capture = Capture(o.source, cfg, opener=o.opener, first_index=first, clock=o.clock,
                      resume_after=after)  # fmt: skip
    capture.open()  # a source that does not open fails before anything is written
    if o.auto_targets and not resuming:
        from .autostart import auto_boxes

        capture.start()
        try:
            boxes = auto_boxes(capture, o.auto_targets, bundle.spec.box_rule, o.auto_seconds)
        except BaseException:
            capture.join()
            raise
        ids = [str(i) for i in range(len(boxes))]
        record.update(ids=ids, boxes=boxes.tolist(), init="auto")
    source = LiveSource(capture)
    clock = FrameClock(source, clock=o.clock)
    extras = Extras(bundle, o) if (o.dlc or o.slp) else None
    live_record, record_lock = record, threading.Lock()  # the video thread writes it too

    def finished(path: Path) -> None:
        with record_lock:
            live_record["segments"] = sorted({*live_record["segments"], path.name})
            write_text(record_path, json.dumps(live_record, indent=1) + "\n")
        if extras is not None:
            extras.jobs.put(path)

    def video_finished(entry: dict[str, Any]) -> None:
        with record_lock:
            live_record["videos"].append(entry)
            write_text(record_path, json.dumps(live_record, indent=1) + "\n")

    # as steptrack track: the bundle's pcutoff (TrackerConfig.from_spec) unless one is given
    pcutoff = o.pcutoff if o.pcutoff is not None else tracker.config.pcutoff
    segments = SegmentedTracks(out, bundle.spec.keypoints, ids, clock, o.segment_s, pcutoff,
                               on_finished=finished)  # fmt: skip
    sinks: list[Sink] = [clock]
    sinks += [UdpPublisher(url, clock) for url in o.publish]
    sinks += [ProcessorSink(load_processor(p)) for p in o.processors]
    board = None
    if o.serve is not None:
        board = StatusBoard(clock, source, out, bundle.spec.skeleton)
        sinks.append(board)
    if board is not None:
        board.segments = segments
    sinks.append(segments)
    recorder = None
    if o.record_video:  # after the segments: it sees a rotation on the segment's first frame
        recorder = VideoRecorder(segments, source, clock, source.fps, on_finished=video_finished,
                                 size=video_size)  # fmt: skip
        sinks.append(recorder)
        if board is not None:
            board.recorder = recorder
    sinks.append(SnapshotSink(out / STATE_FILE, tracker, clock, o.snapshot_s))
    write_text(record_path, json.dumps(record, indent=1) + "\n")
    return Live(o, bundle, source, stepping, sinks, boxes, ids, clock, segments, board, record,
                extras, resuming, recorder)  # fmt: skip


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


def run_live(options: LiveOptions) -> LiveSummary:
    """Run ``steptrack live``: lock the folder, build, track until the end, finish the sinks.

    Raises:
        InputError / OutputError: bad options, a source that does not open (with
            ``resume`` or ``wait_for_source``, a camera or stream is waited for: a signal
            then ends the run with nothing tracked), a folder in use.
        KeyboardInterrupt: a second Ctrl-C / SIGTERM (the first one ends the run cleanly).
    """
    from tqdm import tqdm

    from .. import pipeline

    out = Path(options.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with ExitStack() as stack:
        stack.enter_context(OutputLock(out / "live"))
        reuse = None
        if options.resume or options.wait_for_source:  # (a service restarts it: wait)
            try:
                cap = wait_open(options.source, options.capture, options.opener, options.clock)
            except SourceStopped as e:
                return LiveSummary(RunStats(), {}, (), 0, 0, 0, 0, e.reason)
            reuse = Reusing(cap, options.opener)
            options = dataclasses.replace(options, opener=reuse)
        try:
            live = build(options)
        finally:
            if reuse is not None:
                reuse.release_unused()
        server = None
        if options.serve is not None and live.board is not None:
            server = StatusServer(live.board, *parse_serve(options.serve))
            stack.callback(server.stop)
        try:
            with tqdm(disable=options.quiet, unit="frame", file=sys.stderr, mininterval=1.0,
                      dynamic_ncols=True) as bar:  # fmt: skip
                stats = pipeline.run(live.source, live.tracker, live.sinks, live.boxes, live.ids,
                                     progress=bar.update)  # fmt: skip
        except BaseException as e:
            for s in live.sinks:
                s.abort()
            if live.extras is not None:
                live.extras.close()
            if isinstance(e, StepError) and not live.resumed and live.segments.path is None:
                (out / RECORD).unlink(missing_ok=True)  # nothing tracked: no run to resume
            raise
        _close_all(live)
        if stats.last_index is not None:
            live.record["last_frame"] = int(stats.last_index)
        live.record["runs"][-1]["ended_utc"] = time.time()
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
