"""Live frames for :func:`steptrack.tracking.pipeline.run`: a reader thread, a bounded queue, drops.

:class:`Capture` reads a camera, a stream URL or a video file in its own thread and stamps
every frame when it arrives (:class:`Stamp`: monotonic time, UTC and the source's own
timestamp, read from its :class:`~steptrack.live.clock.Clock`: the real one, or a test's).
Frames wait in a queue of ``queue_size``; when tracking falls behind, the oldest waiting
frame is dropped (``drop="oldest"``, the default) or the new one is (``drop="newest"``;
``"none"`` makes the reader wait instead), and the stamp of every dropped frame is kept so
it still gets its row.
A lost camera or stream is reopened with exponential backoff; the frames the outage cost
(its length times the frame rate) are numbered and yielded as ``gap`` frames, so frame
numbers stay true to time. :class:`LiveSource` is the :class:`~steptrack.tracking.pipeline.FrameSource`:
it yields ``(index, frame)`` for every captured frame and ``(index, None)`` for every
dropped or missing one, and tells the sinks the :class:`Stamp` of the frame being handled
(with ``keep_dropped``, also a dropped frame's image, ``current_image``: the video recorder
writes it).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .camera_settings import is_genicam
from .clock import REAL_CLOCK, Clock
from .signals import STOP_SIGNALS as STOP_SIGNALS  # (there now: importable from here too)
from .signals import handling
from .signals import stop_signals as stop_signals
from .sources import DROP_POLICIES as DROP_POLICIES  # (there now: importable from here too)
from .sources import CaptureConfig as CaptureConfig
from .sources import Opener, open_capture, source_kind

log = logging.getLogger(__name__)

MAX_LEDGER = 1_000_000  # stamps of dropped frames waiting for their rows (a bound, never hit)


@dataclass(frozen=True)
class Stamp:
    """When one frame was captured, and what became of it before tracking."""

    index: int
    mono: float  # the clock's monotonic time when the frame arrived (s)
    utc: float  # its UTC time then (s since the epoch)
    pts: float = math.nan  # the source's timestamp (s), NaN when it gives none
    dropped: bool = False  # captured, then dropped because tracking was behind
    gap: bool = False  # never captured: the source was down (numbered by time)


class Capture:
    """The reader thread: open, read, stamp, queue; reopen with backoff (module doc).

    Args:
        source: camera index or device, stream URL, or video file.
        config: see :class:`CaptureConfig`.
        opener: ``(source, timeout_s) -> capture or None`` (tests pass fakes).
        first_index: the first frame's number (a resumed run goes on).
        clock: the time stamps, pacing, backoff and durations follow (tests pass a fake).
        resume_after: a resumed run's last row (frame, UTC time): the frames between it and
            the first new frame are ``gap`` frames, as many as the downtime lasted at the
            frame rate (a camera, a stream or a paced file; an unpaced file has no time,
            only the numbers up to ``first_index`` are gaps), so numbers stay true to time.
    """

    def __init__(
        self,
        source: str,
        config: CaptureConfig,
        opener: Opener = open_capture,
        first_index: int = 0,
        clock: Clock = REAL_CLOCK,
        resume_after: tuple[int, float] | None = None,
    ) -> None:
        self.source, self.config, self.opener, self.clock = str(source), config, opener, clock
        self.first_index = first_index  # the first frame's number (a resumed run goes on)
        self.resume_after = resume_after
        # the first number the source yields: a resumed run's gap starts after its last row
        self.start_index = first_index if resume_after is None else resume_after[0] + 1
        self.kind = source_kind(self.source)
        self._queue: deque[tuple[Stamp, np.ndarray]] = deque()
        self._ledger: dict[int, Stamp] = {}  # dropped frames' stamps, by index
        self._images: dict[int, np.ndarray] = {}  # dropped frames' images (keep_dropped)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._done = False
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._cap: Any = None  # opened by open(), handed to the thread by start()
        self._delivered = False  # the consumer has taken its first frame
        self.fps = config.fps
        self.width = self.height = 0
        self.captured = self.dropped = self.gap_frames = self.reconnects = 0
        self.lost = 0  # frames a GenICam camera or its network lost (dropped rows too)
        self.camera: str | None = None  # what an opened GenICam camera is set to (read back)
        self.genicam = is_genicam(self.source)
        self.t0 = math.nan  # monotonic time of the first frame
        self.missing_image: np.ndarray | None = None  # of the frame last given by missing()

    # -- the thread ---------------------------------------------------------------------
    def open(self) -> None:
        """Open the source (InputError when it does not open); reading starts at :meth:`start`."""
        if self._cap is None:
            cap = self.opener(self.source, self.config.open_timeout_s)
            if cap is None:
                raise InputError(f"{self.source}: cannot open this {self.kind}")
            self._remember(cap)
            self._cap = cap

    def start(self) -> None:
        """Start the reader thread (opening the source first if needed)."""
        self.open()
        cap, self._cap = self._cap, None
        self._thread = threading.Thread(target=self._run, args=(cap,), name="steptrack-capture",
                                        daemon=True)  # fmt: skip
        self._thread.start()

    def _remember(self, cap: Any) -> None:
        import cv2

        self.camera = getattr(cap, "description", None)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        if self.config.realtime and self.config.pace_fps:
            self.fps = self.config.pace_fps  # frames are numbered at the paced rate
        elif 0 < fps < 1000:
            self.fps = fps

    def stop(self) -> None:
        """Ask the thread to stop; the frames already queued are still yielded."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()

    def join(self, timeout: float = 10.0) -> None:
        """Stop and wait for the thread (its capture is released by it)."""
        self.stop()
        if self._thread is not None:
            self._thread.join(timeout)

    def _run(self, cap: Any) -> None:
        try:
            self._read_all(cap)
        except BaseException as e:  # noqa: BLE001 - handed to the consumer, raised there
            self._error = e
        finally:
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def _expired(self) -> bool:
        if self.config.max_frames is not None and self.captured >= self.config.max_frames:
            return True
        d = self.config.duration_s
        return d is not None and not math.isnan(self.t0) and self.clock.monotonic() - self.t0 >= d

    def _read_all(self, cap: Any) -> None:
        import cv2

        index, paced_from, last_good = self.first_index, math.nan, self.clock.monotonic()
        last_utc = self.clock.time()
        try:
            while not self._stop.is_set() and not self._expired():
                if self.config.realtime and self.kind == "file" and not math.isnan(paced_from):
                    rate = self.config.pace_fps or self.fps
                    wait = paced_from + (index - self.first_index) / rate - self.clock.monotonic()
                    if wait > 0 and self.clock.wait(self._stop, wait):
                        break
                ok, frame = cap.read()
                now, utc = self.clock.monotonic(), self.clock.time()
                if ok and frame is None:  # a triggered GenICam camera waiting (still there)
                    continue
                if not ok or frame is None:
                    cap.release()
                    if self.kind == "file" and self.config.loop and index > self.first_index:
                        cap = self.opener(self.source, self.config.open_timeout_s)
                        if cap is not None:
                            continue
                    if self.kind == "file" or not self.config.reconnect:
                        return
                    cap, index = self._reopen(index, last_good)
                    if cap is None:
                        return
                    continue
                if math.isnan(self.t0):
                    # pacing and --duration both count from the first frame: a slow first
                    # read (a decoder opening on a loaded machine) is no burst of frames
                    self.t0 = paced_from = now
                    index = self._first_number(index, utc)
                if self.genicam and cap.lost:  # frame ids the camera or network lost
                    index = self._lose(index, cap.lost, last_good, last_utc, now, utc)
                last_good, last_utc = now, utc
                pts = float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
                self._put(Stamp(index, now, utc, pts if math.isfinite(pts) else math.nan), frame)
                index += 1
        finally:
            if cap is not None:
                cap.release()

    def _first_number(self, index: int, utc: float) -> int:
        """The first frame's number: after ``resume_after``'s row, the downtime's frames (its
        length times the frame rate, as an outage's) are skipped, to be yielded as gaps."""
        if self.resume_after is None:
            return index
        last, last_utc = self.resume_after
        timed = self.kind != "file" or self.config.realtime
        missing = index - (last + 1)  # numbers the snapshot is ahead of the rows
        if timed and math.isfinite(last_utc):
            missing = max(missing, round((utc - last_utc) * self.fps) - 1)
        self.gap_frames += missing
        self.first_index = last + 1 + missing  # gap stamps and pacing count from here
        if missing:
            log.warning("%s: %d frame(s) since the last row (frame %d) marked as a gap",
                        self.source, missing, last)  # fmt: skip
        return self.first_index

    def _reopen(self, index: int, lost_at: float) -> tuple[Any, int]:
        """Reopen with backoff until it works or the run ends; (capture or None, next index).

        ``lost_at``: the monotonic time of the last frame before the outage.
        """
        wait, longest = self.config.backoff_s
        log.warning("%s: the %s stopped sending frames; reopening", self.source, self.kind)
        while not self._stop.is_set() and not self._expired():
            cap = self.opener(self.source, self.config.open_timeout_s)
            if cap is not None:
                self.reconnects += 1
                self.camera = getattr(cap, "description", self.camera)
                missing = max(0, round((self.clock.monotonic() - lost_at) * self.fps) - 1)
                self.gap_frames += missing
                log.warning("%s: reopened after %.1f s (%d frame(s) marked as a gap)",
                            self.source, self.clock.monotonic() - lost_at, missing)  # fmt: skip
                return cap, index + missing
            if self.clock.wait(self._stop, wait):
                break
            wait = min(longest, wait * 2)
        return None, index

    def _lose(self, index: int, n: int, mono0: float, utc0: float, mono1: float,
              utc1: float) -> int:  # fmt: skip
        """Number ``n`` frames a camera lost before the one that came at ``mono1`` as dropped
        frames from ``index`` (times between the frames around them, no timestamp of the
        camera's); the next free number."""
        with self._cond:
            self.lost += n
            for k in range(1, n + 1):
                f = k / (n + 1)
                if len(self._ledger) < MAX_LEDGER:
                    self._ledger[index] = Stamp(index, mono0 + f * (mono1 - mono0),
                                                utc0 + f * (utc1 - utc0), dropped=True)  # fmt: skip
                index += 1
        return index

    def _put(self, stamp: Stamp, frame: np.ndarray) -> None:
        with self._cond:
            self.captured += 1
            while self.config.drop == "none" and len(self._queue) >= self.config.queue_size \
                    and not self._stop.is_set():  # fmt: skip
                self._cond.wait(0.5)
            if len(self._queue) >= self.config.queue_size:
                # the first frame starts the tracker: it waits for the consumer whatever
                # the policy (the one after it goes instead)
                first_waits = not self._delivered
                if self.config.drop == "newest" or (first_waits and len(self._queue) == 1):
                    self._drop(stamp, frame)
                    self._cond.notify_all()  # a waiter on the counters (tests)
                    return
                victim = self._queue[1] if first_waits else self._queue[0]
                self._queue.remove(victim)
                self._drop(*victim)
            self._queue.append((stamp, frame))
            self._cond.notify_all()

    def _drop(self, stamp: Stamp, frame: np.ndarray) -> None:
        self.dropped += 1
        if len(self._images) < self.config.keep_dropped:
            self._images[stamp.index] = frame
        if len(self._ledger) < MAX_LEDGER:
            self._ledger[stamp.index] = Stamp(stamp.index, stamp.mono, stamp.utc, stamp.pts,
                                              dropped=True)  # fmt: skip

    # -- the consumer -------------------------------------------------------------------
    def get(self) -> tuple[Stamp, np.ndarray] | None:
        """The next queued frame, waiting for one; None when the source has ended."""
        with self._cond:
            while not self._queue:
                if self._done:
                    if self._error is not None:
                        raise self._error
                    return None
                self._cond.wait(0.5)
            item = self._queue.popleft()
            self._delivered = True
            self._cond.notify_all()  # a reader waiting for room (drop="none")
            return item

    def unget(self, item: tuple[Stamp, np.ndarray]) -> None:
        """Give a frame :meth:`get` gave back: the next :meth:`get` returns it, and it waits
        for the consumer as a first frame does (``--init page``: the frame the boxes were
        drawn on starts the run)."""
        with self._cond:
            self._queue.appendleft(item)
            self._delivered = False
            self._cond.notify_all()

    def dropped_after(self, index: int) -> list[int]:
        """The dropped frames numbered ``index`` or later that have not had their row."""
        with self._cond:
            return sorted(i for i in self._ledger if i >= index)

    def missing(self, index: int) -> Stamp:
        """The stamp of a frame index the queue skipped: a dropped frame's, else a gap's
        (:attr:`missing_image` is then the dropped frame's image, when it was kept)."""
        with self._cond:
            st = self._ledger.pop(index, None)
            self.missing_image = self._images.pop(index, None)
        if st is not None:
            return st
        now = self.clock.monotonic()
        t = self.t0 + (index - self.first_index) / self.fps if not math.isnan(self.t0) else now
        return Stamp(index, t, self.clock.time() - (now - t), gap=True)


