"""A live run: source, tracker and sinks built in one place, then :func:`steptrack.tracking.pipeline.run`.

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
import signal
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..checks import check_target_count
from ..errors import InputError, ParameterError, ProcessorError, StepError
from ..files.atomic import OutputLock, write_text
from ..files.outputs import check_live_files, claim_live_folder, read_live_record, remove_made
from ..files.records import LIVE_RECORD
from ..io.boxes import BoxSpec
from ..io.redact import install_filter, redact, remove_filter
from ..model.bundle import Bundle
from ..release import __version__
from ..tracker_config import TrackerConfig
from ..tracking.pipeline import RunStats, Sink, SteppingTracker
from ..tracking.tracker import Tracker
from .capture import (
    Capture,
    CaptureConfig,
    LiveSource,
    Opener,
    Reusing,
    SourceStopped,
    open_capture,
    stop_signals,
    wait_open,
)
from .clock import REAL_CLOCK, Clock
from .predict import PredictConfig, PredictingSinks, Predictor
from .publish import ProcessorSink, UdpPublisher, load_processor
from .recorder import KEEP_DROPPED, VideoRecorder, check_codec, recover_videos
from .segments import SegmentedTracks, last_row, recover_partials
from .snapshot import STATE_FILE, ResumedTracker, SnapshotSink, load_state
from .startcheck import BoxCheck, StartCheck
from .status import StatusBoard, StatusServer, parse_serve
from .timing import FrameClock
from .triggers import TriggerSink, make_trigger_sink

log = logging.getLogger(__name__)

RECORD = LIVE_RECORD  # io/records.py names the record files
MIN_SEGMENT_S = 1.0  # shorter segments make a file (and rewrite live.json) every frame
MAX_QUEUE = 64  # frames waiting for the tracker: a 1080p frame is 6 MB, so 64 is ~400 MB


@dataclass(frozen=True)
class LiveOptions:
    """Everything one live run needs (the command's options, checked).

    ``settings`` are :class:`~steptrack.TrackerConfig` settings over the bundle's (``tau``,
    ``pcutoff``...), as a :class:`~steptrack.job.TrackJob`'s: checked on construction
    (:class:`~steptrack.errors.ParameterError` naming the setting), handed to the tracker.
    """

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
    page: bool = False  # --init page: the boxes are drawn on the status page (needs serve)
    page_targets: int | None = None  # --init page --targets N: that many boxes
    check_boxes: bool = True  # given boxes that hold no animal on the first frame: refused
    snapshot_s: float = 5.0
    quiet: bool = False
    record_video: bool = False  # an MP4 beside each segment, frame k = row frame k
    wait_for_source: bool = False  # a camera or stream down at start is waited for (resume too)
    clock: Clock = field(default=REAL_CLOCK, compare=False, repr=False)  # tests: a fake one
    opener: Opener = field(default=open_capture, compare=False, repr=False)  # tests: fakes
    settings: Mapping[str, Any] = field(default_factory=dict)  # TrackerConfig settings
    triggers: Path | None = None  # --triggers rules.toml (steptrack.live.triggers)
    predict: PredictConfig | None = None  # --predict-ms / --predict auto

    def __post_init__(self) -> None:
        object.__setattr__(self, "settings", dict(self.settings))
        if "threads" in self.settings:
            raise ParameterError(
                "threads", "give {name} as LiveOptions.threads, not in its settings"
            )
        TrackerConfig().replace(**self.settings)  # unknown names and ranges, once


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


def _last_frame_of(paths: Sequence[Path]) -> int:
    """The last frame number in these segments (-1: no row)."""
    found = last_row(paths)
    return found[0] if found is not None else -1


class Extras:
    """DLC / SLEAP files of finished segments, written by one worker thread (each file in a
    fresh child process: :func:`steptrack.files.atomic.isolated`)."""

    def __init__(self, bundle: Bundle, options: LiveOptions, video: str) -> None:
        self.bundle, self.options, self.video = bundle, options, video
        self.jobs: queue.Queue[Path | None] = queue.Queue()
        self.thread = threading.Thread(target=self._work, daemon=True, name="steptrack-extras")
        self.thread.start()

    def _work(self) -> None:
        while (path := self.jobs.get()) is not None:
            try:
                self.write(path)
            except Exception as e:  # noqa: BLE001 - the CSV is safe; say what is missing
                log.error("%s: DLC/SLEAP files not written (%s)", path, e)

    def missing(self, path: Path) -> list[Path]:
        """The DLC / SLEAP files of the segment ``path`` that are not there (yet)."""
        o, stem = self.options, path.name[: -len(".tracks.csv")]
        want = [path.with_name(f"{stem}.dlc.{o.dlc}")] if o.dlc else []
        want += [path.with_name(f"{stem}.slp")] if o.slp else []
        return [p for p in want if not p.exists()]

    def write(self, path: Path) -> None:
        """Write the segment's missing extras with the one writer of track, batch and live."""
        from ..job.checks import Outputs
        from ..job.extras import write_extras

        todo = self.missing(path)
        if not todo:
            return
        dlc = next((p for p in todo if p.suffix != ".slp"), None)
        slp = next((p for p in todo if p.suffix == ".slp"), None)
        write_extras(Outputs(path, dlc=dlc, slp=slp), self.bundle, Path(self.video))

    def close(self) -> None:
        """Write what is queued, then end the worker (interrupted: :meth:`stop`)."""
        self.jobs.put(None)
        try:
            self.thread.join()
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        """Drop what is queued, kill and reap the writer child, end the worker."""
        from ..files.atomic import stop_children

        with self.jobs.mutex:
            self.jobs.queue.clear()
        self.jobs.put(None)
        stop_children()
        self.thread.join(10)


