"""Trigger rules read from a small TOML file (``--triggers rules.toml``): parsed and checked.

Two tables: ``[outputs.NAME]`` (exactly one of ``serial``, ``zmq``, ``lsl``; see
:mod:`steptrack.live.outputs`) and ``[[rules]]``, each a condition on the pose::

    [[rules]]
    name = "zone"               # letters, digits, _ . - (the trigger column lists it)
    point = "fly0:head"         # TARGET:KEYPOINT, KEYPOINT (any target), fly0:box, box
    inside = { rect = [100, 100, 300, 260] }   # or { polygon = [[x, y], ...] }
    margin = 5                  # px: once in, it holds until this far outside
    fire = "enter"              # "enter": once on entering; "hold": every frame it holds
    enter_frames = 2            # holds this many frames in a row to enter (1)
    exit_frames = 3             # fails this many frames in a row to leave (1)
    min_interval_s = 0.5        # and/or min_interval_frames: no firing closer than this
    outputs = ["arduino"]
    payload = "L1\\n"            # text (UTF-8) or an array of byte values

    [[rules]]
    name = "close"
    distance = ["fly0:head", "fly1:head"]   # KEYPOINT twice: any two targets
    below = 20                  # or above = ...; exit = 25: the threshold to leave by

Every error is one line naming the file and the key (``rules[1].inside.rect: ...``).
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError

NAME = re.compile(r"[A-Za-z0-9_.\-]+")
BOX = "box"  # the point name of the box centre
FIRE_MODES = ("enter", "hold")
OUTPUT_KINDS = ("serial", "zmq", "lsl")
OUTPUT_KEYS: dict[str, frozenset[str]] = {
    "serial": frozenset({"serial", "baud", "write_timeout_s"}),
    "zmq": frozenset({"zmq", "connect", "topic", "wait_s"}),
    "lsl": frozenset({"lsl", "stream_type", "source_id", "wait_s"}),
}
RULE_KEYS = frozenset({"name", "point", "inside", "margin", "distance", "below", "above", "exit",
                       "fire", "enter_frames", "exit_frames", "min_interval_s",
                       "min_interval_frames", "outputs", "payload"})  # fmt: skip


@dataclass(frozen=True)
class Point:
    """A keypoint (or the box centre) of one target, or of any target (``target`` None)."""

    target: str | None
    keypoint: str  # a keypoint name, or BOX

    def __str__(self) -> str:
        return self.keypoint if self.target is None else f"{self.target}:{self.keypoint}"


@dataclass(frozen=True)
class Region:
    """A rectangle (x1, y1, x2, y2) or a polygon, in image pixels."""

    rect: tuple[float, float, float, float] | None = None
    polygon: tuple[tuple[float, float], ...] = ()

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether (x, y) lies inside, or within ``margin`` px of it."""
        if self.rect is not None:
            x1, y1, x2, y2 = self.rect
            return x1 - margin <= x <= x2 + margin and y1 - margin <= y <= y2 + margin
        if _in_polygon(self.polygon, x, y):
            return True
        return margin > 0 and _edge_distance(self.polygon, x, y) <= margin


def _in_polygon(poly: Sequence[tuple[float, float]], x: float, y: float) -> bool:
    """Even-odd ray casting."""
    inside = False
    n = len(poly)
    for i in range(n):
        (xa, ya), (xb, yb) = poly[i], poly[(i + 1) % n]
        if (ya > y) != (yb > y) and x < xa + (y - ya) * (xb - xa) / (yb - ya):
            inside = not inside
    return inside


def _edge_distance(poly: Sequence[tuple[float, float]], x: float, y: float) -> float:
    """Distance from (x, y) to the polygon's outline."""
    p = np.array([x, y])
    best = math.inf
    for i in range(len(poly)):
        a, b = np.array(poly[i]), np.array(poly[(i + 1) % len(poly)])
        ab = b - a
        t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p - (a + t * ab))))
    return best


