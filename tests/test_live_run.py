"""A live run on the demo clip paced at its frame rate: rows, segments, processor, UDP.

The rows must equal an offline Tracker run over exactly the frames the live run tracked
(the dropped ones are skipped by both), every frame gets a row (dropped ones too), every
tracked frame reaches the processor in order, and a test socket receives one datagram per
frame with its capture -> publish latency.
"""

from __future__ import annotations

import csv
import json
import math
import socket
import threading
from pathlib import Path

import numpy as np
import pytest
import steptrack
from steptrack.errors import InputError
from steptrack.io.boxes import load_boxes_file
from steptrack.io.tracks_read import read_tracks
from steptrack.live import CaptureConfig, LiveOptions, run_live

from .live_processors import Recorder
from .support import read_frames

DATA = Path(steptrack.__file__).parent / "data"
CLIP, BOXES = DATA / "demo_flies.mp4", DATA / "demo_flies_boxes.json"
HERE = Path(__file__).parent


def read_rows(paths):
    rows = []
    for p in paths:
        with open(p, newline="") as f:
            rows += list(csv.DictReader(f))
    return rows


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """One 3 s run: 1 s segments, a UDP listener, the Recorder processor, DLC CSV per segment."""
    out = tmp_path_factory.mktemp("live") / "run"
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    got: list[dict] = []
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            try:
                got.append(json.loads(sock.recv(65536)))
            except TimeoutError:
                continue

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    Recorder.instances.clear()
    opts = LiveOptions(
        source=str(CLIP), out_dir=out, boxes=tuple(load_boxes_file(BOXES)),
        capture=CaptureConfig(realtime=True, duration_s=3.0, queue_size=2), segment_s=1.0,
        publish=(f"udp://127.0.0.1:{sock.getsockname()[1]}",),
        processors=("tests.live_processors:Recorder",), dlc="csv", quiet=True,
    )  # fmt: skip
    summary = run_live(opts)
    stop.set()
    t.join(5)
    sock.close()
    return out, summary, got


def test_every_frame_has_its_rows_across_segments(live_run):
    out, summary, _ = live_run
    segs = sorted(out.glob("*.tracks.csv"))
    assert len(segs) >= 2 and len(summary.segments) == len(segs)  # 3 s in 1 s segments
    assert not list(out.glob("*.partial"))
    rows = read_rows(segs)
    frames = [int(r["frame"]) for r in rows]
    n = frames[-1] + 1
    assert frames == [f for f in range(n) for _ in range(2)]  # no frame lost or doubled
    assert 60 <= n <= 85  # 3 s at 25 fps
    assert [r["target"] for r in rows[:2]] == ["fly0", "fly1"]
    for r in rows:
        dropped = r["dropped"] == "1"
        assert math.isnan(float(r["x1"])) == dropped
        assert r["decode_failed"] == "0" and r["gap"] == "0"
        assert math.isfinite(float(r["pose_ms"])) != dropped
        if not dropped:
            assert float(r["publish_ms"]) >= float(r["pose_ms"]) > 0
    utc = [r["utc"] for r in rows]
    assert utc == sorted(utc) and utc[0].endswith("Z") and "T" in utc[0]
    mono = [float(r["capture_s"]) for r in rows]
    assert mono == sorted(mono) and mono[-1] - mono[0] == pytest.approx(n / 25.0, abs=0.5)
    for p in segs:  # each segment reads as a tracks CSV and has its DLC file
        t = read_tracks(p)
        assert t.target_ids == ["fly0", "fly1"] and t.keypoints.shape[2] == 13
        assert p.with_name(p.name.replace(".tracks.csv", ".dlc.csv")).exists()
    record = json.loads((out / "live.json").read_text())
    assert record["segments"] == [p.name for p in segs] and record["ids"] == ["fly0", "fly1"]
    # the run records its tracker settings and its capture's counters
    from steptrack.tracker_config import settings

    run = record["runs"][-1]
    assert set(run["tracker"]) == set(settings()) and run["tracker"]["reuse"] is False
    dropped = sum(r["dropped"] == "1" for r in rows) // 2
    assert run["capture"]["dropped"] == dropped and run["capture"]["captured"] == n
    assert run["capture"]["lost"] == run["capture"]["gap_frames"] == 0
    assert (out / "state.npz").exists()


def test_rows_equal_an_offline_run_over_the_tracked_frames(live_run):
    out, _, _ = live_run
    rows = read_rows(sorted(out.glob("*.tracks.csv")))
    tracked = sorted({int(r["frame"]) for r in rows if r["dropped"] == "0"})
    frames = read_frames(CLIP, 0, tracked[-1] + 1)
    specs = load_boxes_file(BOXES)
    tr = steptrack.Tracker(steptrack.load("flies"))
    results = {0: tr.init(frames[0], np.stack([s.box for s in specs]), ids=["fly0", "fly1"])}
    for f in tracked[1:]:
        results[f] = tr.step(frames[f])
    for r in rows:
        f = int(r["frame"])
        if f not in results:
            continue
        t = results[f].by_id(r["target"])
        live_box = [float(r[k]) for k in ("x1", "y1", "x2", "y2")]
        np.testing.assert_allclose(live_box, t.box_xyxy, atol=2e-3)
        assert float(r["head_x"]) == pytest.approx(t.keypoints[0, 0], abs=2e-3)
        assert r["lost"] == str(int(t.lost))


def test_the_processor_sees_every_tracked_frame_in_order(live_run):
    out, _, _ = live_run
    rows = read_rows(sorted(out.glob("*.tracks.csv")))
    tracked = [int(r["frame"]) for r in rows[::2] if r["dropped"] == "0"]
    (rec,) = Recorder.instances
    assert [c[0] for c in rec.calls] == tracked
    assert all(c[1] == ("fly0", "fly1") and c[2] == (800, 784, 3) for c in rec.calls)
    assert rec.closed == 1


def test_one_datagram_per_frame_with_capture_to_publish_latency(live_run):
    out, _, got = live_run
    rows = read_rows(sorted(out.glob("*.tracks.csv")))
    by_frame = {int(r["frame"]): r for r in rows[::2]}
    assert [m["frame"] for m in got] == sorted(by_frame)  # one each, in order
    for m in got:
        r = by_frame[m["frame"]]
        assert m["dropped"] == (r["dropped"] == "1")
        assert m["capture_mono"] == pytest.approx(float(r["capture_s"]), abs=1e-5)
        if m["dropped"]:
            assert m["targets"] == []
            continue
        assert 0 < m["pose_ms"] <= m["publish_ms"] < 5000
        assert [t["id"] for t in m["targets"]] == ["fly0", "fly1"]
        t0 = m["targets"][0]
        assert len(t0["keypoints"]) == 13 and t0["state"] in ("tracked", "lost", "reacquired")
        assert t0["reused"] is (r["reused"] == "1")
        assert t0["box"][0] == pytest.approx(float(r["x1"]), abs=2e-3)


def test_bad_processors_and_urls_are_one_line_errors(tmp_path):
    from steptrack.live.publish import load_processor, parse_udp

    with pytest.raises(InputError, match="close"):
        load_processor(f"{HERE / 'live_processors.py'}:NoClose")
    with pytest.raises(InputError, match="ModuleNotFoundError"):
        load_processor("no_such_module_xyz:Thing")
    with pytest.raises(InputError, match="udp://HOST:PORT"):
        parse_udp("tcp://127.0.0.1:5")