def _open_segments(record: dict[str, Any]) -> list[str]:
    """The segments a run record lists as open (their ``.partial`` is the run's own)."""
    names = record.get("open", [])
    return [n for n in names if isinstance(n, str)] if isinstance(names, list) else []


def build(options: LiveOptions) -> Live:
    """Source, tracker and sinks of a live run; the output folder must exist and be locked.

    Nothing is written here (``run_live`` writes ``live.json`` once everything started).
    The steps: the model and tracker (:func:`_load_tracker`), where the run starts
    (:func:`_starting_point`: resumed or fresh), the capture (:func:`_open_capture`, with
    ``--init auto`` :func:`_find_targets`), the DLC / SLEAP worker (:func:`_extras`), the
    sinks (:func:`_make_sinks`).
    """
    o, out = options, Path(options.out_dir)
    bundle, tracker = _load_tracker(o, out)
    start = _starting_point(o, out, bundle, tracker)
    capture = _open_capture(o, start)
    server = None
    if o.auto_targets and not start.resuming:
        _find_targets(capture, o, bundle, start)
    elif o.page and not start.resuming:
        server = _pick_on_page(capture, o, start, tracker)
    try:
        source = LiveSource(capture)
        clock = FrameClock(source, clock=o.clock)
        extras = _extras(o, out, bundle, start)
        hooks = _RecordHooks(out / RECORD, start.record, extras)
        made = _make_sinks(o, out, bundle, tracker, source, clock, start, hooks)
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


def _load_tracker(o: LiveOptions, out: Path) -> tuple[Bundle, Tracker]:
    """The bundle and a fresh tracker (``--record-video``: the video codec checked first)."""
    from ..model import bundle as bundles

    if o.record_video:
        check_codec(out)
    bundle = bundles.load(o.model or bundles.DEFAULT_MODEL)
    tracker = Tracker(bundle, threads=o.threads, precision=o.precision, **o.settings)
    return bundle, tracker


