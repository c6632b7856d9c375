"""Trigger rules: the TOML checked key by key (one-line errors naming the key), and the
engine on hand-made poses (hysteresis, minimum intervals, lost targets and keypoints under
pcutoff never firing), and the serial output over a real pseudo-terminal pair."""

from __future__ import annotations

import builtins
import os

import numpy as np
import pytest
from steptrack.errors import ConfigError, InputError, MissingDependencyError
from steptrack.live.outputs import Firing, SerialOutput, check_outputs
from steptrack.live.rules import Region, parse_rules
from steptrack.live.triggers import Pose, Trigger, pose_of
from steptrack.results import FrameResult, TargetResult

NAMES = ("head", "tail")


def rules(body: str, outputs: str = ""):
    return parse_rules(outputs + body, "r.toml")


def pose(head0=(np.nan, np.nan), head1=(np.nan, np.nan), lost=(False, False)) -> Pose:
    """Two targets a, b: their heads (tails missing); a lost target has nothing."""
    kps = np.full((2, 2, 2), np.nan)
    kps[0, 0], kps[1, 0] = head0, head1
    boxes = np.array([[0, 0, 10, 10], [20, 20, 40, 40]], float)
    for j, gone in enumerate(lost):
        if gone:
            kps[j], boxes[j] = np.nan, np.nan
    return Pose(("a", "b"), boxes, kps, NAMES)


ZONE = '[[rules]]\nname = "z"\npoint = "a:head"\ninside = { rect = [0, 0, 10, 10] }\n'


@pytest.mark.parametrize(
    "text, key",
    [
        ("[[rules]]\nname = 'z'\npoint = 'a:head'\ninside = { rect = [0, 0, 1] }\n",
         "rules[0].inside.rect"),
        ("[[rules]]\nname = 'z'\npoint = 'a:head'\ninside = { rect = [5, 0, 1, 9] }\n",
         "rules[0].inside.rect"),
        ("[[rules]]\nname = 'z'\npoint = 'a:head'\ninside = { polygon = [[0, 0], [1, 1]] }\n",
         "rules[0].inside.polygon"),
        (ZONE + "colour = 'red'\n", "rules[0].colour: unknown key"),
        (ZONE + "fire = 'always'\n", "rules[0].fire"),
        (ZONE + "enter_frames = 0\n", "rules[0].enter_frames"),
        (ZONE + "min_interval_s = -1\n", "rules[0].min_interval_s"),
        (ZONE + "outputs = ['laser']\n", "rules[0].outputs: no [outputs.laser]"),
        (ZONE + "payload = [300]\n", "rules[0].payload"),
        (ZONE + ZONE, "rules[1].name: 'z' is used twice"),
        ("[[rules]]\nname = 'd'\ndistance = ['a:head', 'b:head']\n", "rules[0].below / above"),
        ("[[rules]]\nname = 'd'\ndistance = ['a:head', 'b:head']\nbelow = 5\nexit = 4\n",
         "rules[0].exit"),
        ("[[rules]]\nname = 'd'\ndistance = ['a:head', 'head']\nbelow = 5\n",
         "rules[0].distance"),
        ("[[rules]]\nname = 'z z'\npoint = 'a:head'\ninside = { rect = [0, 0, 1, 1] }\n",
         "rules[0].name"),
        ("[outputs.x]\nserial = '/dev/null'\nzmq = 'tcp://a:1'\n" + ZONE, "outputs.x: give exactly"),
        ("[outputs.x]\nserial = '/dev/null'\nbaud = 'fast'\n" + ZONE, "outputs.x.baud"),
        ("[outputs.x]\nzmq = 'http://a:1'\n" + ZONE, "outputs.x.zmq"),
        ("[outputs.x]\nzmq = 'tcp://a:1'\nconnect = true\nwait_s = 5\n" + ZONE,
         "outputs.x.wait_s"),
        ("[outputs.x]\nlsl = 's'\ntopic = 't'\n" + ZONE, "outputs.x.topic: unknown key"),
        ("", "rules: no [[rules]]"),
        ("[[rules]\n", "not valid TOML"),
        ("colour = 1\n" + ZONE, "colour: unknown key"),
    ],
)  # fmt: skip
def test_bad_rules_are_one_line_errors_naming_the_key(text, key):
    with pytest.raises(ConfigError) as e:
        parse_rules(text, "r.toml")
    msg = str(e.value)
    assert msg.startswith("r.toml: ") and key in msg and "\n" not in msg


def test_names_are_checked_against_the_model_and_the_run():
    r = rules(ZONE)
    r.check_names(NAMES, ["a", "b"])
    with pytest.raises(ConfigError, match=r"rules\[0\]\.point: no target 'a'"):
        r.check_names(NAMES, ["fly0"])
    with pytest.raises(ConfigError, match="no keypoint 'head'"):
        r.check_names(("nose",), ["a"])


def test_a_region_rule_holds_on_its_frames_and_never_on_a_lost_or_missing_point():
    trig = Trigger(rules(ZONE.replace('"z"\n', '"z"\nfire = "hold"\n')))
    poses = [pose((5, 5)), pose((15, 5)), pose((5, 5), lost=(True, False)), pose(),
             pose((10, 10)), pose((5, 5))]  # fmt: skip
    fired = [bool(trig.step(i, i / 25, p)) for i, p in enumerate(poses)]
    assert fired == [True, False, False, False, True, True]


