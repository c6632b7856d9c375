"""Segments: rows reach the disk while open (the flusher, every 0.5 s: the test waits for
the rows, not for a time), rotation by capture time finishes the old segment atomically, a
killed run's ``.partial`` is cut to whole frames."""

from __future__ import annotations

import math
import threading
from types import SimpleNamespace

from steptrack.io.tracks_read import read_tracks
from steptrack.live.capture import Stamp
from steptrack.live.segments import SegmentedTracks, recover_partials

NAMES = ("head", "tail")


def clock_at(mono: float, index: int, dropped: bool = False) -> SimpleNamespace:
    return SimpleNamespace(
        stamp=Stamp(index, mono, 1.8e9 + mono, dropped=dropped),
        pose_ms=math.nan if dropped else 12.5,
        publish_ms=math.nan,
        trigger="",
    )


def test_rows_are_on_disk_within_a_second_and_segments_rotate(tmp_path):
    clock = clock_at(0.0, 0)
    seg = SegmentedTracks(tmp_path, NAMES, ["a", "b"], clock, segment_s=10.0)  # type: ignore[arg-type]
    for i in range(3):
        clock.stamp = Stamp(i, 0.04 * i, 1.8e9 + 0.04 * i, dropped=i == 1)
        clock.pose_ms = math.nan if i == 1 else 12.5
        seg.write(i, None, None)
    part = next(tmp_path.glob("*.tracks.csv.partial"))
    assert seg._flusher.is_alive()  # it syncs every flush_s (0.5 s): no close needed
    for _ in range(1500):  # until the rows are on disk (30 s at most): read through
        lines = part.read_text().splitlines()  # another handle, what is on disk
        if len(lines) == 7:
            break
        threading.Event().wait(0.02)
    assert len(lines) == 1 + 3 * 2
    assert lines[3].split(",")[0] == "1" and lines[3].endswith(
        ",1,0,nan,nan,"
    )  # dropped; no trigger
    assert lines[1].split(",")[9] == "1"  # a frame that came without an image: decode_failed
    clock.stamp = Stamp(3, 10.5, 1.8e9 + 10.5)  # 10 s later: a new segment
    seg.write(3, None, None)
    seg.close()
    finals = sorted(tmp_path.glob("*.tracks.csv"))
    assert len(finals) == 2 and not list(tmp_path.glob("*.partial"))
    assert [list(read_tracks(p).frames) for p in finals] == [[0, 1, 2], [3]]
    assert seg.finished == finals


def test_a_killed_runs_partial_is_cut_to_whole_frames(tmp_path):
    clock = clock_at(0.0, 0)
    seg = SegmentedTracks(tmp_path, NAMES, ["a", "b"], clock)  # type: ignore[arg-type]
    for i in range(4):
        clock.stamp = Stamp(i, 0.04 * i, 1.8e9)
        seg.write(i, None, None)
    seg.abort()  # as after a crash: the .partial stays
    part = next(tmp_path.glob("*.partial"))
    text = part.read_text()
    part.write_text(text[: text.rindex("\n", 0, len(text) - 1) - 5])  # torn: frame 3 half gone
    assert recover_partials(tmp_path, 2) == []  # only the segments a run record lists
    (done,) = recover_partials(tmp_path, 2, [part.name[: -len(".partial")]])
    assert list(read_tracks(done).frames) == [0, 1, 2]


def test_segments_with_and_without_the_trigger_column_read(tmp_path):
    """Segments of older versions end at publish_ms; newer ones add trigger: both read."""
    from steptrack.io.tracks import header

    live = ["utc", "capture_s", "pts_s", "dropped", "gap", "pose_ms", "publish_ms"]
    row = "0,a,1,2,3,4,0.9,0,0,0,0,0,0,5,6,0.8,7,8,0.7,2027-01-15T08:00:00.040Z,0.04,nan,0,0,1,2"
    for name, cols, tail in (("old", live, ""), ("new", [*live, "trigger"], ",zone;close")):
        p = tmp_path / f"{name}.tracks.csv"
        p.write_text(",".join(header(NAMES) + cols) + "\n" + row + tail + "\n")
        t = read_tracks(p)
        assert t.keypoint_names == NAMES and t.keypoints[0, 0, 1].tolist() == [7.0, 8.0, 0.7]
