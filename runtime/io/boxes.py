"""Target boxes from files: a boxes file (JSON or CSV) and a reinit file (JSON).

Boxes are ``x, y, w, h`` in pixels. A boxes file is a JSON list of
``{"id": "male", "box": [x, y, w, h], "frame": F}`` (``frame`` optional; a bare
``[x, y, w, h]`` gets its position as id) or a CSV with the header ``id,x,y,w,h[,frame]``.
A reinit file is a JSON list of ``{"id": ..., "frame": F, "box": [x, y, w, h]}``. Every
error names the file (and the entry or line) and the bad value.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import jsonsafe
from ..errors import InputError


@dataclass(frozen=True)
class BoxSpec:
    """A target box as given by the user."""

    target_id: str
    box: np.ndarray  # (4,) xywh
    frame: int | None = None


def parse_box(values: Sequence[Any], where: str) -> np.ndarray:
    """Four finite numbers -> a (4,) float64 x, y, w, h array; InputError names ``where``."""
    try:
        arr = np.array([float(v) for v in values], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected 4 numbers x,y,w,h, got {values!r}") from None
    if arr.shape != (4,):
        raise InputError(f"{where}: expected 4 numbers x,y,w,h, got {len(arr)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{where}: box values must be finite numbers")
    return arr


def _frame_value(value: Any, where: str) -> int | None:
    if value is None:
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: frame must be an integer, got {value!r}") from None
    if not f.is_integer() or f < 0:
        raise InputError(f"{where}: frame must be a non-negative integer, got {value!r}")
    return int(f)


def _read_json_list(path: Path, what: str) -> list:
    try:
        data = jsonsafe.loads(path.read_text(encoding="utf-8-sig"))  # Excel / Notepad add a BOM
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read {what} file ({e})") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
    if not isinstance(data, list) or not data:
        raise InputError(f"{path}: expected a non-empty JSON list of {what} entries")
    return data


def _json_box(item: dict, where: str) -> np.ndarray:
    return parse_box(item["box"] if isinstance(item["box"], list) else [item["box"]], where)


def _csv_boxes(p: Path) -> list[BoxSpec]:
    try:
        with open(p, encoding="utf-8-sig", newline="") as f:  # Excel's "CSV UTF-8" has a BOM
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise InputError(f"{p}: cannot read boxes CSV ({e})") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{p}: empty boxes CSV (expected header id,x,y,w,h)")
    head = [c.strip().lower() for c in rows[0]]
    if any(c not in head for c in ["id", "x", "y", "w", "h"]):
        raise InputError(f"{p}: boxes CSV header must be id,x,y,w,h[,frame], got {','.join(head)}")
    if len(rows) < 2:
        raise InputError(f"{p}: boxes CSV has no boxes")
    col = {c: head.index(c) for c in head}
    specs = []
    for n, r in enumerate(rows[1:], start=2):
        where = f"{p}:{n}"
        if len(r) != len(head):
            raise InputError(f"{where}: expected {len(head)} fields, got {len(r)}")
        box = parse_box([r[col[c]] for c in "xywh"], where)
        frame = r[col["frame"]].strip() if "frame" in col else ""
        specs.append(BoxSpec(r[col["id"]].strip(), box, _frame_value(frame or None, where)))
    return specs


def _json_boxes(p: Path) -> list[BoxSpec]:
    specs = []
    for n, item in enumerate(_read_json_list(p, "boxes")):
        where = f"{p}: entry {n}"
        if isinstance(item, dict):
            if "box" not in item:
                raise InputError(f'{where}: missing "box": [x, y, w, h]')
            box, tid = _json_box(item, where), str(item.get("id", n))
            frame = _frame_value(item.get("frame"), where)
        elif isinstance(item, list):
            box, tid, frame = parse_box(item, where), str(n), None
        else:
            raise InputError(f'{where}: expected {{"id": ..., "box": [x, y, w, h]}}')
        specs.append(BoxSpec(tid, box, frame))
    return specs


def load_boxes_file(path: str | Path) -> list[BoxSpec]:
    """Read a boxes file: a JSON list of ``{"id", "box", "frame"?}`` or a CSV ``id,x,y,w,h``.

    Raises:
        InputError: missing file, any malformed entry, an empty or duplicate id.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such boxes file")
    specs = _csv_boxes(p) if p.suffix.lower() == ".csv" else _json_boxes(p)
    ids = [s.target_id for s in specs]
    if any(not i for i in ids):
        raise InputError(f"{p}: every box needs a non-empty id")
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise InputError(f"{p}: duplicate target id(s) {', '.join(dup)}")
    return specs


def load_reinit_file(path: str | Path) -> dict[int, dict[str, np.ndarray]]:
    """Read a reinit file: JSON ``[{"id", "frame", "box"}]`` -> {frame: {id: xywh}}.

    Raises:
        InputError: a malformed entry, or two entries for one target on one frame.
    """
    p = Path(path)
    out: dict[int, dict[str, np.ndarray]] = {}
    for n, item in enumerate(_read_json_list(p, "reinit")):
        where = f"{p}: entry {n}"
        if not isinstance(item, dict) or not {"id", "frame", "box"} <= set(item):
            raise InputError(f'{where}: expected {{"id": ..., "frame": F, "box": [x, y, w, h]}}')
        box = _json_box(item, where)
        frame = _frame_value(item["frame"], where)
        if frame is None:
            raise InputError(f"{where}: frame must be a non-negative integer, got None")
        tid = str(item["id"])
        if tid in out.get(frame, {}):
            raise InputError(f"{where}: duplicate reinit entry for target {tid!r} at frame {frame}")
        out.setdefault(frame, {})[tid] = box
    return out
