"""The time a live run reads and waits on: a seam, so tests drive capture with a fake clock.

:class:`Clock` is what :class:`~steptrack.live.capture.Capture` and
:class:`~steptrack.live.timing.FrameClock` ask for the time (``monotonic``, ``time``) and
how they wait (``wait``: an event or a timeout, whichever comes first). :data:`REAL_CLOCK`
is the process's clock; a test passes its own (``tests/live_clock.py``) so pacing, drops,
outages and durations follow a time it controls, whatever the machine's load.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """Monotonic and UTC time, and a wait that an event cuts short."""

    def monotonic(self) -> float:
        """Seconds of a clock that never goes back (intervals, pacing)."""
        ...

    def time(self) -> float:
        """Seconds since the epoch, UTC (row times)."""
        ...

    def wait(self, event: threading.Event, seconds: float) -> bool:
        """Wait up to ``seconds`` for ``event``; True when it is set."""
        ...


class RealClock:
    """The process's clock: ``time.monotonic``, ``time.time`` and ``Event.wait``."""

    def monotonic(self) -> float:
        """``time.monotonic()``."""
        return time.monotonic()

    def time(self) -> float:
        """``time.time()``."""
        return time.time()

    def wait(self, event: threading.Event, seconds: float) -> bool:
        """``event.wait(seconds)``."""
        return event.wait(seconds)


REAL_CLOCK: Clock = RealClock()
