"""Animal blobs of a foreground mask and their boxes in the keypoint-extent convention.

Connected components of the mask are filtered by plausibility (not specks, not a quarter of
the frame) and ranked by area. Each blob's box is that of its body and nearby appendages:
an opening sized to the blob finds the body, and blob pixels within half a body size of it
are kept, so legs and wings count but a tail or a tether does not stretch the box. When
fewer blobs show than animals are wanted, blobs of at least 1.6 times the typical
single-animal area (the median blob area of sampled frames that show exactly that many
blobs) are split by k-means on their pixels (touching animals).

A blob box becomes a keypoint-extent box by scaling it about its centre by
:data:`BLOB_TO_KEYPOINT_SCALE` and padding it by the box rule (10% of the extent, at least
8 px, per side) like training labels.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from ..model.spec import BoxRule
from .background import foreground_mask

log = logging.getLogger(__name__)

#: Blob box -> tight keypoint-extent box, as one scale of width and height about the blob
#: centre (the box rule's padding is applied after it). MEASURED with
#: :func:`steptrack.autoinit.targets.measure_blob_scale` on the fly video
#: (20190128_113421.120s.mp4, bright flies with legs and wings, 13 keypoints up to the leg
#: tips): training frames 0-2399, every 20th, 224 fly instances (112 frames; frames where
#: the flies touch skipped) against the unpadded keypoint extent of the .slp labels gave a
#: geometric-mean extent/blob ratio of 0.957 over widths and heights (log-sd 0.070): the
#: blob, legs and wing tips included, is about the keypoint extent. Animals whose keypoints
#: stop short of the blob (a mouse's tail base vs. its tail) get boxes somewhat too large.
BLOB_TO_KEYPOINT_SCALE: float = 0.957

#: Opening size for the body, as a fraction of sqrt(blob area) (0 disables it).
BODY_OPEN_FRAC: float = 0.3
#: Appendages are kept up to this fraction of sqrt(body area) from the body.
BODY_REACH_FRAC: float = 0.5


@dataclass(frozen=True)
class Blob:
    """One connected foreground component (working-resolution pixels are mapped back)."""

    box_xyxy: np.ndarray
    area: float
    centroid: np.ndarray
    pixels: np.ndarray  # (M, 2) x, y of the component's pixels


def _body(component: np.ndarray) -> np.ndarray | None:
    """Box (xyxy, component pixels) of a component's body and the appendages near it.

    An opening of size ``BODY_OPEN_FRAC * sqrt(area)`` finds the body (the largest part that
    survives); component pixels within ``BODY_REACH_FRAC * sqrt(body area)`` of it are kept,
    so legs and wings stay while long thin parts (tails, tethers) are cut. None when the
    opening leaves nothing (a thin blob) or is disabled.
    """
    if BODY_OPEN_FRAC <= 0:
        return None
    area = float(component.sum())
    k = max(3, int(round(BODY_OPEN_FRAC * np.sqrt(area))) | 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    padded = cv2.copyMakeBorder(component, k, k, k, k, cv2.BORDER_CONSTANT, value=0)
    opened = cv2.morphologyEx(padded, cv2.MORPH_OPEN, kernel)[k:-k, k:-k]
    n, lab, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    if n < 2:
        return None
    i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    body = (lab == i).astype(np.uint8)
    r = max(1, int(round(BODY_REACH_FRAC * np.sqrt(float(stats[i, cv2.CC_STAT_AREA])))))
    reach = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    grown = cv2.dilate(cv2.copyMakeBorder(body, r, r, r, r, cv2.BORDER_CONSTANT, value=0), reach)
    x, y, w, h = cv2.boundingRect(grown[r:-r, r:-r] & component)
    return np.array([x, y, x + w, y + h], dtype=np.float64)


def _blob(pixels_xy: np.ndarray, component: np.ndarray | None, origin: np.ndarray) -> Blob:
    """A Blob from its pixel coordinates (and its cropped mask, for the body box)."""
    lo, hi = pixels_xy.min(axis=0), pixels_xy.max(axis=0) + 1
    box = np.concatenate([lo, hi]).astype(np.float64)
    if component is not None:
        body = _body(component)
        if body is not None:
            box = body + np.concatenate([origin, origin])
    return Blob(box, float(len(pixels_xy)), pixels_xy.mean(axis=0), pixels_xy)


def _components(mask: np.ndarray) -> list[Blob]:
    """Plausible blobs of a mask, largest first (see :func:`find_blobs`)."""
    h, w = mask.shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep = [i for i in range(1, n) if 25 <= stats[i, cv2.CC_STAT_AREA] <= 0.25 * h * w]
    if not keep:
        return []
    largest = max(stats[i, cv2.CC_STAT_AREA] for i in keep)
    out = []
    for i in keep:
        if stats[i, cv2.CC_STAT_AREA] < largest / 20.0:
            continue
        x, y, bw, bh = stats[i, :4]
        comp = (labels[y : y + bh, x : x + bw] == i).astype(np.uint8)
        ys, xs = np.nonzero(comp)
        pix = np.stack([xs + x, ys + y], axis=1)
        out.append(_blob(pix, comp, np.array([x, y])))
    return sorted(out, key=lambda b: -b.area)


def find_blobs(mask: np.ndarray, n_targets: int, typical_area: float | None = None) -> list[Blob]:
    """Plausible animal blobs of a foreground mask (working pixels), largest first.

    A blob is plausible when it is larger than a speck (25 px, and 1/20 of the largest
    candidate) and smaller than a quarter of the frame. When fewer than ``n_targets`` are
    found and ``typical_area`` (one animal's blob area) is known, blobs of at least 1.6
    typical areas are taken to be touching animals and split by k-means on their pixel
    coordinates into ``round(area / typical_area)`` parts (never more than are missing).
    """
    blobs = _components(mask)
    if not typical_area:
        return blobs
    while len(blobs) < n_targets:
        big = max(blobs, key=lambda b: b.area, default=None)
        if big is None or big.area < 1.6 * typical_area:
            break
        k = int(min(max(round(big.area / typical_area), 2), n_targets - len(blobs) + 1))
        pts = big.pixels.astype(np.float32)
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.5)
        cv2.setRNGSeed(0)
        _, lab, _ = cv2.kmeans(pts, k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
        lab = lab.ravel()
        parts = [_blob(big.pixels[lab == j], None, np.zeros(2)) for j in range(k)]
        blobs = sorted([b for b in blobs if b is not big] + parts, key=lambda b: -b.area)
        log.info(
            "auto-init: split a blob of %.1f animals' area into %d", big.area / typical_area, k
        )
    return blobs


def typical_blob_area(
    stack: np.ndarray, background: np.ndarray, polarity: int, n_targets: int
) -> float | None:
    """Median blob area over the sampled frames in which exactly ``n_targets`` blobs show."""
    areas: list[float] = []
    for img in stack:
        blobs = _components(foreground_mask(img, background, polarity))
        if len(blobs) == n_targets:
            areas.extend(b.area for b in blobs)
    return float(np.median(areas)) if areas else None


def blob_to_box(
    box_xyxy: np.ndarray, box_rule: BoxRule | None = None, scale: float = BLOB_TO_KEYPOINT_SCALE
) -> np.ndarray:
    """A blob's xyxy box -> the padded keypoint-extent xyxy box of training labels.

    The blob box is scaled by ``scale`` about its centre (the estimated tight keypoint
    extent), then each side grows by ``max(pad_frac * extent, min_pad_px)`` as in
    :func:`steptrack.geometry.box_from_keypoints`.
    """
    rule = box_rule or BoxRule()
    b = np.asarray(box_xyxy, dtype=np.float64)
    c = (b[..., :2] + b[..., 2:]) / 2.0
    ext = (b[..., 2:] - b[..., :2]) * scale
    pad = np.maximum(rule.pad_frac * ext, rule.min_pad_px)
    half = ext / 2.0 + pad
    return np.concatenate([c - half, c + half], axis=-1)
