"""Triggers out, end to end: a live run of the demo clip with rules firing a serial port (a
real pseudo-terminal pair), a ZeroMQ PUB socket (a real SUB on 127.0.0.1) and a Lab
Streaming Layer outlet (a real inlet).

The truth is independent of the live run: ``steptrack track`` over the same clip, its CSV
read back and the same rules evaluated on it (:func:`evaluate_tracks`). Every frame is
tracked (``drop none``), so the live rows equal the offline ones and the rules must fire on
exactly the same frames; each output must have received exactly those firings, in order,
and nothing else.
"""

from __future__ import annotations

import json
import os
import socket
import threading
from pathlib import Path

import numpy as np
import pylsl  # steptrack[lsl], in dev: never skipped
import pytest
import steptrack
import zmq  # steptrack[zmq], in dev
from steptrack.cli import main as cli_main
from steptrack.io.boxes import load_boxes_file
from steptrack.io.tracks_read import read_tracks
from steptrack.live import CaptureConfig, LiveOptions, run_live
from steptrack.live.rules import load_rules
from steptrack.live.triggers import SEPARATOR, evaluate_tracks

from .live_support import BOXES, CLIP, read_rows

FRAMES = 100
PCUTOFF = 0.9  # above many of the clip's wing scores: masked points must never fire
WAIT_S = 120.0  # start-up waits this long at most for the SUB and the inlet (a loaded CI)

RULES = """
[outputs.arduino]
serial = "{tty}"

[outputs.bus]
zmq = "tcp://127.0.0.1:{port}"
topic = "st"
wait_s = {wait}

[outputs.marks]
lsl = "steptrack-test"
source_id = "{uid}"
wait_s = {wait}

[[rules]]
name = "zone"
point = "fly0:head"
inside = {{ rect = [640, 250, 720, 480] }}
fire = "hold"
outputs = ["arduino", "bus", "marks"]
payload = "Z\\n"

[[rules]]
name = "wing"
point = "fly1:wingL"
inside = {{ polygon = [[0, 0], [784, 0], [784, 800], [0, 800]] }}
fire = "hold"
min_interval_frames = 3
outputs = ["arduino", "bus"]
payload = [87, 10]

[[rules]]
name = "apart"
distance = ["fly0:head", "fly1:head"]
above = 600
exit = 590
enter_frames = 2
exit_frames = 2
outputs = ["arduino", "bus", "marks"]
payload = "A\\n"
"""


