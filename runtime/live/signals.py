"""The signals that stop a live run, and the one way its parts handle them for a while.

SIGINT, SIGTERM and SIGHUP each end a run in order (:data:`STOP_SIGNALS`), unless the
process was told to ignore one (:func:`stop_signals`). Three parts take them over while
they run, each with :func:`handling`: the start (:func:`terminate_as_interrupt`: SIGTERM
and SIGHUP raise, so the start's cleanup runs), the wait for a source that does not open
(:func:`steptrack.live.sources.wait_open`) and the frames of a run
(:class:`steptrack.live.capture.LiveSource`). Only the main thread can handle signals:
elsewhere each leaves them as they are.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # each ends a run in order

Handler = Callable[[int, object], None]


def stop_signals() -> tuple[signal.Signals, ...]:
    """The :data:`STOP_SIGNALS` this process has not been told to ignore: a run started by
    ``nohup`` (SIGHUP ignored) or as a shell's background job (SIGINT ignored) keeps
    ignoring them, as its user asked."""
    return tuple(s for s in STOP_SIGNALS if signal.getsignal(s) != signal.SIG_IGN)


@contextmanager
def handling(
    handler: Handler, signals: Callable[[], Iterable[signal.Signals]] = stop_signals
) -> Iterator[None]:
    """``handler`` for ``signals()`` (the stop signals not ignored) while inside, the old
    handlers back after; outside the main thread, nothing (signals go to the main one)."""
    main = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, handler) for s in signals()} if main else {}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


class StartInterrupted(KeyboardInterrupt):
    """SIGTERM while a live run starts: it stops there, leaving the folder as it was."""


@contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """While a run starts, SIGTERM and SIGHUP raise (so the start's cleanup runs) instead of
    killing the process with the lock and a half-made folder left behind (an ignored SIGHUP,
    under ``nohup``, stays ignored)."""

    def stop(signum: int, frame: object) -> None:
        raise StartInterrupted(f"stopped by {signal.Signals(signum).name} while starting")

    def signals() -> list[signal.Signals]:  # (SIGINT: KeyboardInterrupt)
        return [s for s in stop_signals() if s != signal.SIGINT]

    with handling(stop, signals):
        yield
