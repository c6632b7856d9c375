"""What a static camera shows without the animals: sampled frames, polarity, background, mask.

The steps (``--init auto`` and the static-camera proposals build on them):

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
4. Foreground of a frame: the polarity-flipped difference to the background,
   median-blurred, thresholded at the larger of a noise level (median + 8 MAD-sigmas) and a
   quarter of Otsu's threshold; then a morphological close to join body, wings and legs.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ..io.images import list_images, read_image

log = logging.getLogger(__name__)

#: Pixels per side of the working resolution (larger frames are downscaled for the search).
WORK_MAX_SIDE: int = 1280

#: Quantile of the first-pass background (animals made bright by the polarity flip).
_BG_QUANTILE: float = 10.0
#: Noise threshold multiplier on the MAD-based sigma of the difference image.
_NOISE_K: float = 8.0
#: Fraction of Otsu's threshold used as a lower bound of the threshold.
_OTSU_FRAC: float = 0.25


def to_gray(frame: np.ndarray) -> np.ndarray:
    """A BGR frame as grayscale (a gray frame is returned as it is)."""
    if frame.ndim == 3:
        return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    return frame


def _wanted(count: int, n: int, init_frame: int, name: str) -> list[int]:
    if not 0 <= init_frame < count:
        raise InputError(f"init frame {init_frame} is outside {name} (0..{count - 1})")
    wanted = sorted(set(np.linspace(0, count - 1, max(int(n), 2)).round().astype(int)))
    return sorted(set(wanted) | {int(init_frame)})


def _sample_folder(path: Path, n: int, init_frame: int) -> dict[int, np.ndarray]:
    """Sampled grayscale images of a folder (natural order); other sizes than the init
    image's are left out (a static camera's background needs one size)."""
    files = list_images(path)
    if not files:
        raise InputError(f"{path}: folder has no images")
    frames: dict[int, np.ndarray] = {}
    for idx in _wanted(len(files), n, init_frame, path.name):
        try:
            frames[idx] = to_gray(read_image(files[idx]))
        except InputError:
            continue  # an unreadable sample is left out; a missing init frame is reported
    if init_frame in frames:
        shape = frames[init_frame].shape
        other = [k for k, v in frames.items() if v.shape != shape]
        if other:
            log.info("auto-init: %d sampled image(s) of another size left out", len(other))
        frames = {k: v for k, v in frames.items() if v.shape == shape}
    return frames


def _sample_file(path: Path, n: int, init_frame: int) -> dict[int, np.ndarray]:
    """Sampled grayscale frames of a video file by frame number (as tracking numbers
    them: :func:`steptrack.io.frames.read_frames`)."""
    from ..io.frames import read_frames
    from ..io.video import VideoReader

    with VideoReader(path, prefetch=0) as r:
        count = r.frame_count
    if count <= 0:
        raise InputError(f"{path.name}: cannot tell the number of frames")
    frames = read_frames(path, _wanted(count, n, init_frame, path.name))
    return {k: to_gray(v) for k, v in frames.items()}


def sample_video_frames(
    video_path: str | Path, n: int, init_frame: int = 0
) -> tuple[np.ndarray, np.ndarray, float]:
    """Grayscale frames spread evenly over a video, plus the init frame.

    Args:
        video_path: video file or image folder (natural order, as ``steptrack track``).
        n: number of frames to sample across the whole video.
        init_frame: the frame the targets are wanted on.

    Returns:
        ``(stack (S, h, w) uint8, init (h, w) uint8, scale)`` at the working resolution,
        where ``scale`` maps original pixels to working pixels.

    Raises:
        InputError: when the video cannot be opened or read.
    """
    path = Path(video_path)
    if path.is_dir():
        frames = _sample_folder(path, n, init_frame)
    elif not path.is_file():
        raise InputError(f"video not found: {path}")
    else:
        frames = _sample_file(path, n, init_frame)
    if init_frame not in frames:
        raise InputError(f"cannot read frame {init_frame} of {path.name}")
    if len(frames) < 5:
        raise InputError(f"could read only {len(frames)} frames of {path.name}")
    scale = working_scale(frames[init_frame].shape)
    frames = {k: to_working(v, scale) for k, v in frames.items()}
    stack = np.stack([frames[k] for k in sorted(frames)])
    return stack, frames[init_frame], scale


def working_scale(shape: tuple[int, ...]) -> float:
    """original -> working pixels: frames are worked on at most :data:`WORK_MAX_SIDE` wide."""
    h, w = shape[:2]
    return min(1.0, WORK_MAX_SIDE / max(h, w))


def to_working(gray: np.ndarray, scale: float) -> np.ndarray:
    """A grey frame at the working resolution (area resampling)."""
    if scale >= 1.0:
        return gray
    h, w = gray.shape[:2]
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(gray, size, interpolation=cv2.INTER_AREA)


def _quantile(sorted_stack: np.ndarray, q: float) -> np.ndarray:
    """Per-pixel q-th percentile (nearest rank) of a stack sorted along axis 0."""
    i = int(round(q / 100.0 * (sorted_stack.shape[0] - 1)))
    return sorted_stack[i].astype(np.float32)


def estimate_polarity(
    stack: np.ndarray, min_excursion: float = 15.0, sorted_stack: np.ndarray | None = None
) -> int:
    """+1 when animals are brighter than the background, -1 when darker (see module doc)."""
    ss = np.sort(stack, axis=0) if sorted_stack is None else sorted_stack
    q05, q50, q95 = (_quantile(ss, q) for q in (5, 50, 95))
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


def _hist_median(hist: np.ndarray) -> int:
    c = np.cumsum(hist)
    return int(np.searchsorted(c, c[-1] / 2.0))


def _threshold(diff: np.ndarray) -> float:
    """Foreground threshold of a uint8 difference image (see module doc)."""
    hist = np.bincount(diff.ravel(), minlength=256).astype(np.float64)
    med = _hist_median(hist)
    dev = np.bincount(np.abs(np.arange(256) - med), weights=hist, minlength=256)
    sigma = max(1.4826 * _hist_median(dev), 1.0)
    otsu, _ = cv2.threshold(diff, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return max(med + _NOISE_K * sigma, _OTSU_FRAC * float(otsu))


def estimate_background(
    stack: np.ndarray, polarity: int, sorted_stack: np.ndarray | None = None
) -> np.ndarray:
    """Background of the polarity-flipped samples, robust to resting animals (float32)."""
    a = _flip(stack, polarity)
    ss = np.sort(stack, axis=0) if sorted_stack is None else sorted_stack
    if polarity > 0:
        first = _quantile(ss, _BG_QUANTILE)
    else:  # the low quantile of 255 - x is 255 - the high quantile of x
        first = 255.0 - _quantile(ss, 100.0 - _BG_QUANTILE)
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
