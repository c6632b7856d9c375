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
   median-blurred, thresholded at the larger of a noise level (median + 8 MAD-sigmas) and a
   quarter of Otsu's threshold; then a morphological close to join body, wings and legs.
5. Connected components, filtered by plausibility (not specks, not a quarter of the
   frame) and ranked by area; the N largest are the targets. Each blob's box is that of
   its body and nearby appendages: an opening sized to the blob finds the body, and blob
   pixels within half a body size of it are kept, so legs and wings count but a tail or a
   tether does not stretch the box. When fewer than N blobs show, blobs of at least 1.6
   times the typical single-animal area (the median blob area of sampled frames that show
   exactly N blobs) are split by k-means on their pixels (touching animals).
6. Blob boxes -> keypoint-extent boxes: the blob box is scaled about its centre by
   :data:`BLOB_TO_KEYPOINT_SCALE` (measured on the fly data: the blob box with legs and
   wings is about the extent of the keypoints) and then padded by the box rule (10% of the
   extent, at least 8 px, per side) like training labels.

Limits: the camera must be static and the animals must differ from the background in
brightness; an animal that never moves in the sampled frames is part of the background.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError
from .geometry import box_from_keypoints, box_iou, xyxy_to_xywh
from .spec import BoxRule

log = logging.getLogger(__name__)

#: Blob box -> tight keypoint-extent box, as one scale of width and height about the blob
#: centre (the box rule's padding is applied after it). MEASURED with
#: :func:`measure_blob_scale` on the fly video (20190128_113421.120s.mp4, bright flies with
#: legs and wings, 13 keypoints up to the leg tips): training frames 0-2399, every 20th,
#: 224 fly instances (112 frames; frames where the flies touch skipped) against the
#: unpadded keypoint extent of the .slp labels gave a geometric-mean extent/blob ratio of
#: 0.957 over widths and heights (log-sd 0.070): the blob, legs and wing tips included,
#: is about the keypoint extent. Animals whose keypoints stop short of the blob (a mouse's
#: tail base vs. its tail) get boxes somewhat too large.
BLOB_TO_KEYPOINT_SCALE: float = 0.957

#: Pixels per side of the working resolution (larger frames are downscaled for the search).
WORK_MAX_SIDE: int = 1280

#: Quantile of the first-pass background (animals made bright by the polarity flip).
_BG_QUANTILE: float = 10.0
#: Noise threshold multiplier on the MAD-based sigma of the difference image.
_NOISE_K: float = 8.0
#: Fraction of Otsu's threshold used as a lower bound of the threshold.
_OTSU_FRAC: float = 0.25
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


def _gray(frame: np.ndarray) -> np.ndarray:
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
    from .io.video import list_images

    files = list_images(path)
    if not files:
        raise InputError(f"{path}: folder has no images")
    frames: dict[int, np.ndarray] = {}
    for idx in _wanted(len(files), n, init_frame, path.name):
        img = _read_image(files[idx])
        if img is not None:
            frames[idx] = _gray(img)
    if init_frame in frames:
        shape = frames[init_frame].shape
        other = [k for k, v in frames.items() if v.shape != shape]
        if other:
            log.info("auto-init: %d sampled image(s) of another size left out", len(other))
        frames = {k: v for k, v in frames.items() if v.shape == shape}
    return frames


def _read_image(p: Path) -> np.ndarray | None:
    try:
        buf = np.fromfile(str(p), dtype=np.uint8)
    except OSError:
        return None
    return cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None


