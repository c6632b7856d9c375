"""Issue 30 item 5: the downtime between a run and its ``--resume`` gets ``gap=1`` rows.

A fake stream (:mod:`tests.live_clock`: the demo clip's frames at 25 fps of a fake clock)
is tracked for 20 frames; the run ends (cleanly, or failing mid-segment as a crash does);
7 s of the fake clock pass; ``--resume`` tracks 10 more. The frames the 7 s cost are
numbered and written as gap rows (a black video frame each), as an outage mid-run is, so
frame numbers and times stay true: frame n is at the first frame's time plus n / 25 s.
"""

from __future__ import annotations

import json

import pytest
from steptrack.io.boxes import load_boxes_file
from steptrack.live import CaptureConfig, LiveOptions, run_live
from steptrack.live.segments import parse_utc, video_path

from .live_clock import FakeCam, FakeClock
from .live_support import BOXES, CLIP, read_rows
from .support import read_frames
from .test_live_record import video_frames


@pytest.fixture(scope="module")
def clip():
    return read_frames(CLIP, 0, 40)


def options(out, clock, clip, **kw) -> LiveOptions:
    cams = iter(range(100))

    def opener(source, timeout):  # each open: the clip again, a frame every 1/25 s
        start = 40 * next(cams)
        return FakeCam(clock, 40, fps=25.0, start=start, image=lambda k: clip[k % 40])

    return LiveOptions(source="tcp://127.0.0.1:9", out_dir=out, opener=opener, clock=clock,
                       quiet=True, record_video=True, **kw)  # fmt: skip


@pytest.mark.parametrize("how", ["clean", "failed"])
def test_the_downtime_before_a_resume_is_gap_rows(tmp_path, clip, how):
    out, clock = tmp_path / "run", FakeClock()
    first = options(
        out,
        clock,
        clip,
        boxes=tuple(load_boxes_file(BOXES)),
        capture=CaptureConfig(max_frames=20, drop="none"),
        processors=("tests.live_processors:InterruptAt",) if how == "failed" else (),
    )
    if how == "failed":  # a second Ctrl-C at frame 19: aborted, its .partial left
        with pytest.raises(KeyboardInterrupt):
            run_live(first)
    else:
        run_live(first)
    before = read_rows(sorted(out.glob("*.tracks.csv*")))
    last, last_utc = int(before[-1]["frame"]), parse_utc(before[-1]["utc"])
    assert last == (18 if how == "failed" else 19)
    clock.advance(7.0)  # the downtime
    summary = run_live(
        options(out, clock, clip, resume=True, capture=CaptureConfig(max_frames=10, drop="none"))
    )
    segs = sorted(out.glob("*.tracks.csv"))
    rows = read_rows(segs)
    frames = [int(r["frame"]) for r in rows[::2]]
    assert frames == list(range(len(frames)))  # no number missing or twice
    new = [r for r in rows[::2] if int(r["frame"]) > last]
    gaps = [r for r in new if r["gap"] == "1"]
    tracked = [r for r in new if r["gap"] == "0"]
    assert len(tracked) == 10 and new[: len(gaps)] == gaps  # the gap comes first
    # the first new frame came 7 s + one frame period after the last row's frame
    assert len(gaps) == round((7.0 + 1 / 25 + (1 / 25 if how == "failed" else 0)) * 25) - 1
    assert summary.gap_frames == len(gaps)
    for r in new:  # every frame's time is the last row's plus its distance at 25 fps
        assert parse_utc(r["utc"]) == pytest.approx(
            last_utc + (int(r["frame"]) - last) / 25, abs=0.0015
        )
    (resumed,) = [s for s in segs if int(read_rows([s])[0]["frame"]) == last + 1]
    video = video_frames(video_path(resumed))
    assert len(video) == len(read_rows([resumed])) // 2
    assert all(v.max() == 0 for v in video[: len(gaps)])  # a gap row's frame is black
    assert video[len(gaps)].max() > 0


def test_a_segment_the_record_missed_still_counts(tmp_path, clip):
    """A run killed between finishing a segment and writing live.json, its snapshot older
    than its rows: the resume numbers on from the segment's last row, not the snapshot's."""
    out, clock = tmp_path / "run", FakeClock()
    run_live(
        options(
            out,
            clock,
            clip,
            boxes=tuple(load_boxes_file(BOXES)),
            capture=CaptureConfig(max_frames=5, drop="none"),
        )
    )
    old_state = (out / "state.npz").read_bytes()  # of frame 4
    run_live(
        options(out, clock, clip, resume=True, capture=CaptureConfig(max_frames=15, drop="none"))
    )
    record = json.loads((out / "live.json").read_text())
    missed = record["segments"].pop()  # as if killed before the record listed it finished:
    record["open"] = [missed]  # it is still listed open (so before its .partial was made)
    del record["last_frame"]
    (out / "live.json").write_text(json.dumps(record))
    (out / "state.npz").write_bytes(old_state)
    run_live(
        options(out, clock, clip, resume=True, capture=CaptureConfig(max_frames=5, drop="none"))
    )
    frames = [int(r["frame"]) for r in read_rows(sorted(out.glob("*.tracks.csv")))[::2]]
    assert frames == list(range(len(frames)))  # (before: 5..19 came twice)
    assert missed in json.loads((out / "live.json").read_text())["segments"]


def test_a_run_killed_before_its_first_snapshot_starts_again_from_its_boxes(tmp_path, clip):
    out, clock = tmp_path / "run", FakeClock()
    run_live(
        options(
            out,
            clock,
            clip,
            boxes=tuple(load_boxes_file(BOXES)),
            capture=CaptureConfig(max_frames=3, drop="none"),
        )
    )
    for p in [out / "state.npz", *out.glob("*.tracks.csv"), *out.glob("*.mp4")]:
        p.unlink()  # as killed after writing live.json, before any row or snapshot
    record = json.loads((out / "live.json").read_text())
    record["segments"], record["videos"] = [], []
    del record["last_frame"], record["runs"][-1]["ended_utc"]
    (out / "live.json").write_text(json.dumps(record))
    run_live(
        options(
            out,
            clock,
            clip,
            resume=True,  # (before: "no snapshot", exit 2)
            capture=CaptureConfig(max_frames=5, drop="none"),
        )
    )
    rows = read_rows(sorted(out.glob("*.tracks.csv")))
    assert [int(r["frame"]) for r in rows[::2]] == list(range(5))
    assert [r["target"] for r in rows[:2]] == ["fly0", "fly1"]
    assert all(r["gap"] == "0" for r in rows) and (out / "state.npz").exists()
