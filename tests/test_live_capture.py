"""The live capture thread: stamps, the bounded drop-oldest queue, gaps after a reconnect.

Every test runs on :mod:`tests.live_clock`'s fake clock and fake camera: times, pacing,
outages and durations follow the fake clock, and a gated camera gives the reader frames
only when the test lets them through, so what is dropped does not depend on the load.
"""

from __future__ import annotations

import math

import pytest
from steptrack.errors import InputError
from steptrack.live.capture import Capture, CaptureConfig, LiveSource
from steptrack.live.sources import source_kind

from .live_clock import FakeCam, FakeClock, Gate, wait_captured, wait_done


def drain(source: LiveSource):
    out = []
    for index, frame in source:
        out.append((index, frame, source.current))
    return out


def gated(cfg: CaptureConfig, n: int, source: str = "x.mp4"):
    """A capture of ``n`` gated fake frames (100 per fake second would not be exact: 64)."""
    clock, gate = FakeClock(), Gate()
    holder: list[Capture] = []
    cap = Capture(
        source,
        cfg,
        clock=clock,
        opener=lambda s, t: FakeCam(clock, n, gate=gate, stopped=lambda: holder[0]._stop.is_set()),
    )
    holder.append(cap)
    return cap, gate, clock


def drain_slowly(cap: Capture, gate: Gate, n: int, per_frame: int, wait: bool = True):
    """Consume ``cap`` as a tracker ``per_frame`` times slower than the camera: after each
    tracked frame, ``per_frame`` more frames arrive before the next one is taken (``wait``
    False: they are let through only; a reader that waits for room cannot take them all)."""
    source = LiveSource(cap)
    out = []
    gate.let(1)
    for index, frame in source:
        out.append((index, frame, source.current))
        if frame is not None and gate.let_through < n:
            gate.let(min(per_frame, n - gate.let_through))
            if wait:
                wait_captured(cap, gate.let_through)
    return out


def test_source_kinds():
    assert source_kind("0") == "camera" and source_kind("/dev/video2") == "camera"
    assert source_kind("rtsp://127.0.0.1:8554/x") == "stream"
    assert source_kind("tcp://127.0.0.1:5000") == "stream"
    assert source_kind("clip.mp4") == "file"


def test_every_frame_in_order_with_stamps_when_the_consumer_keeps_up():
    clock = FakeClock()
    cap = Capture(
        "x.mp4", CaptureConfig(queue_size=64), clock=clock, opener=lambda s, t: FakeCam(clock, 20)
    )
    got = drain(LiveSource(cap))
    assert [i for i, _, _ in got] == list(range(20))
    assert all(f is not None and int(f[0, 0, 0]) == i for i, f, _ in got)
    # stamped when each frame arrived: one fake frame period (1/64 s) after the last
    assert [st.mono for _, _, st in got] == [1000.0 + (i + 1) / 64 for i in range(20)]
    assert [st.utc for _, _, st in got] == [1.8e9 + (i + 1) / 64 for i in range(20)]
    assert all(st.index == i and not st.dropped and not st.gap for i, _, st in got)
    assert [st.pts for _, _, st in got][:3] == [1 / 64, 2 / 64, 3 / 64]
    assert cap.captured == 20 and cap.dropped == 0


def test_a_slow_consumer_drops_the_oldest_and_every_dropped_frame_keeps_its_row():
    cap, gate, _ = gated(CaptureConfig(queue_size=2), 60)
    got = drain_slowly(cap, gate, 60, per_frame=3)  # 3 frames arrive per tracked frame
    assert [i for i, _, _ in got] == list(range(60))  # one row per captured frame
    tracked = [i for i, f, _ in got if f is not None]
    assert tracked == [0, 2, *range(5, 57, 3), 58, 59]  # the queue of 2 keeps the newest
    dropped = [i for i, f, st in got if st.dropped]
    assert cap.dropped == len(dropped) == 60 - len(tracked)
    assert all(f is None for i, f, st in got if st.dropped)
    assert all(int(f[0, 0, 0]) == i for i, f, st in got if f is not None)
    # a dropped frame's stamp is its own capture time: times stay true
    assert [st.mono for _, _, st in got] == [1000.0 + (i + 1) / 64 for i in range(60)]


def test_drop_newest_keeps_the_queued_frames():
    cap, gate, _ = gated(CaptureConfig(queue_size=2, drop="newest"), 40)
    got = drain_slowly(cap, gate, 40, per_frame=3)
    assert [i for i, _, _ in got] == list(range(40))
    assert [i for i, f, _ in got if f is not None][:4] == [0, 1, 2, 4]  # the queued ones
    assert cap.dropped == sum(st.dropped for _, _, st in got) > 0