@dataclass
class _Start:
    """Where a run starts: its record, targets and first frame, fresh or resumed."""

    record: dict[str, Any]
    ids: list[str]
    boxes: np.ndarray  # (T, 4) x, y, w, h on the first frame (a snapshot: unused zeros)
    first: int  # the first frame number of this run
    resuming: bool
    tracker: SteppingTracker  # the tracker, or a ResumedTracker over it
    after: tuple[int, float] | None = None  # a resumed run's last row: its gap starts there
    video_size: tuple[int, int] | None = None  # a resumed run's frame size (its videos')


def _starting_point(o: LiveOptions, out: Path, bundle: Bundle, tracker: Tracker) -> _Start:
    """Resume the folder's run or start a fresh one (``--record-video``: the record lists
    its videos).

    A record without a snapshot is a run that never tracked a frame (its start failed or
    was killed before its first snapshot): a fresh start takes it over, ``--resume``
    starts it again from its boxes. ``--resume`` with boxes or ``--init auto`` starts
    afresh when there is no run.
    """
    old = read_live_record(out)  # checked by claim_live_folder: a live run's, or none
    started = old is not None and (out / STATE_FILE).exists()
    if o.resume and (old is not None or not (o.boxes or o.auto_targets or o.page)):
        start = _resumed(out, old, started, tracker)
    else:
        start = _fresh(o, out, old, started, bundle, tracker)
    if o.record_video:
        start.record.setdefault("videos", [])
    return start


def _resumed(out: Path, old: dict[str, Any] | None, started: bool, tracker: Tracker) -> _Start:
    """A resumed run: from its snapshot (or its boxes, when it never tracked a frame); its
    ``.partial`` segments and video temps recovered, a new entry in its ``runs``.

    Raises:
        InputError: no run to resume, or one with neither a snapshot nor boxes.
    """
    if old is None:
        raise InputError(f"{out}: no {RECORD} of an earlier live run to resume")
    record = old
    stepping: SteppingTracker = tracker
    video_size: tuple[int, int] | None = None
    if not started:  # killed before its first snapshot: from its boxes again
        if not record.get("ids") or not record.get("boxes"):
            raise InputError(f"{out}: its live run never tracked a frame (no {STATE_FILE} "
                             "to resume from, no boxes): start it with --boxes, --box or "
                             "--init auto")  # fmt: skip
        meta: dict[str, Any] = {"frame": -1}
        ids, boxes = list(record["ids"]), np.asarray(record["boxes"], float).reshape(-1, 4)
    else:
        meta, states = load_state(out / STATE_FILE)
        stepping = ResumedTracker(tracker, meta, states)
        ids = [s.target_id for s in states]
        boxes = np.zeros((len(ids), 4))
        video_size = (int(meta["width"]), int(meta["height"]))
    opened = _open_segments(record)  # listed before their .partial was made: ours only
    recovered = recover_partials(out, len(ids), opened)
    # a segment finished (renamed into place) but killed before the record listed it as
    # finished is still listed as open: its rows count, or their numbers come twice
    done_open = [n for n in opened if (out / n).is_file()]
    record["segments"] = sorted(
        {*record.get("segments", []), *(p.name for p in recovered), *done_open}
    )
    record["open"] = []  # recovered, or gone
    # (no row at all: the numbers from 0 up to the snapshot's are gaps)
    after = last_row([out / n for n in record["segments"]]) or (-1, math.nan)
    first = max(int(meta["frame"]), after[0], int(record.get("last_frame", -1))) + 1
    record.setdefault("runs", []).append({"started_utc": time.time(), "first_frame": first})
    videos = recover_videos(out)  # a killed run's video temps (--record-video)
    if videos or "videos" in record:
        record["videos"] = [*record.get("videos", []), *videos]
    log.info("resuming %s from frame %d with targets %s", out, first, ", ".join(ids))
    return _Start(record, ids, boxes, first, True, stepping, after, video_size)


