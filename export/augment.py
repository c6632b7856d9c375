"""Augmentations of training samples: left/right mirroring, rotation, label-spike masking,
and other-rig renderings.

Mirroring swaps paired keypoints (pairs inferred from names such as wingL/wingR or
left_ear/right_ear); rotation turns all views of a sample alike; label spikes are one-frame
label excursions of a track, masked so no loss is taken on them. A rig rendering
(:class:`RigRendering`) films a sample as another camera would: fewer pixels on the animal,
blur, noise, a contrast change and block compression, the same camera for all three views.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from steptrack.geometry import xyxy_center_size
from steptrack.trajectory import affine_points

__all__ = [
    "RigRendering",
    "draw_combined_rig",
    "draw_flip_rotation",
    "draw_rig",
    "flip_permutation",
    "flip_rotation_affine",
    "infer_flip_pairs",
    "label_spikes",
    "render_rig",
    "warp_box",
]


def _mirror_name(name: str) -> str | None:
    m = re.match(r"^(.*?)(L|R)(\d*)$", name)
    if m and m.group(1) and not m.group(1)[-1].isupper():
        return m.group(1) + {"L": "R", "R": "L"}[m.group(2)] + m.group(3)
    for word, other in (("left", "right"), ("right", "left")):
        i = name.lower().find(word)
        if i >= 0:
            orig = name[i : i + len(word)]
            rep_ = other.capitalize() if orig[0].isupper() else other
            if orig.isupper():
                rep_ = other.upper()
            return name[:i] + rep_ + name[i + len(word) :]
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


@dataclass(frozen=True)
class RigRendering:
    """How another camera films the animal, relative to the training rig.

    ``scale`` is its resolution (0.375: a 1024 px frame filmed at 384 px); blur and noise
    are in that camera's pixels; ``jpeg_quality`` 0 means no re-encoding (JPEG stands in for
    H.264's block artefacts too); ``contrast`` scales grey levels about the crop's mean.
    """

    scale: float = 1.0
    blur_sigma: float = 0.0
    jpeg_quality: int = 0
    noise_sigma: float = 0.0
    contrast: float = 1.0
    grey_noise: bool = False  # one noise value per pixel for all channels (a mono sensor's)
    light_ramp: float = 0.0  # uneven light: gain 1 -/+ ramp across the crop (0: even)
    light_angle: float = 0.0  # the ramp's direction, radians


def draw_rig(rng: np.random.Generator, prob: float, min_scale: float) -> RigRendering | None:
    """A random rig with probability ``prob`` (None: film as the training rig): scale
    log-uniform in [min_scale, 1], each degradation on or off independently."""
    if prob <= 0 or rng.random() >= prob:
        return None
    u = rng.random(5)
    lo = np.log(min(max(min_scale, 0.05), 1.0))
    return RigRendering(
        scale=float(np.exp(rng.uniform(lo, 0.0))),
        blur_sigma=float(rng.uniform(0.3, 1.5)) if u[0] < 0.5 else 0.0,
        jpeg_quality=int(rng.integers(15, 80)) if u[1] < 0.6 else 0,
        noise_sigma=float(rng.uniform(1.0, 8.0)) if u[2] < 0.4 else 0.0,
        contrast=float(np.clip(np.exp(rng.normal(0.0, 0.3)), 0.5, 1.6)) if u[3] < 0.5 else 1.0,
    )


def draw_combined_rig(
    rng: np.random.Generator, prob: float, min_scale: float
) -> RigRendering | None:
    """A random rig with probability ``prob`` whose degradations come together, as on a
    second-hand camera in a dim enclosure: each is on with probability 0.7, with strengths over
    the range users meet (resolution to ``min_scale``, blur sigma to 1.5, JPEG 20-95, contrast
    0.4-1, noise sigma to 10, uneven light)."""
    if prob <= 0 or rng.random() >= prob:
        return None
    u = rng.random(6)
    lo = np.log(min(max(min_scale, 0.05), 1.0))
    return RigRendering(
        scale=float(np.exp(rng.uniform(lo, 0.0))) if u[0] < 0.7 else 1.0,
        blur_sigma=float(rng.uniform(0.3, 1.5)) if u[1] < 0.7 else 0.0,
        jpeg_quality=int(rng.integers(20, 96)) if u[2] < 0.7 else 0,
        noise_sigma=float(rng.uniform(1.0, 10.0)) if u[3] < 0.7 else 0.0,
        contrast=float(rng.uniform(0.4, 1.0)) if u[4] < 0.7 else 1.0,
        grey_noise=bool(rng.random() < 0.5),
        light_ramp=float(rng.uniform(0.1, 0.5)) if u[5] < 0.7 else 0.0,
        light_angle=float(rng.uniform(0.0, 2 * np.pi)),
    )


def render_rig(crop: np.ndarray, rig: RigRendering, rng: np.random.Generator) -> np.ndarray:
    """The uint8 (S, S, 3) crop as ``rig`` would give it at the same crop size: sampled down
    to its resolution (area), blurred, contrast, noise, JPEG, then sampled back up (bilinear,
    as the tracker's crop warp does)."""
    s = crop.shape[0]
    n = max(8, int(round(s * rig.scale)))
    img = cv2.resize(crop, (n, n), interpolation=cv2.INTER_AREA) if n < s else crop.copy()
    if rig.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), rig.blur_sigma)
    if rig.contrast != 1.0 or rig.noise_sigma > 0 or rig.light_ramp > 0:
        x = img.astype(np.float32)
        if rig.contrast != 1.0:
            x = x.mean() + rig.contrast * (x - x.mean())
        if rig.light_ramp > 0:
            t = np.linspace(-1.0, 1.0, x.shape[0], dtype=np.float32)
            ramp = np.cos(rig.light_angle) * t[None, :] + np.sin(rig.light_angle) * t[:, None]
            x = x * (1.0 + rig.light_ramp * ramp / np.sqrt(2.0))[:, :, None]
        if rig.noise_sigma > 0:
            shape = x.shape[:2] + (1,) if rig.grey_noise else x.shape
            x = x + rng.normal(0.0, rig.noise_sigma, shape).astype(np.float32)
        img = np.clip(x + 0.5, 0, 255).astype(np.uint8)
    if rig.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, rig.jpeg_quality])
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
        if decoded is not None:
            img = decoded
    if n < s:
        img = cv2.resize(img, (s, s), interpolation=cv2.INTER_LINEAR)
    return img