def test_hysteresis_in_frames_and_in_pixels():
    text = ZONE + "margin = 3\nenter_frames = 2\nexit_frames = 2\n"
    trig = Trigger(rules(text))
    xs = [5, 5, 5, 12, 5, 14, 14, 5, 5]  # 12 is within the margin, 14 is not
    got = [bool(trig.step(i, 0.0, pose((x, 5)))) for i, x in enumerate(xs)]
    # enters on the 2nd frame in; 12 keeps it in; two frames at 14 take it out; 2 in again
    assert got == [False, True, False, False, False, False, False, False, True]


def test_the_minimum_interval_in_frames_and_seconds():
    hold = ZONE.replace('"z"\n', '"z"\nfire = "hold"\n')
    trig = Trigger(rules(hold + "min_interval_frames = 3\n"))
    assert [i for i in range(8) if trig.step(i, 0.0, pose((5, 5)))] == [0, 3, 6]
    assert trig.counters() == {"z": {"fired": 3, "suppressed": 5}}
    trig = Trigger(rules(hold + "min_interval_s = 0.1\n"))
    assert [i for i in range(8) if trig.step(i, i * 0.04, pose((5, 5)))] == [0, 3, 6]


def test_distance_rules_between_two_targets_and_any_two():
    text = ("[[rules]]\nname = 'd'\ndistance = ['a:head', 'b:head']\nbelow = 10\nexit = 12\n"
            "fire = 'hold'\n")  # fmt: skip
    trig = Trigger(rules(text))
    ds = [20, 9, 11, 13, 11]  # in below 10, stays in below 12, out at 13, 11 is not below 10
    assert [bool(trig.step(i, 0.0, pose((0, 0), (d, 0)))) for i, d in enumerate(ds)] == [
        False, True, True, False, False]  # fmt: skip
    anyone = Trigger(rules(text.replace("'a:head', 'b:head'", "'head', 'head'")))
    (f,) = anyone.step(0, 0.0, pose((0, 0), (0, 6)))
    assert set(f.targets) == {"a", "b"}
    assert not anyone.step(1, 0.0, pose((0, 0), (0, 6), lost=(False, True)))
    far = "[[rules]]\nname = 'far'\ndistance = ['a:box', 'b:box']\nabove = {}\n"
    # box centres (5, 5) and (30, 30): hypot(25, 25) = 35.36 px apart
    assert Trigger(rules(far.format(30))).step(0, 0.0, pose())
    assert not Trigger(rules(far.format(40))).step(0, 0.0, pose())


def test_polygon_inside_and_within_margin():
    tri = Region(polygon=((0, 0), (10, 0), (0, 10)))
    assert tri.contains(2, 2) and not tri.contains(6, 6)
    assert tri.contains(6, 6, margin=1.5)  # 1.41 px from the edge x + y = 10
    assert not tri.contains(-3, 5, margin=2.5)


def test_pose_of_masks_keypoints_under_pcutoff_and_lost_targets():
    def target(tid, score, lost=False):
        kp = np.array([[1.0, 2.0, score], [3.0, 4.0, 0.95]])
        return TargetResult(tid, np.array([0, 0, 4, 4.0]), 0.9, kp, False, lost)

    res = FrameResult(7, (target("a", 0.5), target("b", 0.99, lost=True)))
    p = pose_of(res, ["a", "b"], NAMES, 0.6)
    assert p.point(0, "head") is None and p.point(0, "tail") == (3.0, 4.0)
    assert p.point(0, "box") == (2.0, 2.0)
    assert p.point(1, "head") is None and p.point(1, "box") is None
    assert pose_of(None, ["a"], NAMES, 0.6).point(0, "box") is None


def test_serial_output_writes_the_payload_to_a_real_pty():
    master, slave = os.openpty()
    try:
        from steptrack.live.rules import OutputSpec

        out = SerialOutput(OutputSpec("ard", "serial", os.ttyname(slave), {"baud": 9600}))
        out.send(Firing("z", 3, 0.0, 0.0, ("a",), b"\x01L1\n"))
        out.send(Firing("z", 4, 0.0, 0.0, ("a",), b"\xff"))
        got = b""
        while len(got) < 5:
            got += os.read(master, 16)
        assert got == b"\x01L1\n\xff"  # raw: no newline translation
        out.close()
    finally:
        os.close(master)
        os.close(slave)


def test_a_missing_port_or_extra_is_one_line(monkeypatch):
    r = rules(ZONE, "[outputs.ard]\nserial = '/dev/steptrack-no-such-port'\n")
    from steptrack.live.outputs import open_outputs

    with pytest.raises(InputError, match="cannot open serial port /dev/steptrack-no-such-port"):
        open_outputs(r)
    real = builtins.__import__

    def no_serial(name, *a, **k):
        if name == "serial":
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_serial)
    with pytest.raises(MissingDependencyError, match=r"pip install 'steptrack\[serial\]'"):
        check_outputs(r)