def _fresh(
    o: LiveOptions,
    out: Path,
    old: dict[str, Any] | None,
    started: bool,
    bundle: Bundle,
    tracker: Tracker,
) -> _Start:
    """A fresh run's record and targets; an unstarted run's record is taken over (its
    segments kept, the numbering going on after them).

    Raises:
        InputError: the folder holds a started run, or no targets were given.
    """
    if started:
        raise InputError(f"{out} holds a live run already: --resume to continue it, or "
                         "choose another --out")  # fmt: skip
    if not o.boxes and not o.auto_targets and not o.page:
        raise InputError("live needs --boxes (or --box) for the first frame, --init auto "
                         "--targets N, --init page, or --resume")  # fmt: skip
    ids, first = [b.target_id for b in o.boxes], 0
    boxes = np.stack([b.box for b in o.boxes]) if o.boxes else np.zeros((0, 4))
    kept: list[str] = []
    if old is not None:  # an unstarted run's record: taken over, its segments kept
        kept = sorted(
            {
                *old.get("segments", []),
                *(
                    q.name
                    for q in recover_partials(out, len(old.get("ids", [])), _open_segments(old))
                ),
            }
        )
        first = _last_frame_of([out / n for n in kept if (out / n).is_file()]) + 1
        log.info("%s: taking over a live run that never tracked a frame", out)
    record = {"record": 1, "steptrack": __version__, "source": redact(o.source),
              "model": {"name": bundle.name, "path": str(bundle.path)},
              "ids": ids, "boxes": boxes.tolist(), "segment_s": o.segment_s,
              "runs": [{"started_utc": time.time(), "first_frame": first}],
              "segments": kept}  # fmt: skip
    return _Start(record, ids, boxes, first, False, tracker)


def _open_capture(o: LiveOptions, start: _Start) -> Capture:
    """The capture from the run's first frame, opened: a source that does not open fails
    before anything is written (``--record-video``: dropped frames' images kept)."""
    cfg = o.capture
    if o.record_video and not cfg.keep_dropped:  # dropped frames' images go to the video
        cfg = dataclasses.replace(cfg, keep_dropped=KEEP_DROPPED)
    capture = Capture(o.source, cfg, opener=o.opener, first_index=start.first, clock=o.clock,
                      resume_after=start.after)  # fmt: skip
    capture.open()
    return capture


def _find_targets(capture: Capture, o: LiveOptions, bundle: Bundle, start: _Start) -> None:
    """``--init auto``: start the capture, watch the scene, box the animals; the boxes and
    ids go to ``start`` and its record (the capture is joined when this fails)."""
    from .autostart import auto_boxes

    capture.start()
    try:
        boxes = auto_boxes(capture, int(o.auto_targets or 0), bundle.spec.box_rule,
                           o.auto_seconds)  # fmt: skip
    except BaseException:
        capture.join()
        raise
    start.ids = [str(i) for i in range(len(boxes))]
    start.boxes = boxes
    start.record.update(ids=start.ids, boxes=boxes.tolist(), init="auto")


def _pick_on_page(
    capture: Capture, o: LiveOptions, start: _Start, tracker: Tracker
) -> StatusServer:
    """``--init page``: serve the page, print its address and token, wait for the boxes
    drawn there (:mod:`steptrack.live.picker`; checked on their frame by ``tracker``, as
    the first frame's boxes are); they go to ``start`` and its record, and the server,
    still up, is the run's (the capture is joined and the server stopped when this fails)."""
    from .picker import BoxPicker, pick_boxes
    from .startcheck import holds_no_animal

    def check(frame: np.ndarray, boxes: np.ndarray) -> str | None:
        return holds_no_animal(tracker, frame, boxes)  # (the run initialises it again)

    picker = BoxPicker(o.source, o.page_targets, clock=o.clock,
                       check=check if o.check_boxes else None)  # fmt: skip
    server = StatusServer(picker, *parse_serve(o.serve or ""))
    host, port = str(server.address[0]), int(server.address[1])
    url = f"http://{f'[{host}]' if ':' in host else host}:{port}/"
    log.warning("draw the boxes on %s#token=%s (the page asks for token %s)", url,
                picker.token, picker.token)  # fmt: skip
    try:
        capture.start()
        stamp, _, boxes = pick_boxes(capture, picker)
    except BaseException:
        capture.join()
        server.stop()
        raise
    start.ids = [str(i) for i in range(len(boxes))]
    start.boxes = boxes
    start.record.update(ids=start.ids, boxes=boxes.tolist(), init="page",
                        init_frame=stamp.index)  # fmt: skip
    return server