@dataclass(frozen=True)
class Rule:
    """One rule (module doc); exactly one of ``region`` or ``pair`` is set."""

    name: str
    point: Point | None = None
    region: Region | None = None
    margin: float = 0.0
    pair: tuple[Point, Point] | None = None
    below: float | None = None
    above: float | None = None
    exit: float | None = None  # the distance threshold to leave by (default: the entry's)
    fire: str = "enter"
    enter_frames: int = 1
    exit_frames: int = 1
    min_interval_s: float = 0.0
    min_interval_frames: int = 0
    outputs: tuple[str, ...] = ()
    payload: bytes = b""

    def points(self) -> tuple[Point, ...]:
        """The points the rule reads."""
        return (self.point,) if self.point is not None else self.pair or ()


@dataclass(frozen=True)
class OutputSpec:
    """One ``[outputs.NAME]`` table: its kind (serial, zmq, lsl), address and settings."""

    name: str
    kind: str
    address: str
    settings: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Rules:
    """A checked rules file."""

    rules: tuple[Rule, ...]
    outputs: tuple[OutputSpec, ...]
    source: str = "rules"

    def check_names(self, keypoints: Sequence[str], ids: Sequence[str] | None) -> None:
        """Every point names a keypoint of the model (and, when ``ids`` is known, a target).

        Raises:
            ConfigError: naming the rule's key and what is known.
        """
        for i, r in enumerate(self.rules):
            key = f"{self.source}: rules[{i}].{'point' if r.point else 'distance'}"
            for p in r.points():
                if p.keypoint != BOX and p.keypoint not in keypoints:
                    raise ConfigError(f"{key}: no keypoint {p.keypoint!r} in the model (it "
                                      f"has {', '.join(keypoints)}; or 'box')")  # fmt: skip
                if ids is not None and p.target is not None and p.target not in ids:
                    raise ConfigError(f"{key}: no target {p.target!r} in this run (targets "
                                      f"{', '.join(ids)})")  # fmt: skip


def load_rules(path: str | os.PathLike[str]) -> Rules:
    """Read and check a rules TOML file.

    Raises:
        ConfigError: a missing or unreadable file, bad TOML, or a bad key (one line).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"--triggers {p}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"--triggers {p}: cannot read ({getattr(e, 'strerror', e)})") from None
    return parse_rules(text, str(p))


def parse_rules(text: str, source: str = "rules") -> Rules:
    """:func:`load_rules` of TOML text (``source`` names it in errors)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML ({e})") from None
    _no_unknown(doc, {"rules", "outputs"}, source, "")
    outputs = doc.get("outputs", {})
    if not isinstance(outputs, dict):
        raise ConfigError(f"{source}: outputs: expected tables [outputs.NAME]")
    specs = tuple(_output(name, v, source) for name, v in outputs.items())
    rules_doc = doc.get("rules", [])
    if not isinstance(rules_doc, list) or not all(isinstance(r, dict) for r in rules_doc):
        raise ConfigError(f"{source}: rules: expected [[rules]] tables")
    if not rules_doc:
        raise ConfigError(f"{source}: rules: no [[rules]] table (nothing would ever fire)")
    rules = tuple(_rule(i, r, source, {s.name for s in specs}) for i, r in enumerate(rules_doc))
    seen: set[str] = set()
    for i, r in enumerate(rules):
        if r.name in seen:
            raise ConfigError(f"{source}: rules[{i}].name: {r.name!r} is used twice")
        seen.add(r.name)
    return Rules(rules, specs, source)


def _no_unknown(table: Mapping[str, Any], known: set[str] | frozenset[str], source: str,
                where: str) -> None:  # fmt: skip
    for k in table:
        if k not in known:
            raise ConfigError(f"{source}: {where}{k}: unknown key (expected one of "
                              f"{', '.join(sorted(known))})")  # fmt: skip


