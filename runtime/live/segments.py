"""Tracks of a live run in segments: ``DIR/<UTC start>.tracks.csv``, one per ``--segment``.

Each segment is the tidy tracks CSV (:mod:`steptrack.io.tracks`) plus the live columns
(``LIVE_COLUMNS``: the capture time in UTC, the monotonic capture time, the source's
timestamp, ``dropped``, ``gap``, the capture -> pose / publish latencies in ms and the
rules that fired, ``trigger``). Rows go
to ``<segment>.partial``; a flusher thread writes and fsyncs them every ``flush_s`` (0.5 s),
so a power cut loses at most the last second. At rotation (by capture time) and at the end
the segment is synced and renamed into place; DLC / SLEAP files are then made from the
finished CSV in a worker thread. A run killed outright leaves its ``.partial``:
:func:`recover_partials` cuts it to whole frames and finishes it on ``--resume``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Collection, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TextIO

import numpy as np

from ..errors import OutputError
from ..files.atomic import write_failed
from ..io.tracks import format_row, header, last_complete_frame, partial_path, rows_for
from ..io.tracks_read import LIVE_COLUMNS
from ..results import FrameResult
from .capture import Stamp
from .timing import FrameClock

log = logging.getLogger(__name__)

SUFFIX = ".tracks.csv"
PARTIAL_VIDEO = ".partial.mp4"  # DIR/.<stem>.partial.mp4: a segment's video while open


def utc_text(utc: float) -> str:
    """ISO 8601 UTC with milliseconds, e.g. ``2026-12-17T07:50:00.123Z``."""
    if not math.isfinite(utc):
        return "nan"
    ms = int(round(utc * 1000.0))
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ms // 1000)) + f".{ms % 1000:03d}Z"


def stem_of(path: Path) -> str:
    """``DIR/<stem>.tracks.csv`` -> ``<stem>``."""
    return path.name[: -len(SUFFIX)]


def video_path(segment: Path) -> Path:
    """``DIR/<stem>.tracks.csv`` -> ``DIR/<stem>.mp4``."""
    return segment.with_name(stem_of(segment) + ".mp4")


def partial_video(segment: Path) -> Path:
    """``DIR/<stem>.tracks.csv`` -> ``DIR/.<stem>.partial.mp4`` (the video while it is open)."""
    return segment.with_name("." + stem_of(segment) + PARTIAL_VIDEO)


def segment_name(out_dir: Path, utc: float) -> Path:
    """A new segment's path from its first frame's UTC time to the millisecond, e.g.
    ``20261217T080000.040Z.tracks.csv`` (names sort in time order; ``-2``... when taken,
    as a name or by a file beside it: :func:`siblings`)."""
    ms = int(round((utc if math.isfinite(utc) else time.time()) * 1000.0))
    stem = time.strftime("%Y%m%dT%H%M%S", time.gmtime(ms // 1000)) + f".{ms % 1000:03d}Z"
    path, n = out_dir / f"{stem}{SUFFIX}", 1
    while any(os.path.lexists(p) for p in siblings(path)):
        n += 1
        path = out_dir / f"{stem}-{n}{SUFFIX}"
    return path


def siblings(path: Path) -> tuple[Path, ...]:
    """The files a segment may have beside it: its ``.partial`` and its video and the
    video's temp (``--record-video``); a new segment's name is free of all of them."""
    return path, partial_path(path), video_path(path), partial_video(path)


def live_fields(stamp: Stamp, pose_ms: float, publish_ms: float, trigger: str = "") -> str:
    """The live columns of a frame's rows (without a leading comma); ``trigger``: the names
    of the rules that fired on the frame (``--triggers``), ``;`` between them."""

    def f(v: float, fmt: str) -> str:
        return fmt % v if math.isfinite(v) else "nan"

    return ",".join([utc_text(stamp.utc), f(stamp.mono, "%.6f"), f(stamp.pts, "%.4f"),
                     "1" if stamp.dropped else "0", "1" if stamp.gap else "0",
                     f(pose_ms, "%.2f"), f(publish_ms, "%.2f"), trigger])  # fmt: skip


def parse_utc(text: str) -> float:
    """:func:`utc_text` back to seconds since the epoch (NaN for ``nan`` or a bad value)."""
    try:
        day = datetime.strptime(text[:19], "%Y-%m-%dT%H:%M:%S").replace(tzinfo=UTC)
        return day.timestamp() + (float(text[19:-1]) if text[19:-1] else 0.0)
    except ValueError:
        return math.nan


def last_row(segments: Sequence[Path]) -> tuple[int, float] | None:
    """(frame, UTC time) of the last row in these segments (the newest 3 by name are read),
    None when they have none: where a resumed run's numbers and times go on from."""
    best: tuple[int, float] | None = None
    for path in sorted(segments, key=lambda p: p.name)[-3:]:
        try:
            with open(path, "rb") as f:
                head = f.readline().decode("utf-8", "replace").rstrip("\n").split(",")
                f.seek(0, os.SEEK_END)
                f.seek(max(0, f.tell() - 65536))
                tail = f.read().decode("utf-8", "replace").split("\n")
        except OSError:
            continue
        if "utc" not in head or head[0] != "frame":
            continue
        col = head.index("utc")
        for line in reversed(tail[1:]):
            fields = line.split(",")
            if len(fields) == len(head) and fields[0].isdigit():
                if best is None or int(fields[0]) > best[0]:
                    best = (int(fields[0]), parse_utc(fields[col]))
                break
    return best