def _extras(o: LiveOptions, out: Path, bundle: Bundle, start: _Start) -> Extras | None:
    """The DLC / SLEAP worker (``--dlc``, ``--slp``); resumed, it is given the finished
    segments whose extras a stop cut short."""
    if not (o.dlc or o.slp):
        return None
    extras = Extras(bundle, o, redact(o.source))
    if start.resuming:
        for name in start.record["segments"]:
            if (out / name).is_file() and extras.missing(out / name):
                extras.jobs.put(out / name)
    return extras


class _RecordHooks:
    """Keep ``live.json`` up to date as segments and videos start and finish (the video
    thread writes it too, hence the lock); a finished segment goes to the extras."""

    def __init__(self, path: Path, record: dict[str, Any], extras: Extras | None) -> None:
        self.path, self.record, self.extras = path, record, extras
        self.lock = threading.Lock()

    def _write(self) -> None:
        write_text(self.path, json.dumps(self.record, indent=1) + "\n")

    def started_segment(self, path: Path) -> None:
        """Listed before its .partial exists: ``--resume`` recovers only these."""
        with self.lock:
            self.record["open"] = sorted({*self.record.get("open", []), path.name})
            self._write()

    def finished(self, path: Path) -> None:
        """A segment renamed into place: listed as finished, its extras queued."""
        with self.lock:
            self.record["segments"] = sorted({*self.record["segments"], path.name})
            self.record["open"] = [n for n in self.record.get("open", []) if n != path.name]
            self._write()
        if self.extras is not None:
            self.extras.jobs.put(path)

    def video_finished(self, entry: dict[str, Any]) -> None:
        """A finished video's entry (``--record-video``)."""
        with self.lock:
            self.record["videos"].append(entry)
            self._write()


@dataclass
class _Sinks:
    """The sinks of a run, in the order they see a frame, and those run_live reads."""

    sinks: list[Sink]
    segments: SegmentedTracks
    start: StartCheck
    board: StatusBoard | None = None
    recorder: VideoRecorder | None = None
    triggers: TriggerSink | None = None


