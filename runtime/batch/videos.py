"""What a batch tracks: a manifest CSV, a folder of videos or a glob, one entry per video.

A manifest is a CSV with a header. ``video`` is required; ``boxes`` (a boxes file),
``init`` (``auto``) with ``targets``, ``model``, ``start_frame`` and ``max_frames`` are
optional, and an empty cell means "not set". Relative paths resolve against the manifest's
folder. Defaults (e.g. ``init=auto, targets=2`` for a folder of videos) fill what a row
leaves empty; a row's own value wins. Every error names the manifest line and the value.
"""

from __future__ import annotations

import csv
import glob
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TypeVar

from ..errors import InputError

_T = TypeVar("_T")

COLUMNS = ("video", "boxes", "init", "targets", "model", "start_frame", "max_frames")
VIDEO_SUFFIXES = (
    ".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".wmv", ".webm", ".h264",
)  # fmt: skip
_GLOB_CHARS = set("*?[")


@dataclass(frozen=True)
class Entry:
    """One video of a batch and how to start tracking it (None: not set).

    Attributes:
        video: the video file or image folder (absolute).
        boxes: a boxes file (absolute), or None with ``init == "auto"``.
        init: ``"auto"`` to find the animals by background subtraction, else None.
        targets: how many animals ``init="auto"`` looks for.
        model: a shipped bundle name or a bundle folder (absolute).
        start_frame, max_frames: the frame range.
        where: where the entry came from (``manifest.csv:3``), for messages.
    """

    video: Path
    boxes: Path | None = None
    init: str | None = None
    targets: int | None = None
    model: str | None = None
    start_frame: int | None = None
    max_frames: int | None = None
    where: str = ""


