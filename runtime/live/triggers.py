"""Triggers out: the rules of :mod:`steptrack.live.rules` evaluated frame by frame, firing outputs.

:class:`Trigger` is the engine, the same live and offline: it sees one :class:`Pose` per
frame (boxes, keypoints with those under the model's ``pcutoff`` masked, lost flags) and
says which rules fired. A rule's condition holds only on points that are there: a lost
target, a missing keypoint or one scoring under ``pcutoff`` (or a dropped frame) never
holds, so never fires. Entering takes ``enter_frames`` holding frames in a row, leaving
``exit_frames`` failing ones (and, with ``margin`` / ``exit``, the wider threshold); a
firing closer than ``min_interval_frames`` / ``min_interval_s`` to the last one is
suppressed (counted). ``fire = "enter"`` fires on entering, ``"hold"`` on every frame the
rule is in and holds.

:class:`TriggerSink` is the live sink (``--triggers``): it sends each firing to the rule's
outputs, notes the names on the frame clock (the ``trigger`` column of the rows) and keeps
the counters ``live.json`` records. :func:`evaluate_tracks` runs the same rules over a
finished tracks CSV.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import permutations
from typing import Any

import numpy as np

from ..io.tracks_read import Tracks
from ..results import FrameResult
from .outputs import Firing, Output, open_outputs
from .rules import BOX, Point, Rule, Rules, load_rules
from .timing import FrameClock

log = logging.getLogger(__name__)

SEPARATOR = ";"  # between the names of the rules that fired on one frame (the trigger column)


@dataclass(frozen=True)
class Pose:
    """One frame as the rules see it: T targets, K keypoints; NaN where a point is not there."""

    ids: tuple[str, ...]
    boxes: np.ndarray  # (T, 4) x1, y1, x2, y2
    keypoints: np.ndarray  # (T, K, 2) x, y: NaN when missing, under pcutoff, or the target lost
    names: tuple[str, ...]  # the K keypoint names

    def point(self, target: int, keypoint: str) -> tuple[float, float] | None:
        """The point (x, y) of one target, None when it is not there."""
        if keypoint == BOX:
            b = self.boxes[target]
            x, y = (b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0
        else:
            x, y = self.keypoints[target, self.names.index(keypoint)]
        return (float(x), float(y)) if math.isfinite(x) and math.isfinite(y) else None

    def targets_of(self, p: Point) -> list[int]:
        """The target indices a point names (all of them when it names none)."""
        if p.target is None:
            return list(range(len(self.ids)))
        return [self.ids.index(p.target)] if p.target in self.ids else []


def pose_of(
    result: FrameResult | None, ids: Sequence[str], names: Sequence[str], pcutoff: float | None
) -> Pose:
    """The pose of a tracker result (None: a dropped or undecodable frame, nothing there)."""
    t_n, k_n = len(ids), len(names)
    boxes, kps = np.full((t_n, 4), np.nan), np.full((t_n, k_n, 2), np.nan)
    by_id = {} if result is None else {t.target_id: t for t in result.targets}
    for j, tid in enumerate(ids):
        t = by_id.get(tid)
        if t is None or t.lost:
            continue
        boxes[j] = np.asarray(t.box_xyxy, float).reshape(4)
        kp = np.asarray(t.keypoints, float).reshape(k_n, 3)
        keep = kp[:, 2] >= pcutoff if pcutoff is not None else np.isfinite(kp[:, 2])
        kps[j, keep] = kp[keep, :2]
    return Pose(tuple(ids), boxes, kps, tuple(names))


def poses_of_tracks(tracks: Tracks, pcutoff: float | None) -> list[Pose]:
    """The pose of every frame of a tracks CSV (as :func:`pose_of` of the live results)."""
    names = tuple(tracks.keypoint_names)
    out = []
    for f in range(len(tracks.frames)):
        boxes = tracks.boxes[f].copy()
        kp = tracks.keypoints[f]
        kps = kp[:, :, :2].copy()
        with np.errstate(invalid="ignore"):
            drop = ~(kp[:, :, 2] >= pcutoff) if pcutoff is not None else ~np.isfinite(kp[:, :, 2])
        kps[drop] = np.nan
        lost = tracks.lost[f] | tracks.decode_failed[f]
        boxes[lost], kps[lost] = np.nan, np.nan
        out.append(Pose(tuple(tracks.target_ids), boxes, kps, names))
    return out


def _holds(rule: Rule, pose: Pose, active: bool) -> list[str]:
    """The targets for which the rule's condition holds on this pose ([]: it does not)."""
    if rule.region is not None and rule.point is not None:
        margin = rule.margin if active else 0.0
        held = []
        for j in pose.targets_of(rule.point):
            q = pose.point(j, rule.point.keypoint)
            if q is not None and rule.region.contains(q[0], q[1], margin):
                held.append(pose.ids[j])
        return held
    assert rule.pair is not None
    a, b = rule.pair
    pairs = [(i, j) for i, j in permutations(range(len(pose.ids)), 2)] if a.target is None else [
        (i, j) for i in pose.targets_of(a) for j in pose.targets_of(b)
    ]  # fmt: skip
    for i, j in pairs:
        p, q = pose.point(i, a.keypoint), pose.point(j, b.keypoint)
        if p is None or q is None:
            continue
        d = math.hypot(p[0] - q[0], p[1] - q[1])
        if rule.below is not None:
            limit = rule.exit if active and rule.exit is not None else rule.below
            if d < limit:
                return [pose.ids[i], pose.ids[j]]
        else:
            assert rule.above is not None
            limit = rule.exit if active and rule.exit is not None else rule.above
            if d > limit:
                return [pose.ids[i], pose.ids[j]]
    return []