class LiveSource:
    """A :class:`~steptrack.tracking.pipeline.FrameSource` over a :class:`Capture` (module doc).

    ``current`` is the stamp of the frame last yielded, for the sinks of the same run. A
    resumed run may yield gap frames before its first captured one (``leading_gaps``).
    While it is iterated in the main thread, SIGINT, SIGTERM and SIGHUP end it after the
    frame in hand (a second signal interrupts at once).
    """

    def __init__(self, capture: Capture) -> None:
        self.capture = capture
        self.path = Path(capture.source)
        self.current = Stamp(-1, math.nan, math.nan)
        self.current_image: np.ndarray | None = None  # a dropped frame's kept image
        self.stopped_by: str | None = None
        self.leading_gaps = True  # pipeline.run: a None frame before the first is a gap

    @property
    def fps(self) -> float:
        return self.capture.fps

    def stop(self, reason: str = "stop") -> None:
        """End the run after the frame in hand."""
        self.stopped_by = self.stopped_by or reason
        self.capture.stop()

    def _handler(self, signum: int, frame: object) -> None:
        if self.stopped_by is not None:
            raise KeyboardInterrupt
        self.stop(signal.Signals(signum).name)

    def _skip(self, index: int) -> None:
        """Make a frame the queue skipped (dropped, or in a gap) the one in hand."""
        self.current = self.capture.missing(index)
        self.current_image = self.capture.missing_image

    def __iter__(self) -> Iterator[tuple[int, np.ndarray | None]]:
        with handling(self._handler):
            try:
                if self.capture._thread is None:
                    self.capture.start()
                nxt: int | None = None  # the first frame (never dropped: it starts the tracker)
                while True:
                    item = self.capture.get()
                    if item is None:  # the frames dropped after the last one queued
                        for i in self.capture.dropped_after(-1 if nxt is None else nxt):
                            self._skip(i)
                            yield i, None
                        return
                    stamp, frame = item
                    nxt = self.capture.start_index if nxt is None else nxt
                    for i in range(nxt, stamp.index):
                        self._skip(i)
                        yield i, None
                    self.current, self.current_image, nxt = stamp, None, stamp.index + 1
                    yield stamp.index, frame
            finally:
                self.capture.join()
