"""``--record-video``: one MP4 per tracks segment whose frame k is the row of frame k.

The run test paces the demo clip (``--realtime``, 1 s segments) and matches every video
frame to the clip frame nearest to it (mean absolute difference over the pixels that move
in the clip: mp4v is lossy): the match is the row's frame; what it checks holds at any
speed of the machine. The unit tests drive the sinks by hand over the fake clock and gated
fake camera of :mod:`tests.live_clock` with drops and an outage decided by the test: a
dropped frame's own image is written (or the last image again when it was not kept), a gap
row is black. The failed-then-resumed run reads the clip on the fake clock.
"""

from __future__ import annotations

import json
import threading

import cv2
import numpy as np
import pytest
from steptrack.cli import main
from steptrack.errors import OutputError
from steptrack.live.capture import Capture, CaptureConfig, LiveSource
from steptrack.live.recorder import VideoRecorder, partial_video, recover_videos, video_path
from steptrack.live.segments import SegmentedTracks
from steptrack.live.timing import FrameClock

from .live_clock import FakeCam, FakeClock, Gate, wait_captured
from .live_support import BOXES, CLIP, read_rows
from .support import read_frames


def video_frames(path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(f)
    cap.release()
    return out


class ClipMatcher:
    """Which clip frame a decoded video frame is: the nearest of frames ``f-4..f+4`` by mean
    absolute difference over the pixels that move in the clip (mp4v is lossy)."""

    def __init__(self, n: int = 100) -> None:
        self.clip = np.stack(read_frames(CLIP, 0, n)).astype(np.int16)
        self.moving = self.clip.std(axis=0).max(axis=-1) > 8  # the flies' pixels
        assert self.moving.sum() > 500

    def __call__(self, img: np.ndarray, f: int) -> int:
        lo = max(0, f - 4)
        near = self.clip[lo : f + 5][:, self.moving]
        d = np.abs(near - img[self.moving].astype(np.int16)).mean(axis=(1, 2))
        return lo + int(np.argmin(d))


def test_a_video_per_segment_whose_frames_are_the_rows_frames(tmp_path):
    out = tmp_path / "run"
    rc = main(["live", str(CLIP), "--realtime", "--boxes", str(BOXES), "--out", str(out),
               "--duration", "3s", "--segment", "1s", "--record-video", "--quiet"])  # fmt: skip
    assert rc == 0
    segs = sorted(out.glob("*.tracks.csv"))
    assert len(segs) >= 2  # 3 s in 1 s segments
    assert sorted(out.glob("*.mp4")) == [video_path(s) for s in segs]
    assert not list(out.glob(".*.partial.mp4"))
    record = json.loads((out / "live.json").read_text())
    assert [v["video"] for v in record["videos"]] == [video_path(s).name for s in segs]
    which = ClipMatcher()
    repeated, prev = 0, -1  # the clip frame the previous video frame shows
    for seg, entry in zip(segs, record["videos"], strict=True):
        frames = sorted({int(r["frame"]) for r in read_rows([seg])})
        video = video_frames(video_path(seg))
        assert len(video) == len(frames) == entry["frames"]
        assert entry["black"] == 0  # a file has no outage
        repeated += entry["repeated"]
        again = 0
        for k, (f, img) in enumerate(zip(frames, video, strict=True)):
            match = which(img, f)
            if match != f:  # only a frame whose image was not at hand: the last one again
                assert match == prev, (seg.name, k, f, match)
                again += 1
            prev = match
        assert again <= entry["repeated"]
    assert repeated == record["runs"][-1]["video"]["video_repeated"]


class Loop:
    """The sinks of a live run without a tracker: clock, segments, recorder. After each
    tracked frame ``per_frame`` more frames arrive (a tracker that slow makes the capture
    drop frames), until ``n`` have come."""

    def __init__(
        self, tmp_path, cap: Capture, gate: Gate, n: int, segment_s: float, per_frame: int
    ) -> None:
        self.source = LiveSource(cap)
        self.clock = FrameClock(self.source, clock=cap.clock)
        self.segments = SegmentedTracks(tmp_path, ("head",), ["a"], self.clock, segment_s)
        # room for every image: the encoder never falls behind however fast the loop runs
        self.rec = VideoRecorder(self.segments, self.source, self.clock, 25.0, max_images=n)
        self.stamps = []
        gate.let(1)
        for index, frame in self.source:
            for sink in (self.clock, self.segments, self.rec):
                sink.write(index, frame, None)
            self.stamps.append(self.clock.stamp)
            if frame is not None and gate.let_through < n:  # dropped frames cost nothing
                gate.let(min(per_frame, n - gate.let_through))
                wait_captured(cap, gate.let_through)
        for sink in (self.clock, self.segments, self.rec):
            sink.close()


def value_of(i: int) -> int:
    return 40 + (i * 13) % 200  # neighbours differ by 13 grey levels (mp4v: within 6)


def grey(i: int) -> np.ndarray:
    """A 64x64 frame of one grey level per frame (``value_of``): easy to tell apart."""
    return np.full((64, 64, 3), value_of(i), np.uint8)


@pytest.mark.parametrize("keep", [16, 0])
def test_dropped_frames_and_gaps_keep_the_alignment(tmp_path, keep):
    clock, gate, opened, holder = FakeClock(), Gate(), [], []

    def opener(source, timeout):  # 60 frames, an outage of 0.3125 s (20 periods), 60 more
        opened.append(1)
        if len(opened) > 2:
            return None
        if len(opened) == 2:
            clock.advance(0.3125)
        return FakeCam(clock, 60, start=60 * (len(opened) - 1), gate=gate, image=grey,
                       stopped=lambda: holder[0]._stop.is_set())  # fmt: skip

    cfg = CaptureConfig(queue_size=2, keep_dropped=keep, backoff_s=(0.0625, 0.125),
                        max_frames=120)  # fmt: skip
    cap = Capture("tcp://127.0.0.1:1", cfg, opener=opener, clock=clock)
    holder.append(cap)
    loop = Loop(tmp_path, cap, gate, 120, segment_s=0.25, per_frame=3)
    st = loop.stamps
    assert sum(s.dropped for s in st) == cap.dropped > 0
    assert sum(s.gap for s in st) == cap.gap_frames == 19  # 20 periods: 19 frames missing
    segs = loop.segments.finished
    assert len(segs) >= 2 and [video_path(s) for s in segs] == sorted(tmp_path.glob("*.mp4"))
    # what each row frame must show: its own grey, black in a gap, the last frame written
    # again (an image, or black after a gap) for a dropped frame whose image was not kept
    captured_value = {}  # frame number -> grey level, from the order frames were read
    shown, last = [], None
    for s in st:
        if s.gap:
            shown.append(0)
            last = 0
            continue
        captured_value[s.index] = value_of(len(captured_value))
        if s.dropped and not keep:
            shown.append(last)
        else:
            last = captured_value[s.index]
            shown.append(last)
    got = []
    for seg in segs:
        rows = read_rows([seg])
        video = video_frames(video_path(seg))
        assert len(video) == len(rows)  # one target: a row per frame
        got += [int(round(float(v.mean()))) for v in video]
    assert len(got) == len(shown)
    bad = [(k, g, e) for k, (g, e) in enumerate(zip(got, shown, strict=True)) if abs(g - e) > 6]
    assert not bad, bad  # (row, grey seen, grey expected)
    entries = loop.rec.finished
    assert sum(e["black"] for e in entries) == sum(s.gap for s in st)
    assert sum(e["repeated"] for e in entries) == (0 if keep else sum(s.dropped for s in st))


def test_a_full_queue_repeats_the_last_image_and_is_counted(tmp_path, monkeypatch):
    from steptrack.live import recorder as record

    slow, held = record._Video.write, threading.Event()

    def write(self, image):  # an encoder that writes nothing until every frame is queued
        held.wait(30)
        slow(self, image)

    monkeypatch.setattr(record._Video, "write", write)
    fake = FakeClock()
    cap = Capture("x.mp4", CaptureConfig(queue_size=64, drop="none"), clock=fake,
                  opener=lambda s, t: FakeCam(fake, 40, image=grey))  # fmt: skip
    source = LiveSource(cap)
    clock = FrameClock(source, clock=fake)
    seg = SegmentedTracks(tmp_path, ("head",), ["a"], clock, 3600.0)
    rec = VideoRecorder(seg, source, clock, 25.0, max_images=1)
    for index, frame in source:  # the writer is held: a queue of 1 image overflows
        for sink in (clock, seg, rec):
            sink.write(index, frame, None)
    held.set()
    for sink in (clock, seg, rec):
        sink.close()
    (entry,) = rec.finished
    assert entry["frames"] == 40 and rec.overflows == entry["repeated"] > 0
    assert rec.status()["video_overflows"] == rec.overflows
    assert len(video_frames(video_path(seg.finished[0]))) == 40


def test_resume_finishes_a_readable_video_and_keeps_an_unreadable_one(tmp_path):
    seg_a, seg_b = tmp_path / "A.tracks.csv", tmp_path / "B.tracks.csv"
    seg_a.write_text("frame\n")
    (tmp_path / "B.tracks.csv.partial").write_text("frame\n")
    w = cv2.VideoWriter(str(partial_video(seg_a)), cv2.VideoWriter.fourcc(*"mp4v"), 25.0,
                        (32, 32))  # fmt: skip
    for _ in range(5):
        w.write(np.zeros((32, 32, 3), np.uint8))
    w.release()
    partial_video(seg_b).write_bytes(b"\0\0\0\x18ftypisom" + b"\0" * 100)  # killed: no index
    (tmp_path / ".C.partial.mp4").write_bytes(b"x")  # no segment C: not ours
    entries = recover_videos(tmp_path)
    assert entries == [
        {"video": "A.mp4", "segment": "A.tracks.csv", "frames": 5, "recovered": True},
        {"video": "B.mp4.unfinished", "segment": "B.tracks.csv", "unfinished": True,
         "recovered": True},
    ]  # fmt: skip
    assert len(video_frames(tmp_path / "A.mp4")) == 5
    assert (tmp_path / ".C.partial.mp4").exists()


def test_a_video_name_taken_is_never_replaced(tmp_path):
    from steptrack.live.recorder import _Video
    from steptrack.live.segments import segment_name

    utc = 1.8e9
    first = segment_name(tmp_path, utc)
    video_path(first).write_bytes(b"someone else's")
    second = segment_name(tmp_path, utc)  # the stem is taken by the video: another one
    assert second != first and second.name.endswith("-2.tracks.csv")
    with pytest.raises(OutputError, match="never replaces"):
        _Video(first, 25.0, (8, 8))


def test_a_failed_run_keeps_its_video_and_resume_finishes_it(tmp_path):
    from steptrack.io.boxes import load_boxes_file
    from steptrack.live import CaptureConfig, LiveOptions, run_live

    # the clip paced on a fake clock, every frame tracked (--drop none): the run's frames
    # and times are the same on any machine (on a loaded one, real time let 5 s pass
    # before the processor's 20th frame, or the resumed run's window pass with no frame)
    out, clock = tmp_path / "run", FakeClock()
    opts = LiveOptions(source=str(CLIP), out_dir=out, boxes=tuple(load_boxes_file(BOXES)),
                       capture=CaptureConfig(realtime=True, duration_s=5.0, drop="none"),
                       processors=("tests.live_processors:InterruptAt",), record_video=True,
                       quiet=True, clock=clock)  # fmt: skip
    with pytest.raises(KeyboardInterrupt):  # (a processor's error finishes the segments)
        run_live(opts)
    (part,) = out.glob("*.tracks.csv.partial")
    seg = part.with_name(part.name[: -len(".partial")])
    assert partial_video(seg).exists() and not video_path(seg).exists()
    resumed = LiveOptions(source=str(CLIP), out_dir=out, resume=True, record_video=True,
                          capture=CaptureConfig(realtime=True, duration_s=1.0, drop="none"),
                          quiet=True, clock=clock)  # fmt: skip
    summary = run_live(resumed)
    assert video_path(seg).exists() and not list(out.glob(".*.partial.mp4"))
    frames = sorted({int(r["frame"]) for r in read_rows([seg])})
    video = video_frames(video_path(seg))
    # the failed run wrote 19 rows, all tracked (its 20th frame failed: no row, no video
    # frame); the resumed run's rows go to a segment of its own
    assert len(video) == len(frames) == 19
    which = ClipMatcher()
    tracked = {int(r["frame"]) for r in read_rows([seg]) if r["dropped"] == "0"}
    assert all(which(img, f) == f for f, img in zip(frames, video, strict=True) if f in tracked)
    record = json.loads((out / "live.json").read_text())
    names = [v["video"] for v in record["videos"]]
    assert names[0] == video_path(seg).name and record["videos"][0]["recovered"]
    assert [p.name for p in summary.videos] == names[1:] and len(names) == 2
    (new,) = [s for s in sorted(out.glob("*.tracks.csv")) if s != seg]
    assert len(video_frames(video_path(new))) == len({r["frame"] for r in read_rows([new])})


def test_no_mp4v_writer_is_one_line_before_any_output(tmp_path, capsys, monkeypatch):
    from steptrack.live import recorder as record

    monkeypatch.setattr(record, "open_writer", lambda *a: None)
    out = tmp_path / "run"
    rc = main(["live", str(CLIP), "--realtime", "--boxes", str(BOXES), "--out", str(out),
               "--record-video", "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "mp4v" in err and "Traceback" not in err
    assert not out.exists()  # this start made the folder: a failed start removes it
