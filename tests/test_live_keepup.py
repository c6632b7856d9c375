"""A live run says in its log, once, when tracking falls behind the source: the warning's
text on hand-made counts, and the check over a run's counters (the start-up window left
out, then windows of captured frames)."""

from __future__ import annotations

import logging
import math
from types import SimpleNamespace

from steptrack.live.keepup import DROP_WARN, KeepUpCheck, behind_line


def test_the_line_names_the_drops_the_time_a_frame_and_the_period():
    assert DROP_WARN == 0.02
    assert behind_line(100, 2, 25.0, 46.0, 4, 2.1) is None  # 2%: the bar itself, no warning
    line = behind_line(100, 3, 25.0, 46.2, 4, 2.1)
    assert line is not None
    assert "the queue dropped 3 of 100 frames (3.0%)" in line
    assert "tracking 4 target(s) took 46 ms a frame against 40 ms between frames at 25 fps" in line
    assert line.endswith("(load average 2.1)") and "\n" not in line
    bursts = behind_line(250, 13, 25.0, 26.0, 2, 0.9)  # within the period on average
    assert bursts is not None and "26 ms a frame on average, within the 40 ms" in bursts
    assert "in bursts" in bursts and "--queue" in bursts and "fewer targets" not in bursts
    no_time = behind_line(50, 10, 0.0, math.nan, 1, 0.5)
    assert no_time is not None and "took" not in no_time and "between frames" not in no_time
    assert behind_line(0, 0, 25.0, 40.0, 1, 0.0) is None


class _Run:
    """A capture and a tracker whose counters a test moves frame by frame."""

    def __init__(self) -> None:
        self.capture = SimpleNamespace(captured=0, dropped=0, fps=25.0)
        self.tracker = SimpleNamespace(
            stats=SimpleNamespace(times={"frame_graph": 0.0, "crop": 0.0}, frames=0),
            states=[object()] * 4,
        )

    def frames(self, check: KeepUpCheck, n: int, drop_every: int = 0, ms: float = 30.0) -> None:
        for _ in range(n):
            self.capture.captured += 1
            if drop_every and self.capture.captured % drop_every == 0:
                self.capture.dropped += 1
                continue
            self.tracker.stats.times["frame_graph"] += ms / 1000.0
            self.tracker.stats.frames += 1
            check.write(self.tracker.stats.frames, None, None)


def test_a_run_that_keeps_up_says_nothing(caplog):
    run = _Run()
    check = KeepUpCheck(run.capture, run.tracker, window=100)
    with caplog.at_level(logging.WARNING, logger="steptrack.live.keepup"):
        run.frames(check, 100, drop_every=2)  # start-up drops: the first window, not judged
        run.frames(check, 400, drop_every=100, ms=35.0)  # 1% dropped in every window
    assert not caplog.records and not check.warned


def test_falling_behind_is_said_once_with_the_windows_numbers(caplog):
    run = _Run()
    check = KeepUpCheck(run.capture, run.tracker, window=100)
    with caplog.at_level(logging.WARNING, logger="steptrack.live.keepup"):
        run.frames(check, 100)  # the start-up window
        run.frames(check, 400, drop_every=5, ms=48.0)  # 20% dropped, 48 ms a frame
    assert check.warned
    (rec,) = caplog.records  # once, though every window fell behind
    text = rec.getMessage()
    assert "the queue dropped 20 of 100 frames (20.0%)" in text, text
    assert "took 48 ms a frame against 40 ms between frames at 25 fps" in text
    assert "tracking 4 target(s)" in text
    # the last whole window, as the status page shows it
    assert check.status() == {"recent_frames": 100, "recent_dropped_pct": 20.0, "tracking_ms": 48.0}


def test_the_start_up_window_is_shown_but_not_judged(caplog):
    run = _Run()
    check = KeepUpCheck(run.capture, run.tracker, window=100)
    assert check.status() == {}
    with caplog.at_level(logging.WARNING, logger="steptrack.live.keepup"):
        run.frames(check, 150, drop_every=2, ms=60.0)
    assert not caplog.records and check.status()["recent_dropped_pct"] == 50.0
