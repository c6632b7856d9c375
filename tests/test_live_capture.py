"""The live capture thread: stamps, the bounded drop-oldest queue, gaps after a reconnect."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from steptrack.errors import InputError
from steptrack.live.capture import Capture, CaptureConfig, LiveSource, source_kind


class FakeCap:
    """A capture that yields ``n`` numbered 4x4 frames, one every ``period`` s, then fails."""

    def __init__(self, n: int, period: float = 0.0, start: int = 0) -> None:
        self.n, self.period, self.i, self.start = n, period, 0, start
        self.released = False

    def isOpened(self) -> bool:  # noqa: N802 - the OpenCV name
        return True

    def read(self):
        if self.i >= self.n:
            return False, None
        if self.period:
            time.sleep(self.period)
        f = np.full((4, 4, 3), (self.start + self.i) % 256, np.uint8)
        self.i += 1
        return True, f

    def get(self, prop: int) -> float:
        import cv2

        if prop == cv2.CAP_PROP_FPS:
            return 100.0
        return 10.0 * self.i  # POS_MSEC

    def release(self) -> None:
        self.released = True


def drain(source: LiveSource, delay: float = 0.0):
    out = []
    for index, frame in source:
        out.append((index, frame, source.current))
        if delay:
            time.sleep(delay)
    return out


def test_source_kinds():
    assert source_kind("0") == "camera" and source_kind("/dev/video2") == "camera"
    assert source_kind("rtsp://127.0.0.1:8554/x") == "stream"
    assert source_kind("tcp://127.0.0.1:5000") == "stream"
    assert source_kind("clip.mp4") == "file"


def test_every_frame_in_order_with_stamps_when_the_consumer_keeps_up():
    cap = Capture("x.mp4", CaptureConfig(queue_size=64), opener=lambda s, t: FakeCap(20))
    got = drain(LiveSource(cap))
    assert [i for i, _, _ in got] == list(range(20))
    assert all(f is not None and int(f[0, 0, 0]) == i for i, f, _ in got)
    monos = [st.mono for _, _, st in got]
    assert monos == sorted(monos) and all(st.index == i for i, _, st in got)
    assert all(not st.dropped and not st.gap for _, _, st in got)
    assert all(abs(st.utc - time.time()) < 60 for _, _, st in got)
    assert [st.pts for _, _, st in got][:3] == [0.01, 0.02, 0.03]
    assert cap.captured == 20 and cap.dropped == 0


def test_a_slow_consumer_drops_the_oldest_and_every_dropped_frame_keeps_its_row():
    cap = Capture("x.mp4", CaptureConfig(queue_size=2), opener=lambda s, t: FakeCap(60, 0.002))
    got = drain(LiveSource(cap), delay=0.02)
    assert [i for i, _, _ in got] == list(range(60))  # one row per captured frame
    dropped = [i for i, f, st in got if st.dropped]
    assert dropped and cap.dropped == len(dropped)
    assert all(f is None for i, f, st in got if st.dropped)
    assert all(f is not None and int(f[0, 0, 0]) == i for i, f, st in got if not st.dropped)
    assert got[0][1] is not None  # the first frame (the tracker's init) is never dropped
    assert got[-1][1] is not None  # oldest first: the newest frame survives
    # a dropped frame's stamp is its own capture time: times stay true
    monos = [st.mono for _, _, st in got]
    assert monos == sorted(monos)


def test_drop_newest_keeps_the_queued_frames():
    cap = Capture("x.mp4", CaptureConfig(queue_size=2, drop="newest"),
                  opener=lambda s, t: FakeCap(40, 0.002))
    got = drain(LiveSource(cap), delay=0.02)
    assert [i for i, _, _ in got] == list(range(40))
    assert cap.dropped > 0 and got[1][1] is not None  # the queued second frame was kept


def test_a_lost_stream_is_reopened_and_the_gap_is_numbered_by_time():
    opened = []

    def opener(source, timeout):
        opened.append(time.monotonic())
        if len(opened) == 2:
            return None  # the first retry fails: backoff, then try again
        return FakeCap(10, 0.01, start=10 * len(opened))

    cfg = CaptureConfig(queue_size=64, backoff_s=(0.1, 0.2), duration_s=1.5)
    cap = Capture("tcp://127.0.0.1:1", cfg, opener=opener)
    got = drain(LiveSource(cap))
    gaps = [i for i, _, st in got if st.gap]
    assert cap.reconnects >= 1 and gaps, "the outage is marked"
    assert [i for i, _, _ in got] == list(range(len(got)))  # numbers stay consecutive
    # ~0.1 s outage at 100 fps: about 10 gap frames (not 0, not hundreds)
    first = [i for i in gaps if i < 30]
    assert 3 <= len(first) <= 40
    assert all(f is None for i, f, st in got if st.gap)
    frames_after = [i for i, f, st in got if f is not None and i > max(first)]
    assert frames_after, "frames arrive again after the reconnect"


def test_a_file_ends_the_run_and_duration_stops_a_looping_one():
    cap = Capture("x.mp4", CaptureConfig(queue_size=64), opener=lambda s, t: FakeCap(5))
    assert len(drain(LiveSource(cap))) == 5
    cfg = CaptureConfig(queue_size=64, loop=True, duration_s=0.3)
    cap = Capture("x.mp4", cfg, opener=lambda s, t: FakeCap(5, 0.005))
    t0 = time.monotonic()
    got = drain(LiveSource(cap))
    assert time.monotonic() - t0 < 5 and len(got) > 10  # looped, then stopped by time


def test_realtime_paces_a_file_at_its_frame_rate():
    cap = Capture("x.mp4", CaptureConfig(queue_size=64, realtime=True),
                  opener=lambda s, t: FakeCap(21))
    got = drain(LiveSource(cap))
    span = got[-1][2].mono - got[0][2].mono
    assert span == pytest.approx(0.2, abs=0.08)  # 20 intervals at 100 fps


def test_stop_ends_the_iteration_and_a_source_that_never_opens_is_one_line():
    cap = Capture("x.mp4", CaptureConfig(queue_size=4), opener=lambda s, t: FakeCap(10**6, 0.001))
    src = LiveSource(cap)
    threading.Timer(0.2, src.stop).start()
    got = drain(src)
    assert 0 < len(got) < 10**6 and src.stopped_by == "stop"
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
    cap = Capture("x.mp4", CaptureConfig(queue_size=2, drop="none"),
                  opener=lambda s, t: FakeCap(30, 0.001))
    got = drain(LiveSource(cap), delay=0.01)
    assert [i for i, f, _ in got if f is not None] == list(range(30)) and cap.dropped == 0


def test_the_first_frame_waits_for_the_consumer():
    """However late the consumer starts, frame 0 (the tracker's init) is delivered first."""
    cap = Capture("x.mp4", CaptureConfig(queue_size=2), opener=lambda s, t: FakeCap(30))
    cap.start()
    time.sleep(0.3)  # the reader is done before the consumer takes anything
    got = drain(LiveSource(cap))
    assert got[0][0] == 0 and got[0][1] is not None
    assert [i for i, _, _ in got] == list(range(30))
    assert got[-1][1] is not None and cap.dropped == 28  # 0 kept, and the newest
