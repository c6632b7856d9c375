"""Smooth random similarity motions of one image: the synthetic sequences of STEP.

Training moves a labelled image along such a path to make a sample (any frame of the path
may be far from the image); evaluation renders the path as a short sequence whose first
frame a tracker is started on (:func:`evaluation_trajectory`), so that frame must show the
animal the way a user would box it: every labelled keypoint inside the image.

Pure NumPy; shared by ``steptrack.export`` (the training sampler and
``write_synthetic_sequences``) and :mod:`steptrack.analysis.label_views`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DEFAULT_MOTION",
    "Motion",
    "affine_points",
    "evaluation_trajectory",
    "points_inside",
    "similarity_trajectory",
]

EVAL_ATTEMPTS = 50


@dataclass(frozen=True)
class Motion:
    """Range of a synthetic motion: rotation within +-``max_rotation_deg``, scale within
    ``scale_range``, translation up to ``max_translation`` x the box size (per axis)."""

    max_rotation_deg: float = 20.0
    scale_range: tuple[float, float] = (0.8, 1.25)
    max_translation: float = 0.5


DEFAULT_MOTION = Motion()  # the training sampler's default motion


def affine_points(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 2x3 or 3x3 affine to (..., 2) points (NaN stays NaN)."""
    return pts @ m[:2, :2].T + m[:2, 2]


def points_inside(pts: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(...) bool: finite (..., 2) points within the pixel centres of an (H, W, ...) image."""
    h, w = shape[:2]
    x, y = pts[..., 0], pts[..., 1]
    return (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)


def _translate(t: np.ndarray) -> np.ndarray:
    m = np.eye(3)
    m[:2, 2] = t
    return m


def similarity_trajectory(
    rng: np.random.Generator,
    n_frames: int,
    center: np.ndarray,
    box_size: np.ndarray,
    motion: Motion = DEFAULT_MOTION,
    from_identity: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth random similarity motion about ``center``: (T, 3, 3) affines, angles, scales.

    Rotation, log-scale and translation (a fraction of ``box_size``) move from one random
    endpoint to another along a smoothstep curve; with ``from_identity`` the path starts at
    the identity (frame 0 is the image itself) and only the end is random.
    """
    ends = 1 if from_identity else 2
    r = np.deg2rad(motion.max_rotation_deg)
    a = rng.uniform(-r, r, size=ends)
    lo, hi = np.log(motion.scale_range[0]), np.log(motion.scale_range[1])
    ls = rng.uniform(lo, hi, size=ends)
    tr = rng.uniform(-1.0, 1.0, size=(ends, 2)) * motion.max_translation * np.asarray(box_size)
    if from_identity:
        a, ls = np.concatenate([[0.0], a]), np.concatenate([[0.0], ls])
        tr = np.concatenate([np.zeros((1, 2)), tr])
    u = np.linspace(0.0, 1.0, n_frames) if n_frames > 1 else np.zeros(1)
    u = u * u * (3.0 - 2.0 * u)
    ang = a[0] + (a[1] - a[0]) * u
    sc = np.exp(ls[0] + (ls[1] - ls[0]) * u)
    tt = tr[0] + (tr[1] - tr[0]) * u[:, None]
    c = np.asarray(center, dtype=np.float64)
    mats = np.zeros((n_frames, 3, 3))
    cos, sin = np.cos(ang) * sc, np.sin(ang) * sc
    mats[:, 0, 0], mats[:, 0, 1], mats[:, 1, 0], mats[:, 1, 1] = cos, -sin, sin, cos
    mats[:, 2, 2] = 1.0
    mats = _translate(c)[None] @ mats @ _translate(-c)[None]
    mats[:, :2, 2] += tt
    return mats, ang, sc


def evaluation_trajectory(
    seed: Sequence[int],
    n_frames: int,
    center: np.ndarray,
    box_size: np.ndarray,
    keypoints: np.ndarray,
    shape: tuple[int, ...],
    motion: Motion = DEFAULT_MOTION,
    from_identity: bool = False,
    attempts: int = EVAL_ATTEMPTS,
) -> np.ndarray:
    """(T, 3, 3) affines of an evaluation sequence whose frame 0 keeps the animal in view.

    Every keypoint (..., 2) that lies inside the (H, W) source image must stay inside on
    frame 0 (a user boxes a visible animal on the first frame). Attempt ``a`` draws the path
    from ``np.random.default_rng([*seed])`` (``a == 0``) or ``[*seed, a]``; when none of
    ``attempts`` passes, the path starts at the identity (drawn from ``[*seed, attempts]``).
    """
    pts = np.asarray(keypoints, dtype=np.float64)
    pts = pts[points_inside(pts, shape)]
    key = [int(s) for s in seed]
    for a in range(attempts):
        rng = np.random.default_rng(key if a == 0 else [*key, a])
        mats, _, _ = similarity_trajectory(rng, n_frames, center, box_size, motion, from_identity)
        if bool(np.all(points_inside(affine_points(mats[0], pts), shape))):
            return mats
    rng = np.random.default_rng([*key, attempts])
    return similarity_trajectory(rng, n_frames, center, box_size, motion, from_identity=True)[0]
