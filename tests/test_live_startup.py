"""Issue 30 item 11 and SIGHUP: a source down at start is waited for with ``--resume`` (or
``--wait-for-source``), as an outage mid-run is; SIGHUP stops a run as SIGTERM does.

The waits are on the fake clock of :mod:`tests.live_clock` (no real waiting); signals are
sent by the opener or the consumer at the state the test is at, never after a sleep.
"""

from __future__ import annotations

import logging
import os
import signal

import pytest
from steptrack.errors import InputError
from steptrack.io.boxes import load_boxes_file
from steptrack.live import CaptureConfig, LiveOptions, run_live
from steptrack.live.capture import Capture, LiveSource
from steptrack.live.sources import wait_open

from .live_clock import FakeCam, FakeClock
from .live_support import BOXES, read_rows
from .support import read_frames

STREAM = "tcp://127.0.0.1:9"


def failing(clock, fails: int, cam, then=None):
    """An opener that fails ``fails`` times (calling ``then(try)`` on each), then gives
    ``cam()``; the fake clock's time at each try is kept in ``.tries``."""
    tries: list[float] = []

    def opener(source, timeout):
        tries.append(clock.monotonic())
        if len(tries) <= fails:
            if then is not None:
                then(len(tries))
            return None
        return cam()

    opener.tries = tries  # type: ignore[attr-defined]
    return opener


def test_a_stream_down_at_start_is_tried_with_backoff_and_one_line_per_change(caplog):
    clock = FakeClock()
    opener = failing(clock, 7, lambda: FakeCam(clock, 3))
    with caplog.at_level(logging.WARNING, logger="steptrack.live.sources"):
        cap = wait_open(STREAM, CaptureConfig(), opener, clock)
    assert isinstance(cap, FakeCam)
    assert clock.waits == [0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 8.0]  # as a mid-run outage
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2, lines  # it went down, it came up: nothing per try
    assert "cannot open this stream; trying again" in lines[0]
    assert "opened after 23.8 s (8 tries)" in lines[1]


def test_a_file_that_does_not_open_fails_at_once():
    clock = FakeClock()
    with pytest.raises(InputError, match="cannot open this file"):
        wait_open("/no/such/clip.mp4", CaptureConfig(), lambda s, t: None, clock)
    assert clock.waits == []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_while_waiting_ends_the_run_with_nothing_written(tmp_path, sig):
    clock, out = FakeClock(), tmp_path / "run"
    opener = failing(clock, 10**6, lambda: None,
                     then=lambda n: n == 3 and os.kill(os.getpid(), sig))  # fmt: skip
    opts = LiveOptions(source=STREAM, out_dir=out, boxes=tuple(load_boxes_file(BOXES)),
                       resume=True, quiet=True, opener=opener, clock=clock)  # fmt: skip
    summary = run_live(opts)
    assert summary.stopped_by == sig.name and summary.stats.frames == 0
    assert len(opener.tries) == 3  # stopped at the wait after the third try
    assert not (out / "live.json").exists() and not list(out.glob("*.tracks.csv*"))
    assert signal.getsignal(sig) is not None  # the handler was put back


def test_resume_waits_for_a_stream_down_at_start_then_tracks(tmp_path):
    clip = read_frames(BOXES.with_name("demo_flies.mp4"), 0, 5)
    clock, out = FakeClock(), tmp_path / "run"
    opener = failing(clock, 4, lambda: FakeCam(clock, 5, fps=25.0, image=lambda k: clip[k]))
    opts = LiveOptions(source=STREAM, out_dir=out, boxes=tuple(load_boxes_file(BOXES)),
                       resume=True, quiet=True, opener=opener, clock=clock,
                       capture=CaptureConfig(drop="none", max_frames=5))  # fmt: skip
    summary = run_live(opts)  # (before: "cannot open this stream", exit 2)
    assert len(opener.tries) == 5 and clock.waits[:4] == [0.25, 0.5, 1.0, 2.0]
    assert summary.captured == 5
    rows = read_rows(sorted(out.glob("*.tracks.csv")))
    assert [int(r["frame"]) for r in rows[::2]] == list(range(5))


def test_without_resume_a_stream_down_at_start_is_one_line(tmp_path):
    opts = LiveOptions(source=STREAM, out_dir=tmp_path / "run", quiet=True,
                       boxes=tuple(load_boxes_file(BOXES)), opener=lambda s, t: None,
                       clock=FakeClock())  # fmt: skip
    with pytest.raises(InputError, match="cannot open this stream"):
        run_live(opts)


def test_sighup_stops_a_run_after_the_frame_in_hand_as_sigterm_does():
    guard = signal.signal(signal.SIGHUP, lambda *a: pytest.fail("SIGHUP not handled"))
    try:
        clock = FakeClock()
        src = LiveSource(
            Capture(
                "x.mp4",
                CaptureConfig(queue_size=64, drop="none"),
                clock=clock,
                opener=lambda s, t: FakeCam(clock, 10**6),
            )
        )
        got = []
        for index, _ in src:
            got.append(index)
            if index == 4:
                os.kill(os.getpid(), signal.SIGHUP)
        assert src.stopped_by == "SIGHUP" and got[:5] == list(range(5))
        assert signal.getsignal(signal.SIGHUP) is not None
    finally:
        signal.signal(signal.SIGHUP, guard)


def test_a_stop_signal_the_process_ignores_stays_ignored():
    """``nohup steptrack live`` keeps ignoring SIGHUP (a closed terminal); SIGTERM still
    ends the run in order."""
    import signal

    from steptrack.live.capture import stop_signals

    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        assert signal.SIGHUP not in stop_signals() and signal.SIGTERM in stop_signals()
    finally:
        signal.signal(signal.SIGHUP, old)
    assert signal.SIGHUP in stop_signals()