@dataclass
class _State:
    active: bool = False
    run: int = 0  # holding frames in a row (out), failing frames in a row (in)
    last_frame: int | None = None  # the last firing's frame and time
    last_t: float = -math.inf
    fired: int = 0
    suppressed: int = 0


@dataclass(frozen=True)
class Fired:
    """A rule that fired on a frame, and the targets it held for."""

    rule: Rule
    targets: tuple[str, ...]


class Trigger:
    """The rules' states, stepped one frame at a time (module doc)."""

    def __init__(self, rules: Rules) -> None:
        self.rules = rules.rules
        self.states = [_State() for _ in self.rules]

    def step(self, frame: int, t: float, pose: Pose) -> list[Fired]:
        """Step every rule on frame ``frame`` (captured at ``t`` s); the rules that fired."""
        fired = []
        for rule, st in zip(self.rules, self.states):
            held = _holds(rule, pose, st.active)
            entered = False
            if not st.active:
                st.run = st.run + 1 if held else 0
                if st.run >= rule.enter_frames:
                    st.active, st.run, entered = True, 0, True
            else:
                st.run = 0 if held else st.run + 1
                if st.run >= rule.exit_frames:
                    st.active, st.run = False, 0
            if not (entered if rule.fire == "enter" else st.active and held):
                continue
            if st.last_frame is not None and (
                frame - st.last_frame < rule.min_interval_frames
                or t - st.last_t < rule.min_interval_s
            ):
                st.suppressed += 1
                continue
            st.last_frame, st.last_t = frame, t
            st.fired += 1
            fired.append(Fired(rule, tuple(held)))
        return fired

    def counters(self) -> dict[str, dict[str, int]]:
        """Per rule: fired, suppressed (closer than its minimum interval)."""
        return {r.name: {"fired": s.fired, "suppressed": s.suppressed}
                for r, s in zip(self.rules, self.states)}  # fmt: skip


def evaluate_tracks(
    rules: Rules,
    tracks: Tracks,
    pcutoff: float | None,
    times: Sequence[float] | None = None,
    fps: float | None = None,
) -> dict[int, list[str]]:
    """{frame: names of the rules that fired} over a finished tracks CSV (frames with none
    left out). ``times`` (s, one per frame) or ``fps`` time the frames for ``min_interval_s``.

    Raises:
        ValueError: a rule has ``min_interval_s`` and neither ``times`` nor ``fps`` is given.
    """
    if times is None:
        if fps is None and any(r.min_interval_s > 0 for r in rules.rules):
            raise ValueError("min_interval_s needs the frames' times (times or fps)")
        times = [float(f) / fps if fps else math.nan for f in tracks.frames]
    trig = Trigger(rules)
    out: dict[int, list[str]] = {}
    for f, t, pose in zip(tracks.frames, times, poses_of_tracks(tracks, pcutoff)):
        got = trig.step(int(f), float(t), pose)
        if got:
            out[int(f)] = [g.rule.name for g in got]
    return out


