"""A fake clock and a fake camera for the live tests: time moves only when the test says so.

:class:`FakeClock` is a :class:`steptrack.live.clock.Clock` whose time moves only when a
fake camera delivers a frame (one frame period) or the capture waits on it (pacing,
backoff: the wait returns at once, the time moved on by it). :class:`FakeCam` is a capture
of numbered frames; with a :class:`Gate` the reader takes a frame only when the test lets
it through, and :func:`wait_captured` waits for the capture to have it, so what is dropped
is decided by the test, never by how fast either thread runs.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
from steptrack.live.capture import Capture


class FakeClock:
    """Monotonic and UTC time that move by :meth:`advance` and by waits (module doc).

    The values are exact binary fractions as long as the steps are (1/32 s, 1/64 s...).
    """

    def __init__(self, mono: float = 1000.0, utc: float = 1.8e9) -> None:
        self._t, self._utc0 = mono, utc - mono
        self._lock = threading.Lock()
        self.waits: list[float] = []  # every wait the capture asked for (s)

    def monotonic(self) -> float:
        with self._lock:
            return self._t

    def time(self) -> float:
        with self._lock:
            return self._utc0 + self._t

    def advance(self, seconds: float) -> None:
        with self._lock:
            self._t += seconds

    def wait(self, event: threading.Event, seconds: float) -> bool:
        if event.is_set():
            return True
        self.waits.append(seconds)
        self.advance(seconds)
        return event.is_set()


class Gate:
    """How many frames the reader may take: :meth:`let` lets more through."""

    def __init__(self) -> None:
        self._sem = threading.Semaphore(0)
        self.let_through = 0
        self.closed = threading.Event()

    def let(self, n: int) -> None:
        self.let_through += n
        for _ in range(n):
            self._sem.release()

    def take(self, stopped: Callable[[], bool]) -> bool:
        """Wait for a frame to be let through; False once the capture is stopped."""
        while not self._sem.acquire(timeout=0.05):
            if stopped() or self.closed.is_set():
                return False
        return True


class FakeCam:
    """``n`` frames (``image(number)``), each one ``period`` s of ``clock`` after the last,
    then a failed read. With ``gate``: a frame only when let through (module doc)."""

    def __init__(
        self,
        clock: FakeClock,
        n: int,
        fps: float = 64.0,
        start: int = 0,
        period: float | None = None,
        gate: Gate | None = None,
        image: Callable[[int], np.ndarray] | None = None,
        stopped: Callable[[], bool] = lambda: False,
    ) -> None:
        self.clock, self.n, self.fps, self.start, self.gate = clock, n, fps, start, gate
        self.period = 1.0 / fps if period is None else period
        self.image = image or (lambda k: np.full((4, 4, 3), k % 256, np.uint8))
        self.stopped = stopped
        self.i = 0
        self.released = False

    def isOpened(self) -> bool:  # noqa: N802 - the OpenCV name
        return True

    def read(self) -> tuple[bool, np.ndarray | None]:
        if self.i >= self.n:
            return False, None
        if self.gate is not None and not self.gate.take(self.stopped):
            return False, None
        self.clock.advance(self.period)
        f = self.image(self.start + self.i)
        self.i += 1
        return True, f

    def get(self, prop: int) -> float:
        import cv2

        if prop == cv2.CAP_PROP_FPS:
            return self.fps
        return 1000.0 * self.i / self.fps  # POS_MSEC

    def release(self) -> None:
        self.released = True


def wait_captured(cap: Capture, n: int, timeout: float = 30.0) -> None:
    """Wait until ``cap`` has captured ``n`` frames (or its reader ended)."""
    with cap._cond:
        ok = cap._cond.wait_for(lambda: cap.captured >= n or cap._done, timeout)
    assert ok, f"the capture has {cap.captured} frame(s), not {n}, after {timeout} s"


def wait_done(cap: Capture, timeout: float = 30.0) -> None:
    """Wait until the reader thread of ``cap`` has ended."""
    with cap._cond:
        assert cap._cond.wait_for(lambda: cap._done, timeout), "the reader is still running"