def _number(v: Any, key: str, low: float = -math.inf, integer: bool = False) -> float:
    ok = isinstance(v, int) if integer else isinstance(v, int | float)
    if isinstance(v, bool) or not ok or not math.isfinite(v) or v < low:
        what = "an integer" if integer else "a number"
        raise ConfigError(f"{key}: expected {what}{f' >= {low:g}' if low > -math.inf else ''}, "
                          f"got {v!r}")  # fmt: skip
    return v


def _output(name: str, v: Any, source: str) -> OutputSpec:
    key = f"{source}: outputs.{name}"
    if not NAME.fullmatch(name):
        raise ConfigError(f"{key}: names are letters, digits, _ . -")
    if not isinstance(v, dict):
        raise ConfigError(f"{key}: expected a table")
    kinds = [k for k in OUTPUT_KINDS if k in v]
    if len(kinds) != 1:
        raise ConfigError(f"{key}: give exactly one of serial = PORT, zmq = URL, lsl = NAME")
    kind = kinds[0]
    _no_unknown(v, OUTPUT_KEYS[kind], source, f"outputs.{name}.")
    address = v[kind]
    if not isinstance(address, str) or not address:
        raise ConfigError(f"{key}.{kind}: expected a non-empty string")
    settings = {k: x for k, x in v.items() if k != kind}
    for k in ("baud",):
        if k in settings:
            _number(settings[k], f"{key}.{k}", 1, integer=True)
    for k in ("write_timeout_s", "wait_s"):
        if k in settings:
            _number(settings[k], f"{key}.{k}", 0)
    for k in ("topic", "stream_type", "source_id"):
        if k in settings and not isinstance(settings[k], str):
            raise ConfigError(f"{key}.{k}: expected a string")
    if "connect" in settings and not isinstance(settings["connect"], bool):
        raise ConfigError(f"{key}.connect: expected true or false")
    if kind == "zmq" and settings.get("connect") and settings.get("wait_s", 0) > 0:
        raise ConfigError(f"{key}.wait_s: waits for a subscriber of a bound socket only "
                          "(connect = false)")  # fmt: skip
    if kind == "zmq" and not re.fullmatch(r"(tcp|ipc|inproc)://.+", address):
        raise ConfigError(f"{key}.zmq: expected tcp://HOST:PORT (or ipc://PATH), got {address!r}")
    return OutputSpec(name, kind, address, settings)


def _point(v: Any, key: str) -> Point:
    if not isinstance(v, str) or not re.fullmatch(r"([^:\s]+:)?[^:\s]+", v):
        raise ConfigError(f"{key}: expected 'TARGET:KEYPOINT', 'KEYPOINT' or 'box', got {v!r}")
    target, _, kp = v.rpartition(":")
    return Point(target or None, kp)


def _region(v: Any, key: str) -> Region:
    if not isinstance(v, dict) or len(v) != 1 or not {"rect", "polygon"} & set(v):
        raise ConfigError(f"{key}: expected {{ rect = [x1, y1, x2, y2] }} or "
                          "{ polygon = [[x, y], ...] }")  # fmt: skip
    if "rect" in v:
        r = v["rect"]
        if not isinstance(r, list) or len(r) != 4:
            raise ConfigError(f"{key}.rect: expected 4 numbers [x1, y1, x2, y2]")
        x1, y1, x2, y2 = (_number(x, f"{key}.rect") for x in r)
        if not (x2 > x1 and y2 > y1):
            raise ConfigError(f"{key}.rect: expected x2 > x1 and y2 > y1, got {r}")
        return Region(rect=(x1, y1, x2, y2))
    poly = v["polygon"]
    if (
        not isinstance(poly, list)
        or len(poly) < 3
        or not all(isinstance(q, list) and len(q) == 2 for q in poly)
    ):
        raise ConfigError(f"{key}.polygon: expected at least 3 points [[x, y], ...]")
    return Region(polygon=tuple((_number(q[0], f"{key}.polygon"),
                                 _number(q[1], f"{key}.polygon")) for q in poly))  # fmt: skip


