"""Tracking state carried from one frame size to another (an image folder of mixed sizes).

A DeepLabCut project's labelled frames may come from two cameras or resolutions of the same
arena. Frame ``i + 1`` then shows the scene of frame ``i`` at another size, and every position
the tracker keeps is mapped to the new pixels by the per-axis size ratio. Image points use
OpenCV's pixel convention (integer values at pixel centres: a ``W`` pixel wide image spans
``[-0.5, W - 0.5]``), so a point's normalised position ``(x + 0.5) / W`` carries over, as in
``cv2.resize``; sizes scale by the ratio. The memory slots are features of crops, which
sample the animal at the crop's own scale, so they stay valid and are kept as they are.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .step import TargetState

__all__ = ["rescale_box", "rescale_points", "rescale_state", "size_ratio"]


def size_ratio(old_wh: tuple[int, int], new_wh: tuple[int, int]) -> np.ndarray:
    """(2,) per-axis ratio ``(new_w / old_w, new_h / old_h)`` of two frame sizes (w, h)."""
    old, new = np.asarray(old_wh, np.float64), np.asarray(new_wh, np.float64)
    if old.shape != (2,) or new.shape != (2,) or np.any(old <= 0) or np.any(new <= 0):
        raise ValueError(f"frame sizes must be two positive (w, h), got {old_wh} and {new_wh}")
    return new / old


def rescale_points(points: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """Image (..., 2) points in the pixels of a frame scaled by ``ratio`` (x, y)."""
    p = np.asarray(points, dtype=np.float64)
    return (p + 0.5) * np.asarray(ratio, np.float64) - 0.5


def rescale_box(box_xyxy: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """(..., 4) xyxy boxes in the pixels of a frame scaled by ``ratio`` (corners as points)."""
    b = np.asarray(box_xyxy, dtype=np.float64)
    return rescale_points(b.reshape(*b.shape[:-1], 2, 2), ratio).reshape(b.shape)


def rescale_state(state: TargetState, ratio: np.ndarray) -> TargetState:
    """``state`` on a frame scaled by ``ratio``: centres and sizes (current and last confident)
    and a lost target's candidate box mapped; memory, counters and the sweep cursor kept; the
    still-target reference dropped (its crop is in the old pixels)."""
    r = np.asarray(ratio, np.float64)
    search = state.search
    if search is not None and search.candidate is not None:
        cand = dataclasses.replace(
            search.candidate, box_xyxy=rescale_box(search.candidate.box_xyxy, r)
        )
        search = dataclasses.replace(search, candidate=cand)
    return dataclasses.replace(
        state,
        center=rescale_points(state.center, r),
        size=np.asarray(state.size, np.float64) * r,
        last_good_center=rescale_points(state.last_good_center, r),
        last_good_size=np.asarray(state.last_good_size, np.float64) * r,
        search=search,
        reference=None,
    )
