"""``steptrack.tracking.pipeline.run``: the frame loop over a reader, a tracker and sinks."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest
from steptrack.errors import InputError
from steptrack.results import FrameResult, TargetResult
from steptrack.tracking.pipeline import managed, run


class Reader:
    """Frames 5.. of constant level; ``None`` where ``failed``."""

    path = Path("synthetic")

    def __init__(self, n: int, failed: tuple[int, ...] = (), start: int = 5) -> None:
        self.items = [
            (i, None if i in failed else np.full((8, 8, 3), i, np.uint8))
            for i in range(start, start + n)
        ]

    def __iter__(self):
        return iter(self.items)


class Tracker:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def _res(self, frame) -> FrameResult:
        t = TargetResult("a", np.zeros(4), 1.0, np.zeros((1, 3)), bool(frame[0, 0, 0] % 2), False)
        return FrameResult(len(self.calls), (t,))

    def init(self, frame, boxes_xywh, ids=None):
        self.calls.append(("init", int(frame[0, 0, 0]), list(ids)))
        return self._res(frame)

    def step(self, frame):
        self.calls.append(("step", int(frame[0, 0, 0])))
        return self._res(frame)

    def reinit(self, frame, boxes):
        self.calls.append(("reinit", int(frame[0, 0, 0]), sorted(boxes)))


class Sink:
    def __init__(self, log: list) -> None:
        self.frames: list[tuple[int, bool, bool]] = []
        self.log = log

    def write(self, frame_index, frame, result):
        self.frames.append((frame_index, frame is None, result is None))

    def close(self):
        self.log.append(("close", id(self)))

    def abort(self):
        self.log.append(("abort", id(self)))


def test_every_sink_sees_every_frame_and_reinit_waits_for_a_decodable_frame():
    tracker, log = Tracker(), []
    sinks = [Sink(log), Sink(log)]
    reinit = {7: {"a": np.array([1.0, 1, 2, 2])}, 99: {"a": np.array([1.0, 1, 2, 2])}}
    ticks = []
    stats = run(
        Reader(5, failed=(7,)), tracker, sinks, np.zeros((1, 4)), ["a"],
        reinit=reinit, progress=ticks.append,
    )  # fmt: skip
    assert [c[0] for c in tracker.calls] == ["init", "step", "reinit", "step", "step"]
    assert tracker.calls[2] == ("reinit", 8, ["a"])  # frame 7 failed: applied on frame 8
    for s in sinks:
        assert s.frames == [(5, False, False), (6, False, False), (7, True, True),
                            (8, False, False), (9, False, False)]  # fmt: skip
    assert (stats.frames, stats.tracked, stats.failed, stats.last_index) == (5, 4, 1, 9)
    assert stats.updates == 2 and ticks == [1] * 5
    assert stats.reinit_unreached == [99] and stats.reinit_unapplied == []
    assert log == []  # closing is the caller's


def test_managed_sinks_close_on_success_and_abort_on_failure():
    log: list = []
    with ExitStack() as stack:
        a, b = managed(stack, Sink(log)), managed(stack, Sink(log))
        run(Reader(2), Tracker(), [a, b], np.zeros((1, 4)), ["a"])
    assert log == [("close", id(b)), ("close", id(a))]

    class Boom(Tracker):
        def step(self, frame):
            raise KeyboardInterrupt

    log.clear()
    with pytest.raises(KeyboardInterrupt), ExitStack() as stack:
        a = managed(stack, Sink(log))
        run(Reader(3), Boom(), [a], np.zeros((1, 4)), ["a"])
    assert log == [("abort", id(a))] and a.frames == [(5, False, False)]


def test_first_frame_must_decode():
    with pytest.raises(InputError, match="start frame 5 failed to decode"):
        run(Reader(3, failed=(5,)), Tracker(), [], np.zeros((1, 4)), ["a"])