def test_a_lost_stream_is_reopened_and_the_gap_is_numbered_by_time():
    clock, opened = FakeClock(), []

    def opener(source, timeout):
        opened.append(clock.monotonic())
        if len(opened) in (1, 3):  # 10 frames; the first retry fails: backoff, try again
            return FakeCam(clock, 10, start=10 * len(opened))
        return None

    cfg = CaptureConfig(queue_size=64, backoff_s=(0.125, 0.25), max_frames=20)
    cap = Capture("tcp://127.0.0.1:1", cfg, opener=opener, clock=clock)
    got = drain(LiveSource(cap))
    assert clock.waits == [0.125] and cap.reconnects == 1
    # the outage: 0.125 s at 64 fps is 8 frame periods, 7 frames never captured
    assert [i for i, _, st in got if st.gap] == list(range(10, 17)) and cap.gap_frames == 7
    assert [i for i, _, _ in got] == list(range(27))  # numbers stay consecutive
    assert all(f is None for _, f, st in got if st.gap)
    assert [int(f[0, 0, 0]) for _, f, _ in got if f is not None] == [*range(10, 20), *range(30, 40)]
    monos = [st.mono for _, _, st in got]
    assert monos == sorted(monos)


def test_a_file_ends_the_run_and_duration_stops_a_looping_one():
    clock = FakeClock()
    cap = Capture(
        "x.mp4", CaptureConfig(queue_size=64), clock=clock, opener=lambda s, t: FakeCam(clock, 5)
    )
    assert len(drain(LiveSource(cap))) == 5
    cfg = CaptureConfig(queue_size=64, loop=True, duration_s=0.5)
    cap = Capture("x.mp4", cfg, clock=clock, opener=lambda s, t: FakeCam(clock, 5, fps=32))
    got = drain(LiveSource(cap))
    # looped (frames 0-4 again and again), then stopped by 0.5 s of capture at 32 fps
    assert [i for i, _, _ in got] == list(range(17))
    assert [int(f[0, 0, 0]) for _, f, _ in got] == [i % 5 for i in range(17)]


def test_realtime_paces_a_file_at_its_frame_rate():
    clock = FakeClock()
    cap = Capture(
        "x.mp4",
        CaptureConfig(queue_size=64, realtime=True),
        clock=clock,
        opener=lambda s, t: FakeCam(clock, 21, period=0.0),
    )  # a file reads at once
    got = drain(LiveSource(cap))
    monos = [st.mono for _, _, st in got]
    assert monos == pytest.approx([monos[0] + i / 64 for i in range(21)], abs=1e-9)
    assert len(clock.waits) == 21  # one per read after the first (the last finds the end)


def test_a_slow_first_read_is_no_burst_and_the_duration_counts_from_the_first_frame():
    # a decoder that takes 0.5 s to give its first frame (a loaded machine): pacing and the
    # duration count from that frame, so 1 s at 64 fps is frames 0-64, 1/64 s apart (as the
    # loop test's 0.5 s at 32 fps is 17; before: the 32 frames "due" during the slow read
    # came at once, 97 in all)
    clock = FakeClock()

    class SlowStart(FakeCam):
        def read(self):
            if self.i == 0:
                clock.advance(0.5)
            return super().read()

    cap = Capture(
        "x.mp4",
        CaptureConfig(queue_size=256, realtime=True, duration_s=1.0),
        clock=clock,
        opener=lambda s, t: SlowStart(clock, 500, period=0.0),
    )
    monos = [st.mono for _, _, st in drain(LiveSource(cap))]
    assert len(monos) == 65
    assert monos == pytest.approx([monos[0] + i / 64 for i in range(65)], abs=1e-9)


def test_stop_ends_the_iteration_and_a_source_that_never_opens_is_one_line():
    cap, gate, _ = gated(CaptureConfig(queue_size=4), 10**6)
    src, got = LiveSource(cap), []
    gate.let(1)
    for index, _ in src:
        got.append(index)
        if len(got) == 5:
            src.stop()
        else:
            gate.let(1)
    assert got == list(range(5)) and src.stopped_by == "stop"
    bad = Capture("tcp://127.0.0.1:9", CaptureConfig(), opener=lambda s, t: None)
    with pytest.raises(InputError, match="cannot open"):
        drain(LiveSource(bad))


def test_config_is_checked():
    with pytest.raises(InputError):
        CaptureConfig(queue_size=0)
    with pytest.raises(InputError):
        CaptureConfig(drop="random")
    assert math.isnan(CaptureConfig().duration_s or math.nan)


def test_drop_none_makes_the_reader_wait():
    cap, gate, _ = gated(CaptureConfig(queue_size=2, drop="none"), 30)
    got = drain_slowly(cap, gate, 30, per_frame=3, wait=False)
    assert [i for i, f, _ in got if f is not None] == list(range(30)) and cap.dropped == 0


def test_the_first_frame_waits_for_the_consumer():
    """However late the consumer starts, frame 0 (the tracker's init) is delivered first."""
    clock = FakeClock()
    cap = Capture(
        "x.mp4", CaptureConfig(queue_size=2), clock=clock, opener=lambda s, t: FakeCam(clock, 30)
    )
    cap.start()
    wait_done(cap)  # the reader is done before the consumer takes anything
    got = drain(LiveSource(cap))
    assert got[0][0] == 0 and got[0][1] is not None
    assert [i for i, _, _ in got] == list(range(30))
    assert got[-1][1] is not None and cap.dropped == 28  # 0 kept, and the newest