def _make_sinks(
    o: LiveOptions,
    out: Path,
    bundle: Bundle,
    tracker: Tracker,
    source: LiveSource,
    clock: FrameClock,
    start: _Start,
    hooks: _RecordHooks,
) -> _Sinks:
    """Every sink, in order: the clock, the first-frame box check, the triggers,
    publishers, processors (these three under the predictor with ``--predict``), the start
    check, the status board, the segments, the video recorder, the snapshots."""
    # as steptrack track: the bundle's pcutoff (TrackerConfig.from_spec) unless one is given
    segments = SegmentedTracks(out, bundle.spec.keypoints, start.ids, clock, o.segment_s,
                               tracker.config.pcutoff, on_finished=hooks.finished,
                               on_started=hooks.started_segment)  # fmt: skip
    sinks: list[Sink] = [clock]
    if o.check_boxes and not start.resuming and (o.boxes or o.page):  # before any output
        sinks.append(BoxCheck(tracker, tracker.config.lost_threshold))
    pcutoff = tracker.config.pcutoff
    told: list[Sink] = [UdpPublisher(url, clock) for url in o.publish]
    told += [ProcessorSink(load_processor(p), p) for p in o.processors]
    triggers = None
    if o.triggers is not None:  # opened last (ports, sockets), told first (the least late)
        triggers = make_trigger_sink(o.triggers, clock, start.ids, bundle.spec.keypoints, pcutoff)
        told.insert(0, triggers)
    if o.predict is not None and told:
        told = [PredictingSinks(told, Predictor(o.predict, pcutoff), clock)]
    sinks += told
    check = StartCheck()
    sinks.append(check)
    board = None
    if o.serve is not None:
        board = StatusBoard(clock, source, out, bundle.spec.skeleton, label=o.source,
                            start=check)  # fmt: skip
        board.segments = segments
        sinks.append(board)
    sinks.append(segments)
    recorder = None
    if o.record_video:  # after the segments: it sees a rotation on the segment's first frame
        recorder = VideoRecorder(segments, source, clock, source.fps,
                                 on_finished=hooks.video_finished,
                                 size=start.video_size)  # fmt: skip
        sinks.append(recorder)
        if board is not None:
            board.recorder = recorder
    sinks.append(SnapshotSink(out / STATE_FILE, tracker, clock, o.snapshot_s))
    return _Sinks(sinks, segments, check, board, recorder, triggers)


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
    """This run's end in the run record: ended_utc, targets lost at start, the error."""
    run = live.record["runs"][-1]
    run["ended_utc"] = time.time()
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
    last = _last_frame_of(live.segments.finished)
    if last >= 0:
        live.record["last_frame"] = max(last, int(live.record.get("last_frame", -1)))
    _end_record(live, error)
    write_text(out / RECORD, json.dumps(live.record, indent=1) + "\n")


def check_options(options: LiveOptions) -> None:
    """The bounds of a live run's options, checked before anything is loaded or written.

    Raises:
        InputError: too many targets, a segment under :data:`MIN_SEGMENT_S`, a queue over
            :data:`MAX_QUEUE`, ``page`` without ``serve``.
    """
    o = options
    check_target_count(o.page_targets or 0, "--targets")
    check_target_count(o.auto_targets or len(o.boxes), "--targets" if o.auto_targets else
                       "--boxes")  # fmt: skip
    if o.page and o.serve is None:
        raise InputError("--init page needs --serve [HOST:]PORT (the page the boxes are "
                         "drawn on)")  # fmt: skip
    if not o.segment_s >= MIN_SEGMENT_S:
        raise InputError(
            f"--segment {o.segment_s:g}s: segments are at least {MIN_SEGMENT_S:g} "
            "s long (each is a file, and finishing one rewrites live.json)"
        )
    if not 1 <= o.capture.queue_size <= MAX_QUEUE:
        raise InputError(
            f"--queue must be between 1 and {MAX_QUEUE} frames, got {o.capture.queue_size}"
        )


class _StartInterrupted(KeyboardInterrupt):
    """SIGTERM while a live run starts: it stops there, leaving the folder as it was."""


@contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """While a run starts, SIGTERM and SIGHUP raise (so the start's cleanup runs) instead of
    killing the process with the lock and a half-made folder left behind (an ignored SIGHUP,
    under ``nohup``, stays ignored)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: object) -> None:
        raise _StartInterrupted(f"stopped by {signal.Signals(signum).name} while starting")

    sigs = [s for s in stop_signals() if s != signal.SIGINT]  # (SIGINT: KeyboardInterrupt)
    old = {s: signal.signal(s, stop) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextmanager
def _quiet_opencv() -> Iterator[None]:
    """OpenCV's own log lines off for the run (a reconnect printed six FFmpeg warnings);
    the capture logs one line of its own for each failure."""
    try:
        import cv2

        logging_ = cv2.utils.logging
        level = logging_.getLogLevel()
        logging_.setLogLevel(logging_.LOG_LEVEL_SILENT)
    except (ImportError, AttributeError):  # pragma: no cover - an OpenCV without it
        yield
        return
    try:
        yield
    finally:
        logging_.setLogLevel(level)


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
        outer.enter_context(_quiet_opencv())
        with _terminate_as_interrupt():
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
