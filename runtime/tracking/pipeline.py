"""One tracking run: frames from a reader, through a tracker, into sinks.

:func:`run` is the whole loop: the first frame initialises the tracker from the boxes,
every later frame steps it (a frame that failed to decode is passed on as ``None`` and the
tracker is not stepped), scheduled re-initialisations are applied on the first decodable
frame at or after their frame, and every sink sees every frame. Boxes and keypoints are in
each frame's own pixels: an image folder's image of another size than the one before
rescales the tracker (``Tracker.rescale``); from any other source, a frame of another size
than the first is passed on as a decode failure. Opening and finishing the
sinks is the caller's: :func:`managed` puts a sink on a :class:`contextlib.ExitStack` so it
is closed (made final) when the run succeeds and aborted when anything fails.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, TypeVar

import numpy as np

from ..errors import InputError
from ..results import FrameResult

log = logging.getLogger(__name__)


class FrameSource(Protocol):
    """Frames in order as ``(frame_index, frame or None)``; e.g. a ``VideoReader``.

    An image folder's source also has ``files`` (frame i is ``files[i]``), whose images
    may differ in size.
    """

    path: Path

    def __iter__(self) -> Iterator[tuple[int, np.ndarray | None]]: ...


class SteppingTracker(Protocol):
    """What the loop needs from a tracker (:class:`steptrack.Tracker` is one)."""

    def init(
        self, frame: np.ndarray, boxes_xywh: np.ndarray, ids: Sequence[str] | None = None
    ) -> FrameResult: ...

    def step(self, frame: np.ndarray) -> FrameResult: ...

    def reinit(self, frame: np.ndarray, boxes: Mapping[str, np.ndarray]) -> None: ...

    def rescale(self, width: int, height: int) -> None: ...


class Sink(Protocol):
    """Where a run's frames go (tracks CSV, overlay video, ...)."""

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        """Take one frame; ``frame`` and ``result`` are None when the frame failed to decode."""

    def close(self) -> None:
        """The run succeeded: make the output final."""

    def abort(self) -> None:
        """The run failed or was interrupted: never leave a final-looking output."""


S = TypeVar("S", bound=Sink)


def managed(stack: ExitStack, sink: S) -> S:
    """Register ``sink`` on ``stack``: closed when the stack exits cleanly, else aborted."""

    def finish(exc_type: type[BaseException] | None, exc: object, tb: object) -> bool:
        if exc_type is None:
            sink.close()
        else:
            sink.abort()
        return False

    stack.push(finish)
    return sink


@dataclass
class RunStats:
    """Counters of a run, for its closing summary."""

    frames: int = 0
    tracked: int = 0
    failed: int = 0
    target_frames: int = 0
    updates: int = 0
    lost: int = 0
    reacquired: int = 0  # lost targets taken back by the wide search
    reused: int = 0  # target-frames given their last computed outputs (the change test)
    seconds: float = 0.0
    last_index: int | None = None
    reinit_unreached: list[int] = field(default_factory=list)  # frames never reached
    reinit_unapplied: list[str] = field(default_factory=list)  # no decodable frame followed

    def add(self, index: int, res: FrameResult | None) -> None:
        """Count one frame (``res`` None: it failed to decode)."""
        self.frames += 1
        self.last_index = index
        if res is None:
            self.failed += 1
            return
        self.tracked += 1
        for t in res.targets:
            self.target_frames += 1
            self.updates += int(bool(t.memory_updated))
            self.lost += int(bool(t.lost))
            self.reacquired += int(bool(getattr(t, "reacquired", False)))
            self.reused += int(bool(getattr(t, "reused", False)))


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into KeyboardInterrupt so a killed run still finishes its sinks."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def run(
    reader: FrameSource,
    tracker: SteppingTracker,
    sinks: Sequence[Sink],
    boxes_xywh: np.ndarray,
    ids: Sequence[str],
    *,
    reinit: Mapping[int, Mapping[str, np.ndarray]] | None = None,
    progress: Callable[[int], object] | None = None,
) -> RunStats:
    """Track every frame of ``reader`` and hand each one to every sink.

    Args:
        reader: the frames; the first one initialises the tracker and must decode.
        tracker: a fresh tracker.
        sinks: written in order, frame by frame; opening and closing them is the caller's.
        boxes_xywh: ``(T, 4)`` boxes on the first frame; ids: the T target ids.
        reinit: ``{frame: {target id: xywh}}`` restarts, applied on the first decodable
            frame at or after ``frame``.
        progress: called with 1 after each frame (e.g. ``tqdm.update``).

    Raises:
        InputError: the first frame failed to decode. KeyboardInterrupt on Ctrl-C or SIGTERM.
    """
    stats, todo = RunStats(), {f: dict(b) for f, b in (reinit or {}).items()}
    pending: dict[str, np.ndarray] = {}
    size: tuple[int, ...] | None = None
    files: Sequence[Path] = getattr(reader, "files", None) or ()
    t0 = time.perf_counter()
    started = False  # the tracker was initialised on the first decoded frame
    with sigterm_as_interrupt():
        for index, frame in reader:
            if frame is not None:
                if size is None:
                    size = frame.shape[:2]
                elif frame.shape[:2] != size and files:
                    name = files[index].name if index < len(files) else f"frame {index}"
                    log.info("%s: %dx%d after %dx%d: targets rescaled", name, frame.shape[1],
                             frame.shape[0], size[1], size[0])  # fmt: skip
                    tracker.rescale(frame.shape[1], frame.shape[0])
                    size = frame.shape[:2]
                elif frame.shape[:2] != size:
                    log.warning(
                        "%s: frame %d is %dx%d, not %dx%d like the first frame; marked as a "
                        "decode failure", reader.path, index, frame.shape[1], frame.shape[0],
                        size[1], size[0],
                    )  # fmt: skip
                    frame = None
            for f in [f for f in todo if f <= index]:
                pending.update(todo.pop(f))
            res: FrameResult | None = None
            if not started:
                if frame is None and not getattr(reader, "leading_gaps", False):
                    raise InputError(f"{reader.path}: start frame {index} failed to decode")
                if frame is not None:  # (a live source's gap frames may come first)
                    res = tracker.init(frame, boxes_xywh, ids=list(ids))
                    started = True
            elif frame is not None:
                if pending:
                    tracker.reinit(frame, pending)
                    pending = {}
                res = tracker.step(frame)
            for sink in sinks:
                sink.write(index, frame, res)
            stats.add(index, res)
            if progress is not None:
                progress(1)
    stats.seconds = time.perf_counter() - t0
    stats.reinit_unreached, stats.reinit_unapplied = sorted(todo), list(pending)
    return stats