@dataclass
class _OutputCounters:
    sent: int = 0
    errors: int = 0
    sent_ms: deque[float] = field(default_factory=lambda: deque(maxlen=5000))  # capture -> sent

    def summary(self) -> dict[str, Any]:
        ms = list(self.sent_ms)
        out: dict[str, Any] = {"sent": self.sent, "errors": self.errors}
        for q in (50, 95):
            out[f"sent_p{q}_ms"] = round(float(np.percentile(ms, q)), 2) if ms else None
        return out


@dataclass
class TriggerSink:
    """``--triggers``: the rules stepped on every frame of a live run, firings sent (module doc).

    Args:
        rules: the checked rules file.
        outputs: the opened outputs by name.
        clock: the run's frame clock (its stamp times the frame; the fired names go on it).
        ids, names, pcutoff: the run's targets, the model's keypoints and score cutoff.
    """

    rules: Rules
    outputs: dict[str, Output]
    clock: FrameClock
    ids: Sequence[str]
    names: Sequence[str]
    pcutoff: float | None
    trigger: Trigger = field(init=False)
    counts: dict[str, _OutputCounters] = field(init=False)
    closed: bool = field(init=False, default=False)

    def __post_init__(self) -> None:
        self.trigger = Trigger(self.rules)
        self.counts = {n: _OutputCounters() for n in self.outputs}

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        """Step the rules on the frame's pose; send each firing; note the names on the clock."""
        st = self.clock.stamp
        pose = pose_of(result, self.ids, self.names, self.pcutoff)
        fired = self.trigger.step(frame_index, st.mono, pose)
        if not fired:
            return
        self.clock.trigger = SEPARATOR.join(f.rule.name for f in fired)
        for f in fired:
            age = self.clock.clock.monotonic() - st.mono
            firing = Firing(f.rule.name, frame_index, st.utc, st.mono, f.targets, f.rule.payload,
                            age)  # fmt: skip
            for name in f.rule.outputs:
                self._send(name, firing)

    def _send(self, name: str, firing: Firing) -> None:
        c = self.counts[name]
        try:
            self.outputs[name].send(firing)
        except Exception as e:  # noqa: BLE001 - a device failing must not end the run: counted
            c.errors += 1
            if c.errors == 1:
                log.warning("--triggers output %s: frame %d not sent (%s); further failures "
                            "are counted in live.json", name, firing.frame, e)  # fmt: skip
            return
        c.sent += 1
        c.sent_ms.append((self.clock.clock.monotonic() - firing.capture_mono) * 1000.0)

    def status(self) -> dict[str, Any]:
        """The counters ``live.json`` records: per rule fired / suppressed, per output
        sent / errors and the capture -> sent p50 / p95 (ms)."""
        return {
            "rules": self.trigger.counters(),
            "outputs": {n: c.summary() for n, c in self.counts.items()},
        }

    def close(self) -> None:
        """Close every output (once)."""
        if self.closed:
            return
        self.closed = True
        for name, out in self.outputs.items():
            try:
                out.close()
            except Exception as e:  # noqa: BLE001 - the rest are closed; said once
                log.warning("--triggers output %s: close failed (%s)", name, e)
        if any(c.errors for c in self.counts.values()):
            log.warning("--triggers: %s", json.dumps(self.status()["outputs"]))

    def abort(self) -> None:
        self.close()


def make_trigger_sink(
    path: str | os.PathLike[str],
    clock: FrameClock,
    ids: Sequence[str],
    names: Sequence[str],
    pcutoff: float | None,
) -> TriggerSink:
    """The ``--triggers`` sink of a run: the rules read and checked against the model's
    keypoints and the run's targets (``ids``; empty: not known yet), the outputs opened.

    Raises:
        ConfigError / InputError / MissingDependencyError: one line each.
    """
    rules = load_rules(path)
    rules.check_names(names, list(ids) or None)
    return TriggerSink(rules, open_outputs(rules), clock, list(ids), list(names), pcutoff)
