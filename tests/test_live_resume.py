"""``kill -9`` of ``steptrack live`` mid-segment, then ``--resume``: no finished segment lost
or changed, the open one keeps every row flushed before the kill, and the same ids go on
from the snapshot (on the looping clip the flies jump back to the start, so they must be
found again under their own ids). ``--drop none`` lets the tracker see every frame, so
what is tested does not depend on the machine's load. With ``--record-video``: finished
segments keep their videos, the killed one's video temp (an MP4 without its index) is kept
as ``.mp4.unfinished``, the resumed run's segments get theirs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from steptrack.io.tracks_read import read_tracks

from .live_support import BOXES, CLIP, ROOT, assert_identities, clip_index, read_rows
from .support import read_frames


def live(out, *extra, env=None):
    cmd = [
        sys.executable,
        "-m",
        "steptrack.cli",
        "live",
        str(CLIP),
        "--realtime",
        "--loop",
        "--out",
        str(out),
        "--quiet",
        "--drop",
        "none",
        "--record-video",
        "--processor",
        "tests.live_processors:HashLog",
        *extra,
    ]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip


def mp4(segment):
    """A segment's video (``--record-video``)."""
    return segment.with_name(segment.name.replace(".tracks.csv", ".mp4"))


def whole_frames(text: str, n_targets: int = 2) -> str:
    """``text`` cut after its last complete frame (every row of it, newline-terminated)."""
    lines = text.split("\n")[:-1]  # a torn last line is not a row
    head, rows = lines[:1], lines[1:]
    while rows and sum(r.split(",", 1)[0] == rows[-1].split(",", 1)[0] for r in rows) % n_targets:
        rows.pop()
    return "\n".join(head + rows) + "\n"


@pytest.mark.slow
def test_kill_9_then_resume(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "STEPTRACK_TEST_HASHES": str(tmp_path / "hashes.txt")}
    p = live(out, "--boxes", str(BOXES), "--segment", "2s", "--snapshot-every", "1s", env=env)
    try:
        deadline = time.monotonic() + 90
        parts, before, videos, flushed = [], {}, {}, ""
        while time.monotonic() < deadline:  # finished segments (and videos), rows in the open one
            assert p.poll() is None, p.communicate()
            time.sleep(0.1)
            done = sorted(out.glob("*.tracks.csv"))
            parts = sorted(out.glob("*.tracks.csv.partial"))
            try:
                if not (done and parts and (out / "state.npz").exists()
                        and all(mp4(q).exists() for q in done)
                        and parts[0].stat().st_size > 3000):  # fmt: skip
                    continue
                time.sleep(0.5)  # more rows flushed
                before = {q.name: q.read_bytes() for q in done}
                videos = {mp4(q).name: mp4(q).read_bytes() for q in done}
                flushed = parts[0].read_text()
            except FileNotFoundError:  # the open segment rotated meanwhile: look again
                continue
            break
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        p.kill()
    assert parts and before
    hashes_file = tmp_path / "hashes.txt"
    resumed_from = len(hashes_file.read_text().splitlines())
    r = live(out, "--resume", "--duration", "120s", env=env)
    try:  # 25 frames after the restart, then SIGTERM: the run finishes cleanly
        deadline = time.monotonic() + 120
        while (
            time.monotonic() < deadline
            and r.poll() is None
            and (len(hashes_file.read_text().splitlines()) < resumed_from + 25)
        ):
            time.sleep(0.1)
        r.send_signal(signal.SIGTERM)
        _, err = r.communicate(timeout=60)
    finally:
        r.kill()
    assert r.returncode == 0, err
    for name, data in before.items():  # finished segments untouched
        assert (out / name).read_bytes() == data
    for name, data in videos.items():  # and their videos
        assert (out / name).read_bytes() == data
    kept = out / parts[0].name[: -len(".partial")]
    assert kept.exists() and not list(out.glob("*.partial"))
    assert kept.read_text().startswith(whole_frames(flushed))  # every flushed row kept
    segs = sorted(out.glob("*.tracks.csv"))
    assert len(segs) > len(before) + 1  # the kept one and the resumed run's
    assert len(videos) == len(before) and not list(out.glob(".*.partial.mp4"))
    assert not mp4(kept).exists()  # killed: its video has no index, kept as .mp4.unfinished
    unfinished = mp4(kept).with_name(mp4(kept).name + ".unfinished")
    assert unfinished.exists()
    listed = json.loads((out / "live.json").read_text())["videos"]
    assert {"video": unfinished.name, "segment": kept.name, "unfinished": True,
            "recovered": True} in listed  # fmt: skip
    for q in segs[len(before) + 1 :]:  # the resumed run's segments have their videos
        assert mp4(q).exists()
    rows = read_rows(segs)
    frames = [int(x["frame"]) for x in rows]
    assert frames == sorted(frames) and len(set(frames)) * 2 == len(frames)  # no frame twice
    resumed = read_tracks(segs[-1])
    assert resumed.target_ids == ["fly0", "fly1"]
    assert int(resumed.frames[0]) > int(read_tracks(kept).frames[-1])  # numbers go on
    hashes = [ln.split() for ln in hashes_file.read_text().splitlines()]
    which = clip_index(read_frames(CLIP, 0, 150), [(int(n), h) for n, h in hashes])
    assert_identities(rows, which, read_frames(CLIP, 0, 150), int(resumed.frames[0]) - 1)
