"""Argument checks of the library API: bounds on threads and box sizes, numbers that are
numbers. Each failure is a :class:`~steptrack.errors.StepError` (ParameterError or
InputError) with one line, never a ValueError or TypeError from deep inside."""

from __future__ import annotations

import math
import numbers
import os
from typing import Any

import numpy as np

from .errors import InputError, ParameterError

MAX_TARGETS = 64  # each target holds ~14.5 MB of memory graph state: 64 is ~0.9 GB


def check_target_count(n: int, what: str = "targets") -> None:
    """At most :data:`MAX_TARGETS` targets, checked before a model or video is loaded.

    Each target keeps its memory frames and cache (about 14.5 MB with the shipped flies
    model; 100 targets took 1.6 GB), so a count past 64 is refused in one line instead of
    exhausting the machine's memory part way through a run.
    """
    if n > MAX_TARGETS:
        raise InputError(
            f"{what}: {n} targets; steptrack tracks at most {MAX_TARGETS} at "
            "once (each holds about 14.5 MB of memory): split them over runs"
        )


def max_threads() -> int:
    """The most onnxruntime threads a tracker takes: 4 x the CPU count (more only
    oversubscribe, and 1000 would start 2000 OS threads)."""
    return 4 * (os.cpu_count() or 1)


def check_threads(value: Any, name: str = "threads") -> int | None:
    """An onnxruntime thread count (None: the runner's default), else ParameterError naming
    ``{name}``: an integer between 1 and :func:`max_threads`."""
    if value is None:
        return None
    if not is_int(value) or not 1 <= int(value) <= max_threads():
        raise ParameterError(name, f"{{name}} must be between 1 and {max_threads()}, got {value!r}")
    return int(value)


def is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


#: The smallest box side: this many pixels, or this fraction of the frame's shorter side.
MIN_BOX_PX, MIN_BOX_FRACTION = 2.0, 1 / 500


def min_box_side(width: int, height: int) -> float:
    """The smallest box side accepted on a ``width`` x ``height`` frame (a 0.001 px box has
    no pixels to track, and its search grids would need terabytes)."""
    return max(MIN_BOX_PX, MIN_BOX_FRACTION * min(width, height))


def validate_boxes(boxes_xywh: Any, width: int, height: int) -> np.ndarray:
    """(N, 4) float boxes of at least :func:`min_box_side` that overlap the frame, else
    InputError."""
    try:
        b = np.asarray(boxes_xywh, dtype=np.float64)
    except (TypeError, ValueError):  # ragged lists, strings
        raise InputError("boxes must be (N, 4) numbers x,y,w,h") from None
    if b.ndim == 1:
        b = b[None]
    if b.ndim != 2 or b.shape[1] != 4 or len(b) == 0:
        raise InputError(f"boxes must be (N, 4) x,y,w,h, got shape {b.shape}")
    check_target_count(len(b), "boxes")
    for x, y, w, h in b:
        if not np.all(np.isfinite([x, y, w, h])) or w <= 0 or h <= 0:
            raise InputError(f"box {x:g},{y:g},{w:g},{h:g} must have a positive width and height")
        if min(w, h) < min_box_side(width, height):
            raise InputError(
                f"box {x:g},{y:g},{w:g},{h:g} is too small: its sides must be at "
                f"least {min_box_side(width, height):g} px on a {width}x{height} "
                "frame"
            )
        if x >= width or y >= height or x + w <= 0 or y + h <= 0:
            raise InputError(f"box {x:g},{y:g},{w:g},{h:g} lies outside the {width}x{height} frame")
        if w > 2 * width or h > 2 * height:
            raise InputError(
                f"box {x:g},{y:g},{w:g},{h:g} is larger than twice the {width}x{height} frame"
            )
    return b