def recover_partials(out_dir: Path, n_targets: int, names: Collection[str] = ()) -> list[Path]:
    """Finish the ``.partial`` segments a killed run left: cut to whole frames, renamed.

    Only the segments ``names`` lists (the run record's open segments) are recovered: a
    ``.partial`` of another command in the folder is never adopted.
    """
    done = []
    for name in sorted(set(names)):
        if os.path.basename(name) != name or not name.endswith(SUFFIX):
            continue
        final = out_dir / name
        part = partial_path(final)
        if not os.path.isfile(part) or os.path.islink(part):
            continue
        if final.exists():
            log.warning("%s: %s exists already; left alone", part, final.name)
            continue
        last = last_complete_frame(part, n_targets)
        os.replace(part, final)
        log.info("finished %s, left by an interrupted run (last whole frame %s)", final, last)
        done.append(final)
    return done


class SegmentedTracks:
    """The segment writer, a :class:`~steptrack.tracking.pipeline.Sink` (module doc).

    Args:
        out_dir: the run's folder.
        keypoint_names: keypoint columns; target_ids: row order within a frame.
        clock: the run's :class:`FrameClock` (stamps and latencies of the frame in hand).
        segment_s: seconds of capture per segment.
        pcutoff: keypoints scoring below it are written as NaN (score kept).
        flush_s: the flusher's period.
        on_finished: called with each finished segment's path (run record, DLC / SLEAP).
        on_started: called with a new segment's path before its ``.partial`` is made (the
            run record lists it, so ``--resume`` recovers only its own segments).
    """

    def __init__(
        self,
        out_dir: Path,
        keypoint_names: Sequence[str],
        target_ids: Sequence[str],
        clock: FrameClock,
        segment_s: float = 3600.0,
        pcutoff: float | None = None,
        flush_s: float = 0.5,
        on_finished: Callable[[Path], None] | None = None,
        on_started: Callable[[Path], None] | None = None,
    ) -> None:
        self.out_dir, self.names, self.ids = Path(out_dir), tuple(keypoint_names), list(target_ids)
        self.clock, self.segment_s, self.pcutoff = clock, float(segment_s), pcutoff
        self.on_finished, self.on_started = on_finished, on_started
        self.head = ",".join(header(self.names) + list(LIVE_COLUMNS)) + "\n"
        self.path: Path | None = None
        self.finished: list[Path] = []
        self._file: TextIO | None = None
        self._start = math.nan
        self._dirty = False
        self._lock = threading.Lock()
        self._halt = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, args=(flush_s,), daemon=True,
                                         name="steptrack-flush")  # fmt: skip
        self._flusher.start()

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        """Add the frame's rows (rotating first when its segment's time is up)."""
        c = self.clock
        st = c.stamp
        if self._file is None or st.mono - self._start >= self.segment_s:
            self._rotate(st)
        rows = rows_for(frame_index, result, self.ids, len(self.names), self.pcutoff)
        if result is None and (st.dropped or st.gap):
            rows = [dataclasses.replace(r, decode_failed=False) for r in rows]
        tail = "," + live_fields(st, c.pose_ms, c.publish_ms, c.trigger) + "\n"
        text = "".join(format_row(r)[:-1] + tail for r in rows)
        with self._lock:
            try:
                assert self._file is not None
                self._file.write(text)
            except OSError as e:
                raise write_failed(partial_path(self.path or self.out_dir), e.strerror) from None
            self._dirty = True

    def _rotate(self, stamp: Stamp) -> None:
        self._finish_open()
        path = segment_name(self.out_dir, stamp.utc)
        part = partial_path(path)
        if self.on_started is not None:
            self.on_started(path)
        try:
            f = open(part, "x", encoding="utf-8", newline="")
            f.write(self.head)
            f.flush()
            os.fsync(f.fileno())
        except OSError as e:
            raise write_failed(part, e.strerror) from None
        with self._lock:
            self._file, self.path, self._start = f, path, stamp.mono
        log.info("segment %s started", path.name)

    def _sync(self) -> None:
        """Write and fsync what is buffered (under the lock)."""
        if self._file is not None and self._dirty:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._dirty = False

    def _flush_loop(self, period: float) -> None:
        while not self._halt.wait(period):
            with self._lock:
                try:
                    self._sync()
                except OSError as e:  # the next write reports it in the main thread
                    log.debug("flush: %s", e)

    def _finish_open(self, rename: bool = True) -> None:
        """Sync and close the open segment; rename it into place unless ``rename`` is False."""
        with self._lock:
            f, path = self._file, self.path
            self._file = None
            if f is None or path is None:
                return
            try:
                self._dirty = True
                self._sync()
                f.close()
                if rename:
                    os.replace(partial_path(path), path)
                    dfd = os.open(self.out_dir, os.O_RDONLY)
                    try:
                        os.fsync(dfd)
                    finally:
                        os.close(dfd)
            except OSError as e:
                raise write_failed(path, e.strerror) from None
        if rename:
            self.finished.append(path)
            log.info("segment %s finished", path.name)
            if self.on_finished is not None:
                self.on_finished(path)

    def close(self) -> None:
        """The run ended (its time was up, or it was stopped): finish the open segment."""
        self._halt.set()
        self._finish_open()

    def abort(self) -> None:
        """The run failed: keep the open segment's ``.partial`` for ``--resume``."""
        self._halt.set()
        try:
            self._finish_open(rename=False)
        except OutputError as e:
            log.debug("abort: %s", e)
