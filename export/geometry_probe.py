"""Crop geometry chosen from the labels: how big the animals are, how fast they move and how
close their keypoints sit decide the search area factor, the crop size and the keypoint grid.

The rule (documented in docs/own-data.md and recorded in the run's config):

* search area factor ``f``: the crop must hold the box plus 1.5x the 99th percentile of the
  per-frame centre motion on every side, and never less than 2.0 (the target model needs
  background around the animal);
* keypoint stride: 8 (the fine branch) when the median nearest-keypoint spacing is under
  two stride-16 cells in crop pixels at crop 224, else 16;
* crop size: the smallest multiple of 32 in [192, 288] that puts the median nearest
  keypoint spacing at least one keypoint cell apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from steptrack.geometry import box_from_keypoints
from steptrack.labels.readers import PoseData


@dataclass(frozen=True)
class GeometryProbe:
    """What the labels say (pixels) and the geometry chosen from it."""

    instances: int
    box_side_px: float  # median sqrt(w * h) of the padded keypoint boxes
    motion_p99_px: float  # 99th percentile of per-frame centre motion (0 without video tracks)
    nearest_kp_px: float  # median over instances of the smallest keypoint-to-keypoint distance
    search_area_factor: float
    crop_size: int
    kp_stride: int

    @property
    def cells_per_animal(self) -> float:
        """Stride-16 feature cells across the animal's box side in the crop."""
        return self.crop_size / self.search_area_factor / 16.0

    @property
    def nearest_kp_crop_px(self) -> float:
        return self.nearest_kp_px * self.crop_size / (self.search_area_factor * self.box_side_px)


def _nearest(kps: np.ndarray) -> float:
    p = kps[np.all(np.isfinite(kps), axis=1)]
    if len(p) < 2:
        return np.nan
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    d[np.diag_indices(len(p))] = np.inf
    return float(d.min())


def probe_geometry(
    data: PoseData, pad_frac: float = 0.1, min_pad_px: float = 8.0, max_instances: int = 4000
) -> GeometryProbe:
    """Measure the labels and choose the crop geometry by the rule in the module docstring."""
    sides: list[float] = []
    nearest: list[float] = []
    tracks: dict[tuple[str, str], list[tuple[int, np.ndarray]]] = {}
    frames = data.frames
    step = max(1, sum(len(f.instances) for f in frames) // max_instances)
    n = 0
    for lf in frames:
        for inst in lf.instances:
            kps = np.asarray(inst.keypoints, np.float64)[:, :2]
            if np.isfinite(kps).all(axis=1).sum() < 2:
                continue
            box = box_from_keypoints(kps, pad_frac, min_pad_px)
            if inst.track is not None and data.is_video:
                tracks.setdefault((lf.source, inst.track), []).append(
                    (lf.frame_index, (box[:2] + box[2:]) / 2)
                )
            n += 1
            if n % step:
                continue
            sides.append(np.sqrt((box[2] - box[0]) * (box[3] - box[1])))
            nearest.append(_nearest(kps))
    moves = []
    for rows in tracks.values():
        rows.sort(key=lambda r: r[0])
        t = np.array([r[0] for r in rows])
        c = np.stack([r[1] for r in rows])
        one = np.diff(t) == 1
        moves.extend(np.linalg.norm(np.diff(c, axis=0), axis=1)[one].tolist())
    side = float(np.median(sides)) if sides else 1.0
    near = float(np.nanmedian(nearest)) if np.isfinite(nearest).any() else side
    motion = float(np.percentile(moves, 99)) if moves else 0.0
    f = max(2.0, 1.0 + 2.0 * 1.5 * motion / side)
    f = float(np.ceil(f * 4) / 4)  # quarter steps: a readable number in the config
    near_crop_224 = near * 224 / (f * side)
    kp_stride = 8 if near_crop_224 < 32 else 16
    need = kp_stride * f * side / max(near, 1e-6)
    crop = int(np.clip(np.ceil(need / 32) * 32, 192, 288))
    return GeometryProbe(len(sides), side, motion, near, f, crop, kp_stride)
