"""Where each target's crop goes on a frame (pure functions): around its last position, the
given box (top-down), or, while it is lost, its last confident position, snapped so that
sub-pixel noise cannot grow through the loop."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..geometry import Crop, box_iou, center_size_to_xyxy, search_crop, xyxy_center_size
from ..model.spec import CropGeometry
from ..tracker_config import TrackerConfig
from .step import TargetState


def snap_region(
    center: np.ndarray, size: np.ndarray, step: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """Centre to whole pixels; sqrt(w*h) to a log grid of ``step`` (aspect kept)."""
    c = np.round(np.asarray(center, dtype=np.float64))
    sz = np.maximum(np.asarray(size, dtype=np.float64), 1e-6)
    g = float(np.sqrt(sz[0] * sz[1]))
    q = float(np.exp(np.round(np.log(g) / np.log1p(step)) * np.log1p(step)))
    return c, sz * (q / g)


def region_crop(
    center: np.ndarray,
    size: np.ndarray,
    geometry: CropGeometry,
    cfg: TrackerConfig,
    scale: float = 1.0,
) -> Crop:
    """The search crop around a target at ``center`` of ``size`` (search area x ``scale``)."""
    if cfg.snap_crops:
        # Snapping absorbs sub-pixel noise between runs (ONNX vs PyTorch, threads), so
        # tiny numerical differences cannot grow through the loop into different tracks.
        center, size = snap_region(center, size)
    return search_crop(center, size, geometry.search_area_factor * scale, geometry.crop_size)


def plan_crop(
    state: TargetState,
    given_xyxy: np.ndarray | None,
    geometry: CropGeometry,
    cfg: TrackerConfig,
    crowded: bool = False,
) -> Crop:
    """Where to look for a target: the given box (top-down), else its last position.

    While lost: around its last confident position, in a region ``cfg.lost_search_scale``
    times wider (the search crops of :mod:`steptrack.tracking.reacquire` look farther) -- unless it
    is ``crowded`` (lost beside another target, :func:`crowded`) and re-acquisition is on:
    then at its last confident scale, as a wider crop shrinks the animal in it and lets the
    touching neighbour fill it, which is how a target in close contact stays lost.
    """
    if given_xyxy is not None:
        c, sz = xyxy_center_size(given_xyxy)
        return region_crop(c, sz, geometry, cfg)
    if state.lost:
        scale = 1.0 if cfg.reacquire and crowded else cfg.lost_search_scale
        return region_crop(state.last_good_center, state.last_good_size, geometry, cfg, scale)
    return region_crop(state.center, state.size, geometry, cfg)


def crowded(states: Sequence[TargetState]) -> list[bool]:
    """Per target: lost, with its last confident box touching a tracked target's box."""
    n = len(states)
    if not any(s.lost for s in states):
        return [False] * n
    good = np.array([center_size_to_xyxy(s.last_good_center, s.last_good_size) for s in states])
    now = np.array([center_size_to_xyxy(s.center, s.size) for s in states])
    ious = box_iou(good[:, None], now[None]).reshape(n, n)
    return [
        bool(st.lost and any(ious[i, j] > 0 and not states[j].lost for j in range(n) if j != i))
        for i, st in enumerate(states)
    ]