def _sample_file(path: Path, n: int, init_frame: int) -> dict[int, np.ndarray]:
    """Sampled grayscale frames of a video file by frame index."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"cannot open video {path}")
    try:
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if count <= 0:
            raise InputError(f"{path.name}: cannot tell the number of frames")
        wanted = _wanted(count, n, init_frame, path.name)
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
    return frames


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
    h, w = frames[init_frame].shape
    scale = min(1.0, WORK_MAX_SIDE / max(h, w))
    if scale < 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        frames = {k: cv2.resize(v, size, interpolation=cv2.INTER_AREA) for k, v in frames.items()}
    stack = np.stack([frames[k] for k in sorted(frames)])
    return stack, frames[init_frame], scale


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


@dataclass
class Scene:
    """What the video sampling learned: working-resolution background and polarity."""

    background: np.ndarray
    polarity: int
    scale: float
    stack: np.ndarray


def learn_scene(video_path: str | Path, init_frame: int = 0, sample_frames: int = 60) -> Scene:
    """Sample a video and estimate its polarity and background (steps 1-3)."""
    stack, _, scale = sample_video_frames(video_path, sample_frames, init_frame)
    ss = np.sort(stack, axis=0)
    polarity = estimate_polarity(stack, sorted_stack=ss)
    return Scene(estimate_background(stack, polarity, ss), polarity, scale, stack)


def blobs_in_frame(scene: Scene, frame: np.ndarray, n_targets: int) -> list[Blob]:
    """Animal blobs of one frame (BGR or gray, original size) in original pixels."""
    g = _gray(frame)
    if scene.scale != 1.0:
        h, w = scene.background.shape
        g = cv2.resize(g, (w, h), interpolation=cv2.INTER_AREA)
    mask = foreground_mask(g, scene.background, scene.polarity)
    blobs = find_blobs(mask, n_targets)
    if len(blobs) < n_targets and n_targets > 1:
        typical = typical_blob_area(scene.stack, scene.background, scene.polarity, n_targets)
        blobs = find_blobs(mask, n_targets, typical)
    s = scene.scale
    if s != 1.0:
        blobs = [Blob(b.box_xyxy / s, b.area / s**2, b.centroid / s, b.pixels / s) for b in blobs]
    return blobs


def detect_blobs(
    video_path: str | Path, n_targets: int, init_frame: int = 0, sample_frames: int = 60
) -> list[Blob]:
    """Animal blobs on the init frame, in original pixels, largest first."""
    scene = learn_scene(video_path, init_frame, sample_frames)
    frame = _read_frame(video_path, init_frame)
    blobs = blobs_in_frame(scene, frame, n_targets)
    log.info(
        "auto-init: animals %s than the background, %d blob(s) on frame %d (areas %s)",
        "brighter" if scene.polarity > 0 else "darker",
        len(blobs),
        init_frame,
        [round(b.area) for b in blobs[:8]],
    )
    return blobs


def _read_frame(video_path: str | Path, index: int) -> np.ndarray:
    if Path(video_path).is_dir():
        from .io.video import read_frame

        return read_frame(video_path, index)
    cap = cv2.VideoCapture(str(video_path))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, int(index))
        ok, img = cap.read()
    finally:
        cap.release()
    if not ok or img is None:
        raise InputError(f"cannot read frame {index} of {Path(video_path).name}")
    return img


def measure_blob_scale(
    video_path: str | Path,
    keypoints: Mapping[int, np.ndarray],
    sample_frames: int = 60,
) -> tuple[float, float, int]:
    """Fit :data:`BLOB_TO_KEYPOINT_SCALE` from labelled frames of a video.

    Each labelled instance is matched to the blob whose box overlaps its tight keypoint
    extent most (frames whose blob count differs from the instance count, e.g. touching
    animals, are skipped, as are matches with IoU < 0.3); the scale is the geometric mean of
    extent / blob over widths and heights.

    Args:
        video_path: the video.
        keypoints: frame index -> ``(N, K, 2)`` keypoints of the animals in that frame.
        sample_frames: frames sampled for the background.

    Returns:
        ``(scale, log_sd, n_instances)``; the log-sd is the spread of the log ratios.
    """
    scene = learn_scene(video_path, min(keypoints), sample_frames)
    logs: list[float] = []
    n_inst = 0
    cap = cv2.VideoCapture(str(video_path))
    try:
        for f in sorted(keypoints):
            kp = np.asarray(keypoints[f], dtype=np.float64)
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(f))
            ok, img = cap.read()
            if not ok:
                continue
            blobs = blobs_in_frame(scene, img, 0)  # no splitting
            if len(blobs) != len(kp):
                continue
            for inst in kp:
                ext = box_from_keypoints(inst, 0.0, 0.0)
                if not np.all(np.isfinite(ext)):
                    continue
                ious = [float(box_iou(b.box_xyxy, ext)) for b in blobs]
                j = int(np.argmax(ious))
                if ious[j] < 0.3:
                    continue
                b = blobs[j].box_xyxy
                ratio = (ext[2:] - ext[:2]) / np.maximum(b[2:] - b[:2], 1e-6)
                logs.extend(np.log(ratio).tolist())
                n_inst += 1
    finally:
        cap.release()
    if not logs:
        raise InputError("no labelled instance matched a blob")
    v = np.asarray(logs)
    return float(np.exp(v.mean())), float(v.std()), n_inst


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
    blobs = detect_blobs(video_path, n_targets, init_frame, sample_frames)
    if len(blobs) < n_targets:
        raise InputError(
            f"auto-init found {len(blobs)} animal(s) on frame {init_frame}, not {n_targets}: "
            "draw the boxes (--boxes) or try another --init-frame"
        )
    boxes = np.stack([blob_to_box(b.box_xyxy, box_rule) for b in blobs[:n_targets]])
    return xyxy_to_xywh(boxes)
