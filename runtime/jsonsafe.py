"""JSON reading with a bound on nesting depth, for every file steptrack reads as JSON.

Python's parser recurses once per level: a file nested 100,000 levels deep (``[[[[...``)
raises RecursionError, a traceback instead of a one-line error. :func:`loads` measures the
depth first (vectorised, strings skipped) and refuses a document deeper than
:data:`MAX_DEPTH` with a :class:`json.JSONDecodeError`, which every loader already turns
into its own one-line error.
"""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np

#: Deepest nesting accepted (model.json, boxes, reinit, COCO and run records need < 10).
MAX_DEPTH = 64
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_STEP = np.zeros(256, np.int8)
_STEP[[ord("["), ord("{")]] = 1
_STEP[[ord("]"), ord("}")]] = -1


def nesting_depth(text: str) -> int:
    """How deeply arrays and objects nest in JSON ``text`` (brackets inside strings skipped)."""
    bare = _STRING.sub("", text).encode("utf-8", "replace")
    if not bare:
        return 0
    steps = _STEP[np.frombuffer(bare, np.uint8)].astype(np.int32)
    return int(np.cumsum(steps).max(initial=0))


def loads(text: str | bytes, max_depth: int = MAX_DEPTH) -> Any:
    """``json.loads`` that refuses documents nested deeper than ``max_depth``.

    Raises:
        json.JSONDecodeError: not JSON, or nested too deeply (the message says so).
    """
    if isinstance(text, bytes):
        text = text.decode("utf-8")
    depth = nesting_depth(text)
    if depth > max_depth:
        raise json.JSONDecodeError(f"nested {depth} levels deep (at most {max_depth})", text, 0)
    try:
        return json.loads(text)
    except RecursionError:  # pragma: no cover - the depth check comes first
        raise json.JSONDecodeError(f"nested too deeply (at most {max_depth})", text, 0) from None