@pytest.fixture(scope="module")
def triggered(tmp_path_factory):
    """The live run with its rules and every output's receiver, and the offline CSV."""
    tmp = tmp_path_factory.mktemp("triggers")
    master, slave = os.openpty()  # the test keeps the slave open: nothing is lost at close
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"st")
    port = free_port()  # the run binds it; the SUB connects now (ZeroMQ retries until then)
    sub.connect(f"tcp://127.0.0.1:{port}")
    uid = f"steptrack-test-{os.getpid()}"
    rules = tmp / "rules.toml"
    rules.write_text(RULES.format(tty=os.ttyname(slave), port=port, uid=uid, wait=WAIT_S))
    out = tmp / "run"
    opts = LiveOptions(
        source=str(CLIP), out_dir=out, boxes=tuple(load_boxes_file(BOXES)), quiet=True,
        capture=CaptureConfig(drop="none", max_frames=FRAMES), triggers=rules,
        settings={"pcutoff": PCUTOFF},
    )  # fmt: skip
    done: dict = {}

    def live():
        try:
            done["summary"] = run_live(opts)
        except BaseException as e:  # noqa: BLE001 - re-raised in the test thread
            done["error"] = e

    th = threading.Thread(target=live, daemon=True)
    th.start()
    found = pylsl.resolve_byprop("source_id", uid, timeout=WAIT_S)
    assert found, "the run's LSL outlet was found"
    inlet = pylsl.StreamInlet(found[0])
    inlet.open_stream(timeout=WAIT_S)
    th.join(600)
    assert not th.is_alive()
    if "error" in done:
        raise done["error"]
    offline = tmp / "offline.tracks.csv"
    code = cli_main([
        "track", str(CLIP), "--boxes", str(BOXES), "--out", str(offline), "--max-frames",
        str(FRAMES), "--pcutoff", str(PCUTOFF), "--quiet",
    ])  # fmt: skip
    assert code == 0
    yield {"out": out, "rules": rules, "offline": offline, "master": master, "sub": sub,
           "inlet": inlet}  # fmt: skip
    sub.close()
    ctx.term()
    os.close(master)
    os.close(slave)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (the kernel's choice)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fired_rows(out: Path) -> dict[int, list[str]]:
    rows = read_rows(sorted(out.glob("*.tracks.csv")))
    fired = {}
    for r in rows[::2]:
        assert r["dropped"] == "0"
        if r["trigger"]:
            fired[int(r["frame"])] = r["trigger"].split(SEPARATOR)
    return fired


def test_rules_fire_on_the_frames_where_they_hold_offline(triggered):
    fired = _fired_rows(triggered["out"])
    frames = sorted({int(r["frame"]) for r in read_rows(sorted(triggered["out"].glob("*.csv")))})
    assert frames == list(range(FRAMES))
    truth = evaluate_tracks(load_rules(triggered["rules"]), read_tracks(triggered["offline"]),
                            PCUTOFF)  # fmt: skip
    assert fired == truth
    by_rule = {n: [f for f, ns in fired.items() if n in ns] for n in ("zone", "wing", "apart")}
    # the clip as an independent check: fly0's head crosses the zone, the flies drift apart
    t = read_tracks(triggered["offline"])
    head = t.keypoints[:, 0, 0, :2]
    inside = (
        ~t.lost[:, 0]
        & (head[:, 0] >= 640)
        & (head[:, 0] <= 720)
        & (head[:, 1] >= 250)
        & (head[:, 1] <= 480)
    )
    assert by_rule["zone"] == [int(f) for f in t.frames[inside]] and 5 < inside.sum() < FRAMES
    wing_ok = t.keypoints[:, 1, 3, 2] >= PCUTOFF  # under the cutoff: never fires
    assert 0 < (~wing_ok).sum() and set(by_rule["wing"]) <= {int(f) for f in t.frames[wing_ok]}
    assert all(b - a >= 3 for a, b in zip(by_rule["wing"], by_rule["wing"][1:]))
    assert 1 <= len(by_rule["apart"]) < 10


def test_each_output_got_exactly_those_firings(triggered):
    fired = _fired_rows(triggered["out"])
    order = [(f, n) for f in sorted(fired) for n in fired[f]]
    payload = {"zone": b"Z\n", "wing": b"W\n", "apart": b"A\n"}
    want = b"".join(payload[n] for _, n in order)
    got = b""
    while len(got) < len(want):
        got += os.read(triggered["master"], 4096)
    assert got == want
    sub = triggered["sub"]
    msgs = []
    while len(msgs) < len(order):
        assert sub.poll(60_000), f"{len(msgs)} of {len(order)} ZeroMQ messages"
        topic, body = sub.recv_multipart()
        assert topic == b"st"
        msgs.append(json.loads(body))
    assert [(m["frame"], m["rule"]) for m in msgs] == order
    assert not sub.poll(200)  # nothing more
    rows = {int(r["frame"]): r for r in read_rows(sorted(triggered["out"].glob("*.csv")))[::2]}
    marks = [(f, n) for f, n in order if n != "wing"]
    samples = []
    while len(samples) < len(marks):
        s, ts = triggered["inlet"].pull_sample(timeout=60.0)
        assert s is not None, f"{len(samples)} of {len(marks)} LSL samples"
        samples.append((s[0], ts))
    assert [s for s, _ in samples] == [payload[n].decode() for _, n in marks]
    # stamped with the capture time (LSL's clock and the capture's are both monotonic)
    capture = np.array([float(rows[f]["capture_s"]) for f, _ in marks])
    np.testing.assert_allclose([ts for _, ts in samples], capture, atol=0.05)
    assert triggered["inlet"].pull_sample(timeout=0.2)[0] is None


def test_live_json_counts_each_rule_and_output(triggered):
    fired = _fired_rows(triggered["out"])
    n = {k: sum(k in v for v in fired.values()) for k in ("zone", "wing", "apart")}
    record = json.loads((triggered["out"] / "live.json").read_text())
    c = record["runs"][-1]["triggers"]
    assert {k: v["fired"] for k, v in c["rules"].items()} == n
    assert c["rules"]["wing"]["suppressed"] > 0  # min_interval_frames held some back
    o = c["outputs"]
    assert o["arduino"]["sent"] == sum(n.values()) and o["arduino"]["errors"] == 0
    assert o["bus"]["sent"] == sum(n.values())
    assert o["marks"]["sent"] == n["zone"] + n["apart"]
    assert 0 < o["arduino"]["sent_p50_ms"] <= o["arduino"]["sent_p95_ms"]


def test_steptrack_live_refuses_bad_rules_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[rules]]\nname = "z"\npoint = "fly0:head"\ninside = { rect = [1, 2, 3] }\n')
    code = cli_main(["live", str(CLIP), "--boxes", str(BOXES), "--out", str(tmp_path / "o"),
                     "--triggers", str(bad)])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "rules[0].inside.rect" in err and not (tmp_path / "o").exists()


def test_a_keypoint_the_model_lacks_is_refused_before_the_run(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[rules]]\nname = "z"\npoint = "fly0:nose"\ninside = { rect = [1, 2, 3, 4] }\n')
    opts = LiveOptions(source=str(CLIP), out_dir=tmp_path / "o", quiet=True, triggers=bad,
                       boxes=tuple(load_boxes_file(BOXES)),
                       capture=CaptureConfig(max_frames=3))  # fmt: skip
    with pytest.raises(steptrack.ConfigError, match=r"rules\[0\]\.point: no keypoint 'nose'"):
        run_live(opts)
    assert not (tmp_path / "o").exists()


def test_the_command_line_options_reach_the_run(tmp_path, capsys):
    from steptrack.cli import build_parser
    from steptrack.cli.live import options_from

    rules = tmp_path / "rules.toml"
    rules.write_text('[[rules]]\nname = "z"\npoint = "head"\ninside = { rect = [0, 0, 9, 9] }\n')
    parser = build_parser(["live"])
    base = ["live", str(CLIP), "--boxes", str(BOXES), "--out", str(tmp_path / "o")]
    o = options_from(parser.parse_args([*base, "--triggers", str(rules), "--predict", "auto"]))
    assert o.triggers == rules and o.predict.horizon_ms is None and o.predict.model == "kalman"
    o = options_from(parser.parse_args([*base, "--publish", "udp://127.0.0.1:9", "--predict-ms",
                                        "30", "--predict-model", "velocity"]))  # fmt: skip
    assert (o.predict.horizon_ms, o.predict.model, o.triggers) == (30.0, "velocity", None)
    code = cli_main([*base, "--predict-ms", "30"])  # nothing would see the prediction
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--triggers, --publish" in err
    with pytest.raises(SystemExit):  # one or the other
        parser.parse_args([*base, "--predict-ms", "30", "--predict", "auto"])
