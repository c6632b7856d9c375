"""The sinks of a live run, in the order they see a frame, and the hooks that keep its record.

:func:`make_sinks` makes every sink of a run (the clock first, the snapshots last: its
docstring gives the order and why); :class:`RecordHooks` keeps ``live.json`` up to date
as segments and videos start and finish, and hands each finished segment to the DLC /
SLEAP worker (:class:`steptrack.live.extras.Extras`).
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..files.atomic import write_text
from ..model.bundle import Bundle
from ..tracking.pipeline import Sink
from ..tracking.tracker import Tracker
from .capture import LiveSource
from .extras import Extras
from .keepup import KeepUpCheck
from .options import LiveOptions
from .predict import PredictingSinks, Predictor
from .publish import ProcessorSink, UdpPublisher, load_processor
from .recorder import VideoRecorder
from .segments import SegmentedTracks
from .snapshot import STATE_FILE, SnapshotSink
from .startcheck import BoxCheck, StartCheck
from .startup import Start
from .status import StatusBoard
from .timing import FrameClock
from .triggers import TriggerSink, make_trigger_sink


class RecordHooks:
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
class Sinks:
    """The sinks of a run, in the order they see a frame, and those run_live reads."""

    sinks: list[Sink]
    segments: SegmentedTracks
    start: StartCheck
    board: StatusBoard | None = None
    recorder: VideoRecorder | None = None
    triggers: TriggerSink | None = None


def make_sinks(
    o: LiveOptions,
    out: Path,
    bundle: Bundle,
    tracker: Tracker,
    source: LiveSource,
    clock: FrameClock,
    start: Start,
    hooks: RecordHooks,
) -> Sinks:
    """Every sink, in order: the clock, the first-frame box check, the triggers,
    publishers, processors (these three under the predictor with ``--predict``), the start
    check, the keep-up check, the status board, the segments, the video recorder, the snapshots."""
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
    keepup = KeepUpCheck(source.capture, tracker)
    sinks.append(keepup)
    board = None
    if o.serve is not None:
        board = StatusBoard(clock, source, out, bundle.spec.skeleton, label=o.source,
                            start=check)  # fmt: skip
        board.segments = segments
        board.triggers = triggers
        board.keepup = keepup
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
    return Sinks(sinks, segments, check, board, recorder, triggers)