def _int(text: str, column: str, minimum: int, where: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputError(f"{where}: {column} must be an integer, got {text!r}") from None
    if value < minimum:
        raise InputError(f"{where}: {column} must be >= {minimum}, got {value}")
    return value


def _model(text: str, base: Path) -> str:
    """A bundle folder resolves against ``base``; a shipped name stays a name."""
    p = Path(text).expanduser()
    if not p.is_absolute() and (base / p).is_dir():
        return str((base / p).resolve())
    if p.is_absolute() or "/" in text or "\\" in text:
        return str((base / p).resolve())
    return text


def _complete(entry: Entry, defaults: Entry) -> Entry:
    """Fill the unset fields from ``defaults``; exactly one way of giving the targets."""
    if entry.boxes is not None and entry.init is not None:
        raise InputError(f"{entry.where}: give boxes or init=auto, not both")
    boxes, init, targets = entry.boxes, entry.init, entry.targets
    if boxes is None and init is None:  # the row does not say how: the defaults do
        boxes, init = defaults.boxes, defaults.init
    if init is not None and targets is None:
        targets = defaults.targets
    if boxes is None and init is None:
        raise InputError(
            f"{entry.where}: no targets for {entry.video.name}: give a boxes file, or "
            "init=auto with targets (in the row or as a default for every video)"
        )
    if init is not None and targets is None:
        raise InputError(f"{entry.where}: init=auto needs targets (the number of animals)")
    if boxes is not None and targets is not None:
        raise InputError(f"{entry.where}: targets goes with init=auto, not with a boxes file")

    def pick(own: _T | None, default: _T | None) -> _T | None:
        return own if own is not None else default

    return replace(
        entry,
        boxes=boxes,
        init=init,
        targets=targets,
        model=pick(entry.model, defaults.model),
        start_frame=pick(entry.start_frame, defaults.start_frame),
        max_frames=pick(entry.max_frames, defaults.max_frames),
    )


def read_manifest(path: str | Path, defaults: Entry | None = None) -> list[Entry]:
    """The entries of a manifest CSV, in file order.

    Args:
        path: the manifest.
        defaults: values for cells a row leaves empty (its ``video`` is ignored).

    Raises:
        InputError: the file cannot be read, lacks ``video``, has an unknown column or a
            bad value (the line is named).
    """
    p = Path(path)
    base = p.resolve().parent
    defaults = defaults or Entry(Path())
    try:
        with open(p, encoding="utf-8-sig", newline="") as f:
            reader = csv.DictReader(f)
            fields = [c.strip() for c in reader.fieldnames or []]
            rows = [(reader.line_num, row) for row in reader]
    except OSError as e:
        raise InputError(f"{p}: cannot read the manifest ({e.strerror})") from None
    except (csv.Error, UnicodeDecodeError) as e:
        raise InputError(f"{p}: not a CSV manifest ({e})") from None
    if "video" not in fields:
        raise InputError(f"{p}: the manifest needs a header with a 'video' column")
    twice = sorted({c for c in fields if fields.count(c) > 1})
    if twice:  # csv.DictReader would silently keep the last one
        raise InputError(f"{p}: column {twice[0]!r} appears more than once in the header")
    unknown = [c for c in fields if c not in COLUMNS]
    if unknown:
        raise InputError(f"{p}: unknown column {unknown[0]!r} (columns: {', '.join(COLUMNS)})")
    entries = []
    for line, raw in rows:
        row = {(k or "").strip(): (v or "").strip() for k, v in raw.items() if k is not None}
        if None in raw:
            raise InputError(f"{p}:{line}: more cells than columns")
        if not any(row.values()):
            continue
        where = f"{p}:{line}"
        if not row.get("video"):
            raise InputError(f"{where}: the video cell is empty")
        init = row.get("init") or None
        if init is not None and init != "auto":
            raise InputError(f"{where}: init must be 'auto' or empty, got {init!r}")
        cell = {c: row.get(c, "") for c in COLUMNS}
        entry = Entry(
            video=(base / Path(cell["video"]).expanduser()).resolve(),
            boxes=(base / Path(cell["boxes"]).expanduser()).resolve() if cell["boxes"] else None,
            init=init,
            targets=_int(cell["targets"], "targets", 1, where) if cell["targets"] else None,
            model=_model(cell["model"], base) if cell["model"] else None,
            start_frame=(
                _int(cell["start_frame"], "start_frame", 0, where) if cell["start_frame"] else None
            ),
            max_frames=(
                _int(cell["max_frames"], "max_frames", 1, where) if cell["max_frames"] else None
            ),
            where=where,
        )
        entries.append(_complete(entry, defaults))
    if not entries:
        raise InputError(f"{p}: the manifest lists no videos")
    return entries


def list_videos(source: str | Path) -> list[Path]:
    """The videos of a folder (by suffix) or a glob pattern (every matching path), sorted.

    Raises:
        InputError: nothing matched.
    """
    text = str(source)
    if _GLOB_CHARS & set(text):
        found = sorted(Path(m).resolve() for m in glob.glob(str(Path(text).expanduser())))
        if not found:
            raise InputError(f"{text}: no file matches the pattern")
        return found
    folder = Path(text).expanduser()
    found = sorted(
        p.resolve() for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES
    )
    if not found:
        raise InputError(
            f"{folder}: no videos ({', '.join(VIDEO_SUFFIXES)}) in the folder; to track an "
            "image folder, list it in a manifest CSV"
        )
    return found


def load_entries(source: str | Path, defaults: Entry | None = None) -> list[Entry]:
    """The entries of a manifest CSV, a folder of videos or a glob, with ``defaults`` filled.

    Raises:
        InputError: the source does not exist or lists nothing, or a value is bad.
    """
    defaults = defaults or Entry(Path())
    text = str(source)
    p = Path(text).expanduser()
    if not (_GLOB_CHARS & set(text)) and p.is_file():
        return read_manifest(p, defaults)
    if not (_GLOB_CHARS & set(text)) and not p.is_dir():
        raise InputError(f"{text}: no such manifest, folder or pattern")
    return [
        _complete(replace(defaults, video=v, where=str(v)), defaults) for v in list_videos(text)
    ]