def _payload(v: Any, key: str) -> bytes:
    if isinstance(v, str):
        return v.encode("utf-8")
    if isinstance(v, list) and all(
        isinstance(b, int) and not isinstance(b, bool) and 0 <= b <= 255 for b in v
    ):
        return bytes(v)
    raise ConfigError(f"{key}: expected a string or an array of byte values 0-255")


def _rule(i: int, v: dict[str, Any], source: str, outputs: set[str]) -> Rule:
    at = f"rules[{i}]."
    key = f"{source}: {at}"
    _no_unknown(v, RULE_KEYS, source, at)
    name = v.get("name")
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise ConfigError(f"{key}name: expected a name of letters, digits, _ . -")
    kw: dict[str, Any] = {"name": name}
    if ("inside" in v) == ("distance" in v):
        raise ConfigError(f"{key}inside / distance: give exactly one (a region or a distance)")
    if "inside" in v:
        if "point" not in v:
            raise ConfigError(f"{key}point: an inside rule needs the point, e.g. 'fly0:head'")
        for k in ("below", "above", "exit"):
            if k in v:
                raise ConfigError(f"{key}{k}: only for a distance rule")
        kw["point"] = _point(v["point"], f"{key}point")
        kw["region"] = _region(v["inside"], f"{key}inside")
        kw["margin"] = _number(v.get("margin", 0.0), f"{key}margin", 0)
    else:
        for k in ("point", "margin"):
            if k in v:
                raise ConfigError(f"{key}{k}: only for an inside rule")
        d = v["distance"]
        if not isinstance(d, list) or len(d) != 2:
            raise ConfigError(f"{key}distance: expected two points ['fly0:head', 'fly1:head']")
        a, b = (_point(x, f"{key}distance") for x in d)
        if (a.target is None) != (b.target is None) or (a.target is not None and a == b):
            raise ConfigError(f"{key}distance: two targets' points, or two keypoint names "
                              "(any two targets)")  # fmt: skip
        kw["pair"] = (a, b)
        if ("below" in v) == ("above" in v):
            raise ConfigError(f"{key}below / above: give exactly one threshold")
        side = "below" if "below" in v else "above"
        kw[side] = _number(v[side], f"{key}{side}", 0)
        if "exit" in v:
            ex = _number(v["exit"], f"{key}exit", 0)
            if (side == "below" and ex < kw[side]) or (side == "above" and ex > kw[side]):
                raise ConfigError(f"{key}exit: {ex:g} must be {'>=' if side == 'below' else '<='} "
                                  f"{side} ({kw[side]:g}), or the rule never leaves")  # fmt: skip
            kw["exit"] = ex
    fire = v.get("fire", "enter")
    if fire not in FIRE_MODES:
        raise ConfigError(f"{key}fire: expected one of {', '.join(FIRE_MODES)}, got {fire!r}")
    kw["fire"] = fire
    for k in ("enter_frames", "exit_frames"):
        kw[k] = int(_number(v.get(k, 1), f"{key}{k}", 1, integer=True))
    kw["min_interval_frames"] = int(_number(v.get("min_interval_frames", 0),
                                           f"{key}min_interval_frames", 0, integer=True))  # fmt: skip
    kw["min_interval_s"] = float(_number(v.get("min_interval_s", 0.0), f"{key}min_interval_s", 0))
    outs = v.get("outputs", [])
    if not isinstance(outs, list) or not all(isinstance(o, str) for o in outs):
        raise ConfigError(f"{key}outputs: expected an array of output names")
    for o in outs:
        if o not in outputs:
            known = ", ".join(sorted(outputs)) or "none"
            raise ConfigError(f"{key}outputs: no [outputs.{o}] table (outputs: {known})")
    kw["outputs"] = tuple(outs)
    kw["payload"] = _payload(v.get("payload", name + "\n"), f"{key}payload")
    return Rule(**kw)
