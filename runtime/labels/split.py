"""Train/test splits of labelled frames, by source name and frame number (``split.json``).

A split names each labelled frame by its *source name* (the video or image path relative
to the folder that holds all of the labels' sources, with ``/`` separators) and its frame
number, so it survives moving the data and matches the same images in another copy of it::

    {"rule": "dlc_training_fraction", "seed": 0, "fraction": 0.95,
     "train": [{"source": "img0001.png", "frame": 0}, ...],
     "test": [{"source": "img0000.png", "frame": 0}, ...]}

Names match when their trailing path components agree (``m4s1/img0003.png`` matches
``/data/copy/m4s1/img0003.png`` and ``img0003.png``), see :func:`names_match`.

Rules (:func:`make_split`):

* ``dlc_training_fraction`` -- DeepLabCut's own: a seeded shuffle of the labelled images,
  the first ``round(fraction * n)`` train, the rest test (DLC's ``TrainingFraction``);
* ``frame_range`` -- video labels: per video, the first ``fraction`` of the labelled frames
  (in frame order) train, the rest test, so test frames are never neighbours of train ones;
* ``by_image`` -- any other labels: a seeded shuffle of the labelled frames.

At least one frame is kept on each side whenever there are two or more.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from .. import jsonsafe
from ..errors import InputError
from ..files.atomic import write_text

__all__ = [
    "Split",
    "FrameKey",
    "source_names",
    "names_match",
    "make_split",
    "read_split",
    "write_split",
    "SplitIndex",
    "split_json",
]

#: A labelled frame's name in a split: (source name, frame number).
FrameKey = tuple[str, int]

#: Default train fraction for video labels split by frame range (the shipped flies split).
VIDEO_FRACTION = 0.8
#: Default train fraction for image labels without a DLC ``TrainingFraction``.
IMAGE_FRACTION = 0.9


@dataclass(frozen=True)
class Split:
    """Train and test frames by (source name, frame) plus how they were chosen."""

    train: tuple[FrameKey, ...]
    test: tuple[FrameKey, ...]
    rule: str = ""
    seed: int = 0
    fraction: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self, compact: bool = False) -> dict[str, Any]:
        """The ``split.json`` object; ``compact`` writes runs of consecutive frames of one
        source as ``{"source": NAME, "frames": [[start, stop], ...]}`` (for model.json)."""
        d: dict[str, Any] = {"rule": self.rule, "seed": self.seed, "fraction": self.fraction}
        d.update(self.extra)
        d["sizes"] = {"train": len(self.train), "test": len(self.test)}
        for side, keys in (("train", self.train), ("test", self.test)):
            d[side] = (
                _compact(keys) if compact else [{"source": s, "frame": int(f)} for s, f in keys]
            )
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "split") -> Split:
        """From a parsed ``split.json``; InputError names ``where`` on a malformed entry."""
        if not isinstance(d, dict) or "train" not in d or "test" not in d:
            raise InputError(f'{where}: expected {{"train": [...], "test": [...]}}')

        def keys(side: str) -> tuple[FrameKey, ...]:
            out = []
            for n, e in enumerate(d[side]):
                if isinstance(e, dict) and "source" in e and "frames" in e:
                    out += [
                        (str(e["source"]), f) for a, b in e["frames"] for f in range(int(a), int(b))
                    ]
                elif isinstance(e, dict) and "source" in e:
                    out.append((str(e["source"]), int(e.get("frame", 0))))
                elif isinstance(e, (list, tuple)) and len(e) == 2:
                    out.append((str(e[0]), int(e[1])))
                elif isinstance(e, str):
                    out.append((e, 0))
                else:
                    raise InputError(
                        f'{where}: {side} entry {n} is not {{"source": NAME, "frame": N}}'
                    )
            return tuple(out)

        extra = {
            k: v
            for k, v in d.items()
            if k not in ("train", "test", "rule", "seed", "fraction", "sizes")
        }
        frac = d.get("fraction")
        return cls(
            keys("train"),
            keys("test"),
            str(d.get("rule", "")),
            int(d.get("seed", 0)),
            None if frac is None else float(frac),
            extra,
        )


def _compact(keys: Sequence[FrameKey]) -> list[dict[str, Any]]:
    by: dict[str, list[int]] = {}
    for s, f in keys:
        by.setdefault(s, []).append(int(f))
    out: list[dict[str, Any]] = []
    for s, frames in by.items():
        frames = sorted(set(frames))
        if len(frames) == 1:
            out.append({"source": s, "frame": frames[0]})
            continue
        runs, a = [], frames[0]
        for prev, f in zip(frames, frames[1:]):
            if f != prev + 1:
                runs.append([a, prev + 1])
                a = f
        runs.append([a, frames[-1] + 1])
        out.append({"source": s, "frames": runs})
    return out


def _posix(path: str) -> str:
    return Path(path).as_posix()


def source_names(sources: Iterable[str]) -> dict[str, str]:
    """Each source path -> its name relative to the folder holding all of them (posix)."""
    srcs = list(dict.fromkeys(str(s) for s in sources))
    if not srcs:
        return {}
    dirs = [os.path.dirname(os.path.abspath(s)) for s in srcs]
    try:
        root = os.path.commonpath(dirs)
    except ValueError:  # different drives
        return {s: Path(s).name for s in srcs}
    return {s: _posix(os.path.relpath(os.path.abspath(s), root)) for s in srcs}


def names_match(a: str, b: str) -> bool:
    """True when the trailing path components of two source names agree."""
    pa, pb = PurePosixPath(_posix(a)).parts, PurePosixPath(_posix(b)).parts
    n = min(len(pa), len(pb))
    return n > 0 and pa[-n:] == pb[-n:]


class SplitIndex:
    """Look up which side of a split a labelled frame (source path, frame) is on."""

    def __init__(self, split: Split) -> None:
        self.split = split
        self._by_file: dict[tuple[str, int], list[tuple[str, str]]] = {}
        for side, keys in (("train", split.train), ("test", split.test)):
            for name, frame in keys:
                base = PurePosixPath(_posix(name)).name
                self._by_file.setdefault((base, int(frame)), []).append((name, side))

    def side(self, source: str, frame: int) -> str | None:
        """``"train"``, ``"test"`` or None for a frame the split does not name."""
        cands = self._by_file.get((Path(source).name, int(frame)), [])
        sides = {side for name, side in cands if names_match(name, _posix(source))}
        if len(sides) > 1:
            raise InputError(f"{source} frame {frame} is on both sides of the split")
        return next(iter(sides), None)


def _ensure_both(n: int, n_train: int) -> int:
    if n >= 2:
        return int(min(max(n_train, 1), n - 1))
    return n


def make_split(
    keys: Sequence[FrameKey],
    *,
    rule: str,
    fraction: float,
    seed: int = 0,
) -> Split:
    """Split labelled frames ``keys`` (source name, frame) by ``rule`` (module docstring)."""
    if not 0.0 < fraction <= 1.0:
        raise InputError(f"train fraction must be in (0, 1], got {fraction}")
    keys = list(dict.fromkeys((str(s), int(f)) for s, f in keys))
    if not keys:
        raise InputError("no labelled frames to split")
    if rule == "frame_range":
        groups: dict[str, list[int]] = {}
        for s, f in keys:
            groups.setdefault(s, []).append(f)
        train, test, ranges = [], [], {}
        for s, frames in groups.items():
            frames.sort()
            k = _ensure_both(len(frames), int(round(fraction * len(frames))))
            train += [(s, f) for f in frames[:k]]
            test += [(s, f) for f in frames[k:]]
            if k < len(frames):
                ranges[s] = {
                    "train": [frames[0], frames[k - 1] + 1] if k else None,
                    "test": [frames[k], frames[-1] + 1],
                }
        return Split(tuple(train), tuple(test), rule, seed, fraction, {"ranges": ranges})
    if rule not in ("dlc_training_fraction", "by_image"):
        raise InputError(f"unknown split rule {rule!r}")
    order = np.random.default_rng(seed).permutation(len(keys))
    k = _ensure_both(len(keys), int(round(fraction * len(keys))))
    train = sorted(keys[i] for i in order[:k])
    test = sorted(keys[i] for i in order[k:])
    return Split(tuple(train), tuple(test), rule, seed, fraction)


def read_split(path: str | os.PathLike) -> Split:
    """Read a ``split.json``."""
    p = Path(path)
    try:
        d = jsonsafe.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{p}: no such split file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{p}: cannot read split file ({e})") from None
    return Split.from_dict(d, str(p))


def split_json(split: Split) -> str:
    """``split.json`` text: metadata first, then one frame per line."""
    d = split.to_dict()
    lines = ["{"]
    for k, v in d.items():
        if k in ("train", "test"):
            continue
        lines.append(f"  {json.dumps(k)}: {json.dumps(v)},")
    for side in ("train", "test"):
        rows = [f"    {json.dumps(e)}" for e in d[side]]
        body = ",\n".join(rows)
        end = "," if side == "train" else ""
        lines.append(f'  "{side}": [\n{body}\n  ]{end}' if rows else f'  "{side}": []{end}')
    lines.append("}")
    return "\n".join(lines) + "\n"


def write_split(split: Split, path: str | os.PathLike) -> Path:
    """Write ``split.json`` atomically."""
    return write_text(Path(path), split_json(split))
