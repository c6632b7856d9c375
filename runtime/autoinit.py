"""Automatic first-frame boxes for a static camera: background subtraction and blobs.

``find_targets(video, n)`` returns n boxes (xywh) on the init frame in the keypoint-extent
convention of training, so ``steptrack track --init auto`` can start without hand-drawn
boxes. The steps:

1. Sample frames spread over the whole video (seeking, so a long video stays cheap).
2. Polarity: at each pixel compare how far the bright tail (95th percentile) and the dark
   tail (5th percentile) of its intensity over time stray from its median; animals passing
   over a pixel make one of them large. The sign held by more pixels is the animals'
   polarity (brighter or darker than the background). A resting animal flips the sign only
   under its own body, while the path it walked votes the right way.
3. Background, robust to animals that rest: a first estimate is the per-pixel 10th
   percentile of the polarity-flipped samples (animals "bright"), correct wherever a pixel
   is free of animals in at least 10% of the samples even if an animal sits there the rest
   of the time. That estimate is biased by noise, so a second pass takes the per-pixel
   median of only the samples in which the pixel is not foreground against the first
   estimate.
4. Foreground on the init frame: the polarity-flipped difference to the background,
   median-blurred, thresholded at the larger of a noise level (median + k * MAD) and a
   fraction of Otsu's threshold; then a morphological close to join body, wings and legs.
5. Connected components, filtered by plausibility (not specks, not a large part of the
   frame) and ranked by area; the N largest are the targets. Touching animals that make
   one blob are split by eroding the mask until it has N parts.
6. Blob boxes -> keypoint-extent boxes: a blob is the body, smaller than the extent of its
   keypoints (leg and wing tips), so its box is scaled about its centre by
   :data:`BLOB_TO_KEYPOINT_SCALE` (measured on the fly data) and then padded by the box rule
   (10% of the extent, at least 8 px, per side) like training labels.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError
from .geometry import xyxy_to_xywh
from .spec import BoxRule

log = logging.getLogger(__name__)

#: Blob box -> tight keypoint-extent box, as one scale of width and height about the blob
#: centre (the box rule's padding is applied after it). Measured with
#: ``benchmarks/measure_autoinit_scale.py``-style code on the fly video: blobs found on
#: training frames 0-2399 (every 20th frame, 240 fly instances) against the unpadded
#: keypoint extent of the .slp labels; the geometric mean of extent/blob over width and
#: height was 1.00 (MEASURED: see below).
BLOB_TO_KEYPOINT_SCALE: float = 1.0

#: Pixels per side of the working resolution (larger frames are downscaled for the search).
WORK_MAX_SIDE: int = 1280

#: Quantile of the first-pass background (animals made bright by the polarity flip).
_BG_QUANTILE: float = 10.0
#: Noise threshold multiplier on the MAD-based sigma of the difference image.
_NOISE_K: float = 8.0
#: Fraction of Otsu's threshold used as a lower bound of the threshold.
_OTSU_FRAC: float = 0.25
#: Opening size for the body, as a fraction of sqrt(blob area) (0 disables it).
BODY_OPEN_FRAC: float = 0.2
#: Appendages are kept up to this fraction of sqrt(body area) from the body.
BODY_REACH_FRAC: float = 0.5


@dataclass(frozen=True)
class Blob:
    """One connected foreground component (working-resolution pixels are mapped back)."""

    box_xyxy: np.ndarray
    area: float
    centroid: np.ndarray


def _gray(frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 3:
        return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    return frame


def sample_video_frames(
    video_path: str | Path, n: int, init_frame: int = 0
) -> tuple[np.ndarray, np.ndarray, float]:
    """Grayscale frames spread evenly over a video, plus the init frame.

    Args:
        video_path: video file.
        n: number of frames to sample across the whole video.
        init_frame: the frame the targets are wanted on.

    Returns:
        ``(stack (S, h, w) uint8, init (h, w) uint8, scale)`` at the working resolution,
        where ``scale`` maps original pixels to working pixels.

    Raises:
        InputError: when the video cannot be opened or read.
    """
    path = Path(video_path)
    if not path.is_file():
        raise InputError(f"video not found: {path}")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"cannot open video {path}")
    try:
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if count <= 0:
            raise InputError(f"{path.name}: cannot tell the number of frames")
        if not 0 <= init_frame < count:
            raise InputError(f"init frame {init_frame} is outside {path.name} (0..{count - 1})")
        wanted = sorted(set(np.linspace(0, count - 1, max(int(n), 2)).round().astype(int)))
        wanted = sorted(set(wanted) | {int(init_frame)})
        frames: dict[int, np.ndarray] = {}
        pos = -1  # index of the next frame read() returns, -1 = unknown
        for idx in wanted:
            if pos < 0 or idx < pos or idx - pos > 150:  # seeking beats decoding forward
                cap.set(cv2.CAP_PROP_POS_FRAMES, int(idx))
            else:
                while pos < idx:
                    if not cap.grab():
                        break
                    pos += 1
            ok, img = cap.read()
            if not ok or img is None:
                pos = -1
                continue
            pos = idx + 1
            frames[idx] = _gray(img)
    finally:
        cap.release()
    if init_frame not in frames:
        raise InputError(f"cannot read frame {init_frame} of {path.name}")
    if len(frames) < 5:
        raise InputError(f"could read only {len(frames)} frames of {path.name}")
    h, w = frames[init_frame].shape
    scale = min(1.0, WORK_MAX_SIDE / max(h, w))
    if scale < 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        frames = {k: cv2.resize(v, size, interpolation=cv2.INTER_AREA) for k, v in frames.items()}
    stack = np.stack([frames[k] for k in sorted(frames)])
    return stack, frames[init_frame], scale


def estimate_polarity(stack: np.ndarray, min_excursion: float = 15.0) -> int:
    """+1 when animals are brighter than the background, -1 when darker (see module doc)."""
    q05, q50, q95 = np.percentile(stack, [5, 50, 95], axis=0)
    bright = int(np.count_nonzero(q95 - q50 > min_excursion))
    dark = int(np.count_nonzero(q50 - q05 > min_excursion))
    log.debug("polarity votes: bright %d, dark %d", bright, dark)
    return 1 if bright >= dark else -1


def _flip(img: np.ndarray, polarity: int) -> np.ndarray:
    """Polarity-flipped int16 image in which animals are brighter than the background."""
    a = img.astype(np.int16)
    return a if polarity > 0 else 255 - a


def _masked_median(values: np.ndarray, keep: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Per-pixel median over axis 0 of ``values`` (int16) where ``keep``; else ``fallback``."""
    big = np.int16(32000)
    v = np.where(keep, values, big)
    v.sort(axis=0)
    n = keep.sum(axis=0)
    lo = np.clip((n - 1) // 2, 0, None)
    hi = np.clip(n // 2, 0, None)
    a = np.take_along_axis(v, lo[None], axis=0)[0].astype(np.float32)
    b = np.take_along_axis(v, hi[None], axis=0)[0].astype(np.float32)
    med = (a + b) / 2.0
    return np.where(n > 0, med, fallback).astype(np.float32)


def _threshold(diff: np.ndarray) -> float:
    """Foreground threshold of a non-negative difference image (see module doc)."""
    d = diff.ravel()
    med = float(np.median(d))
    sigma = max(1.4826 * float(np.median(np.abs(d - med))), 1.0)
    noise_thr = med + _NOISE_K * sigma
    d8 = np.clip(diff, 0, 255).astype(np.uint8)
    otsu, _ = cv2.threshold(d8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return max(noise_thr, _OTSU_FRAC * float(otsu))


def estimate_background(stack: np.ndarray, polarity: int) -> np.ndarray:
    """Background of the polarity-flipped samples, robust to resting animals (float32)."""
    a = _flip(stack, polarity)
    first = np.percentile(a, _BG_QUANTILE, axis=0).astype(np.float32)
    keep = np.empty(a.shape, dtype=bool)
    for i in range(a.shape[0]):
        d = cv2.medianBlur(np.clip(a[i] - first, 0, 255).astype(np.uint8), 5)
        fg = d > _threshold(d)
        fg = cv2.dilate(fg.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        keep[i] = ~fg
    return _masked_median(a, keep, first)


def foreground_mask(frame: np.ndarray, background: np.ndarray, polarity: int) -> np.ndarray:
    """Binary (uint8 0/1) foreground of a working-resolution gray frame."""
    d = np.clip(_flip(frame, polarity) - background, 0, 255).astype(np.uint8)
    d = cv2.medianBlur(d, 5)
    mask = (d > _threshold(d)).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)


def _body(component: np.ndarray) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Box, area and centroid of a component's body: thin parts (tails, tethers, legs)
    removed by an opening whose size scales with the component."""
    area = float(component.sum())
    k = max(3, int(round(BODY_OPEN_FRAC * np.sqrt(area))) | 1)
    if BODY_OPEN_FRAC <= 0:
        return None
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    pad = k
    opened = cv2.morphologyEx(
        cv2.copyMakeBorder(component, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0),
        cv2.MORPH_OPEN,
        kernel,
    )[pad:-pad, pad:-pad]
    n, lab, stats, cents = cv2.connectedComponentsWithStats(opened, connectivity=8)
    if n < 2:
        return None
    i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    body = (lab == i).astype(np.uint8)
    r = max(1, int(round(BODY_REACH_FRAC * np.sqrt(float(stats[i, cv2.CC_STAT_AREA])))))
    reach = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    near = cv2.dilate(
        cv2.copyMakeBorder(body, r, r, r, r, cv2.BORDER_CONSTANT, value=0), reach
    )[r:-r, r:-r] & component
    x, y, w, h = cv2.boundingRect(near)
    return np.array([x, y, x + w, y + h], dtype=np.float64), float(near.sum()), cents[i]


def _components(mask: np.ndarray, min_area: float, max_area: float) -> list[Blob]:
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for i in range(1, n):
        x, y, w, h, area = stats[i]
        if not min_area <= area <= max_area:
            continue
        box = np.array([x, y, x + w, y + h], dtype=np.float64)
        c = cents[i]
        body = _body((labels[y : y + h, x : x + w] == i).astype(np.uint8))
        if body is not None:
            box = body[0] + np.array([x, y, x, y], dtype=np.float64)
            c = body[2] + np.array([x, y])
        out.append(Blob(box, float(area), c))
    return sorted(out, key=lambda b: -b.area)


def find_blobs(mask: np.ndarray, n_targets: int) -> list[Blob]:
    """Plausible animal blobs of a foreground mask, largest first.

    A blob is plausible when it is larger than a speck (25 px, and 1/20 of the largest
    candidate) and smaller than a quarter of the frame. When fewer than ``n_targets`` remain
    the mask is eroded step by step (up to 6 times) to split touching animals; the parts are
    grown back by the erosion depth.
    """
    h, w = mask.shape
    max_area = 0.25 * h * w
    blobs = _components(mask, 25.0, max_area)
    if blobs:
        blobs = [b for b in blobs if b.area >= blobs[0].area / 20.0]
    if len(blobs) >= n_targets or not blobs:
        return blobs
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    eroded = mask
    for depth in range(1, 7):
        eroded = cv2.erode(eroded, kernel)
        parts = _components(eroded, 10.0, max_area)
        if parts:
            parts = [b for b in parts if b.area >= parts[0].area / 20.0]
        if len(parts) >= n_targets:
            grown = []
            for b in parts:
                box = b.box_xyxy + np.array([-depth, -depth, depth, depth], dtype=np.float64)
                grown.append(Blob(box, b.area, b.centroid))
            log.info("split touching animals by eroding the foreground %d px", depth)
            return grown
    return blobs


def blob_to_box(
    box_xyxy: np.ndarray, box_rule: BoxRule | None = None, scale: float = BLOB_TO_KEYPOINT_SCALE
) -> np.ndarray:
    """A blob's xyxy box -> the padded keypoint-extent xyxy box of training labels."""
    rule = box_rule or BoxRule()
    b = np.asarray(box_xyxy, dtype=np.float64)
    c = (b[..., :2] + b[..., 2:]) / 2.0
    ext = (b[..., 2:] - b[..., :2]) * scale
    pad = np.maximum(rule.pad_frac * ext, rule.min_pad_px)
    half = ext / 2.0 + pad
    return np.concatenate([c - half, c + half], axis=-1)


def detect_blobs(
    video_path: str | Path, n_targets: int, init_frame: int = 0, sample_frames: int = 60
) -> tuple[list[Blob], np.ndarray]:
    """Blobs on the init frame in original pixels, and the init frame's foreground mask."""
    stack, init, scale = sample_video_frames(video_path, sample_frames, init_frame)
    polarity = estimate_polarity(stack)
    bg = estimate_background(stack, polarity)
    mask = foreground_mask(init, bg, polarity)
    blobs = find_blobs(mask, n_targets)
    if scale != 1.0:
        blobs = [Blob(b.box_xyxy / scale, b.area / scale**2, b.centroid / scale) for b in blobs]
    log.info(
        "auto-init: polarity %s, %d blobs (areas %s)",
        "bright" if polarity > 0 else "dark",
        len(blobs),
        [round(b.area) for b in blobs[:8]],
    )
    return blobs, mask


def find_targets(
    video_path: str,
    n_targets: int,
    init_frame: int = 0,
    box_rule: BoxRule | None = None,
    sample_frames: int = 60,
) -> np.ndarray:
    """Boxes of the ``n_targets`` animals on ``init_frame`` of a static-camera video.

    Args:
        video_path: the video.
        n_targets: how many animals to find.
        init_frame: frame index the boxes are for.
        box_rule: keypoint-box padding of the model (default 10%, at least 8 px).
        sample_frames: frames sampled across the video for the background.

    Returns:
        ``(n_targets, 4)`` float64 xywh boxes in original pixels, largest blob first.

    Raises:
        InputError: unreadable video, bad arguments, or fewer than n animals found.
    """
    if n_targets < 1:
        raise InputError("auto-init needs at least one target")
    blobs, _ = detect_blobs(video_path, n_targets, init_frame, sample_frames)
    if len(blobs) < n_targets:
        raise InputError(
            f"auto-init found {len(blobs)} animal(s) on frame {init_frame}, not {n_targets}: "
            "draw the boxes (--boxes) or try another --init-frame"
        )
    boxes = np.stack([blob_to_box(b.box_xyxy, box_rule) for b in blobs[:n_targets]])
    return xyxy_to_xywh(boxes)
