"""Per-frame times of a live run: capture -> pose and capture -> publish, and their summary.

:class:`FrameClock` is the first sink of a live run: it takes the frame's
:class:`~steptrack.live.capture.Stamp` from the source and notes when the pose was ready
(the pipeline calls the sinks right after the tracker's step); publishers note when their
message left. The later sinks (rows, status page, snapshots) read the same record.
:class:`Latencies` keeps a bounded window of those times for percentiles.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections import deque
from typing import Protocol

import numpy as np

from ..results import FrameResult
from .capture import Stamp
from .clock import REAL_CLOCK, Clock


class StampSource(Protocol):
    """A source that tells the stamp of the frame in hand (:class:`LiveSource`)."""

    current: Stamp


def with_index(result: FrameResult | None, index: int) -> FrameResult | None:
    """``result`` numbered by the source's frame number (the tracker counts its own steps)."""
    if result is None or result.frame_index == index:
        return result
    return dataclasses.replace(result, frame_index=index)


class Latencies:
    """A bounded window of per-frame latencies (ms) and the run's frame counters."""

    def __init__(self, window: int = 5000) -> None:
        self.pose: deque[float] = deque(maxlen=window)
        self.publish: deque[float] = deque(maxlen=window)
        self.monos: deque[float] = deque(maxlen=250)  # capture times of tracked frames (FPS)
        self.frames = self.tracked = self.dropped = self.gaps = 0
        self.lock = threading.Lock()

    def add(self, stamp: Stamp, pose_ms: float, publish_ms: float) -> None:
        """Count one frame (NaN times: it was not tracked, or nothing was published)."""
        with self.lock:
            self.frames += 1
            self.dropped += int(stamp.dropped)
            self.gaps += int(stamp.gap)
            if math.isfinite(pose_ms):
                self.tracked += 1
                self.pose.append(pose_ms)
                self.monos.append(stamp.mono)
            if math.isfinite(publish_ms):
                self.publish.append(publish_ms)

    def summary(self) -> dict[str, float | int | None]:
        """Counters, FPS over the last frames and p50/p95/p99 of both latencies (ms)."""
        with self.lock:
            pose, pub, monos = list(self.pose), list(self.publish), list(self.monos)
            out: dict[str, float | int | None] = {
                "frames": self.frames, "tracked": self.tracked, "dropped": self.dropped,
                "gap_frames": self.gaps,
            }  # fmt: skip
        span = monos[-1] - monos[0] if len(monos) > 1 else 0.0
        out["fps"] = round((len(monos) - 1) / span, 2) if span > 0 else None
        for name, vals in (("pose", pose), ("publish", pub)):
            for q in (50, 95, 99):
                out[f"{name}_p{q}_ms"] = round(float(np.percentile(vals, q)), 2) if vals else None
        return out


class FrameClock:
    """The first sink of a live run: the frame's stamp and its capture -> pose time.

    Args:
        source: the live source (its ``current`` stamp is the frame being handled).
        latencies: where each frame's times are summed up (after the last sink ran).
        clock: the clock the capture stamps with (latencies are differences of its times).
    """

    def __init__(
        self, source: StampSource, latencies: Latencies | None = None, clock: Clock = REAL_CLOCK
    ) -> None:
        self.source, self.clock = source, clock
        self.latencies = latencies if latencies is not None else Latencies()
        self.stamp = Stamp(-1, math.nan, math.nan)
        self.pose_ms = self.publish_ms = math.nan
        self.trigger = ""  # the rules that fired on the frame (steptrack.live.triggers)
        self._pending = False

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        """Start the frame's record (and count the previous frame's)."""
        now = self.clock.monotonic()
        self.settle()
        st = self.source.current
        self.stamp = st if st.index == frame_index else Stamp(frame_index, now, self.clock.time())
        self.pose_ms = (now - self.stamp.mono) * 1000.0 if result is not None else math.nan
        self.publish_ms = math.nan
        self.trigger = ""
        self._pending = True

    def published(self) -> None:
        """A message about the frame has just left (the last publisher's time counts; only a
        tracked frame's: a dropped frame has no pose to publish)."""
        if math.isfinite(self.pose_ms):
            self.publish_ms = (self.clock.monotonic() - self.stamp.mono) * 1000.0

    def settle(self) -> None:
        """Count the frame in hand into the latencies (once)."""
        if self._pending:
            self.latencies.add(self.stamp, self.pose_ms, self.publish_ms)
            self._pending = False

    def close(self) -> None:
        self.settle()

    def abort(self) -> None:
        self.settle()
