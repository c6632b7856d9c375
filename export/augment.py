"""Augmentations of training samples: left/right mirroring, rotation, label-spike masking.

Mirroring swaps paired keypoints (pairs inferred from names such as wingL/wingR or
left_ear/right_ear); rotation turns all views of a sample alike; label spikes are one-frame
label excursions of a track, masked so no loss is taken on them.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import cv2
import numpy as np
from steptrack.geometry import xyxy_center_size
from steptrack.trajectory import affine_points

__all__ = [
    "draw_flip_rotation",
    "flip_permutation",
    "flip_rotation_affine",
    "infer_flip_pairs",
    "label_spikes",
    "warp_box",
]


def _mirror_name(name: str) -> str | None:
    m = re.match(r"^(.*?)(L|R)(\d*)$", name)
    if m and m.group(1) and not m.group(1)[-1].isupper():
        return m.group(1) + {"L": "R", "R": "L"}[m.group(2)] + m.group(3)
    for word, other in (("left", "right"), ("right", "left")):
        i = name.lower().find(word)
        if i >= 0:
            orig = name[i:i + len(word)]
            rep_ = other.capitalize() if orig[0].isupper() else other
            if orig.isupper():
                rep_ = other.upper()
            return name[:i] + rep_ + name[i + len(word):]
    return None


def infer_flip_pairs(names: Sequence[str]) -> tuple[tuple[int, int], ...]:
    """Left/right keypoint pairs from names (wingL/wingR, left_ear/right_ear, LeftPaw/RightPaw)."""
    index = {n: i for i, n in enumerate(names)}
    pairs = set()
    for i, n in enumerate(names):
        j = index.get(_mirror_name(n) or "")
        if j is not None and j != i:
            pairs.add((min(i, j), max(i, j)))
    return tuple(sorted(pairs))


def flip_permutation(k: int, pairs: Sequence[tuple[int, int]]) -> np.ndarray:
    """Index array that swaps each pair (applied to a mirrored sample's keypoint axis)."""
    perm = np.arange(k)
    for a, b in pairs:
        perm[a], perm[b] = b, a
    return perm


def label_spikes(kps: np.ndarray, diag: np.ndarray, frac: float) -> np.ndarray:
    """(T, K) bool: one-frame excursions of a track's keypoints (T, K, 2), frames in order.

    A point is a spike when it is more than ``frac`` x the box diagonal from both its
    neighbours while the neighbours agree with each other within half that: the label jumps
    away and straight back, which real legs do not do at video rates.
    """
    out = np.zeros(kps.shape[:2], dtype=bool)
    if len(kps) < 3:
        return out
    thr = frac * diag[1:-1, None]
    d_prev = np.linalg.norm(kps[1:-1] - kps[:-2], axis=-1)
    d_next = np.linalg.norm(kps[1:-1] - kps[2:], axis=-1)
    d_nb = np.linalg.norm(kps[2:] - kps[:-2], axis=-1)
    with np.errstate(invalid="ignore"):
        out[1:-1] = (d_prev > thr) & (d_next > thr) & (d_nb < 0.5 * thr)
    return out




def draw_flip_rotation(
    rng: np.random.Generator, flip_prob: float, rotate_deg: float
) -> tuple[bool, float]:
    """Whether to mirror a sample and by how many degrees (U(-r, r)) to rotate it."""
    flip = flip_prob > 0 and rng.random() < flip_prob
    ang = float(rng.uniform(-rotate_deg, rotate_deg)) if rotate_deg > 0 else 0.0
    return bool(flip), ang


def flip_rotation_affine(center: np.ndarray, angle_deg: float, flip: bool) -> np.ndarray:
    """(3, 3): rotate by ``angle_deg`` about ``center``, then mirror about its vertical line."""
    c = np.asarray(center, dtype=np.float64)
    m = np.eye(3)
    if angle_deg:
        r = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), angle_deg, 1.0)
        m = np.vstack([r, [0.0, 0.0, 1.0]])
    if flip:
        m = np.array([[-1.0, 0.0, 2.0 * c[0]], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ m
    return m


def warp_box(box: np.ndarray, m: np.ndarray, angle: float, scale: float) -> np.ndarray:
    """The xyxy box of the ellipse inscribed in ``box`` moved by the similarity ``m``."""
    c, s = xyxy_center_size(box)
    c2 = affine_points(m, c)
    a, b = s[0] / 2.0 * scale, s[1] / 2.0 * scale
    ca, sa = abs(np.cos(angle)), abs(np.sin(angle))
    hw = np.sqrt((a * ca) ** 2 + (b * sa) ** 2)
    hh = np.sqrt((a * sa) ** 2 + (b * ca) ** 2)
    return np.array([c2[0] - hw, c2[1] - hh, c2[0] + hw, c2[1] + hh])
