"""No work where nothing changed: a per-target change test that lets a still target reuse
the outputs of its last fully computed frame (docs/tracking.md, "Still targets").

A target's :class:`Reference` is the crop of its last fully computed frame: where it was
cut, a small grey thumbnail of its pixels (block means, :func:`thumbnail`) and its row of
the frame-graph outputs. On the next frames the same region is cut again and compared with
it (:func:`difference`): the largest cell difference (:func:`change_level`, the animal or
its surroundings moving) against the video's own noise level, the typical difference of
static background (:func:`background_level`, the median cell: most of a crop is
background), followed slowly across frames by :func:`update_noise`. When the change stays
within ``threshold`` times the noise, the reference's outputs stand in for the frame graph
(:func:`still`), unless a rule of :func:`may_reuse` forbids it. Everything here is pure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import Crop, box_iou, warp_crop

__all__ = [
    "NOISE_FLOOR",
    "NOISE_RATE",
    "THUMB_SIDE",
    "Reference",
    "background_level",
    "change_level",
    "crop_box",
    "crops_overlap",
    "difference",
    "may_reuse",
    "splice",
    "still",
    "thumbnail",
    "update_noise",
]

THUMB_SIDE = 24  # thumbnail cells per side: 8x8-pixel blocks of a 192-pixel crop
NOISE_FLOOR = 1.0  # grey levels: the least noise assumed (a video's static background may
# be bit-exact from frame to frame: MPEG-4 skips unchanged blocks; one grey level is a uint8 step)
NOISE_RATE = 0.05  # weight of one frame's background sample in the running noise level


@dataclass(frozen=True, eq=False)
class Reference:
    """A target's last fully computed frame, whose outputs a still frame may reuse.

    Attributes:
        crop: where that frame's crop was cut (a reused frame decodes on it again).
        thumb: (THUMB_SIDE, THUMB_SIDE) float32 grey block means of its pixels.
        outputs: its row of every frame-graph output (no batch axis).
        box_score, kp_scores: its decoding's scores (for the memory-update rule).
        reuses: consecutive frames that have reused it so far.
    """

    crop: Crop
    thumb: np.ndarray
    outputs: Mapping[str, np.ndarray]
    box_score: float
    kp_scores: np.ndarray
    reuses: int = 0


def thumbnail(pixels: np.ndarray, side: int = THUMB_SIDE) -> np.ndarray:
    """(side, side) float32 grey (BGR weighted as OpenCV does) block means of a crop's
    (S, S[, 3]) pixels."""
    p = np.asarray(pixels, dtype=np.float32)
    grey = cv2.cvtColor(p, cv2.COLOR_BGR2GRAY) if p.ndim == 3 else p
    return cv2.resize(grey, (side, side), interpolation=cv2.INTER_AREA)


def crop_thumbnail(
    frame: np.ndarray, crop: Crop, border: float | tuple[float, ...], side: int = THUMB_SIDE
) -> np.ndarray:
    """The :func:`thumbnail` of ``crop`` cut from ``frame`` as the frame graph would see it."""
    return thumbnail(warp_crop(frame, crop, border), side)


def difference(now: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per-cell absolute difference of two thumbnails of one region."""
    return np.abs(np.asarray(now, np.float32) - np.asarray(ref, np.float32))


def change_level(diff: np.ndarray) -> float:
    """How much the region changed: its largest cell difference (a leg moving is a few cells)."""
    return float(np.max(diff)) if diff.size else 0.0


def background_level(diff: np.ndarray) -> float:
    """The difference of static background in the region: its median cell (the animal and
    anything moving cover fewer than half the cells of a crop)."""
    return float(np.median(diff)) if diff.size else 0.0


def update_noise(
    noise: float | None, sample: float, rate: float = NOISE_RATE, floor: float = NOISE_FLOOR
) -> float:
    """The running noise level after one frame's background ``sample``.

    The first sample starts it; later ones move it by ``rate`` of the difference, a sample
    counting at most twice the current level (a flash or a camera knock moves it little).
    Never below ``floor``.
    """
    s = max(float(sample), 0.0)
    if noise is None:
        return max(s, floor)
    s = min(s, 2.0 * noise)
    return max(floor, noise + rate * (s - noise))


def still(change: float, noise: float | None, threshold: float) -> bool:
    """The change test: the region changed no more than ``threshold`` times the noise level
    (none measured yet: not still)."""
    if noise is None or threshold <= 0:
        return False
    return change <= threshold * max(noise, NOISE_FLOOR)


def may_reuse(
    *,
    has_reference: bool,
    reuses: int,
    max_reuses: int,
    lost: bool,
    overlaps: bool,
    update_due: bool,
) -> bool:
    """The rules before the change test: a target reuses only with a reference (its last
    computed frame was tracked, not re-acquired, without a memory update or contact), not
    lost, its crop overlapping no other target's (no close contact), no memory update due
    on this frame, and fewer than ``max_reuses`` frames reused since it was computed."""
    return has_reference and not lost and not overlaps and not update_due and reuses < max_reuses


def crop_box(crop: Crop) -> np.ndarray:
    """(4,) the image xyxy box a crop covers."""
    x0, y0 = crop.origin
    side = crop.size / crop.scale
    return np.array([x0, y0, x0 + side, y0 + side], dtype=np.float64)


def crops_overlap(boxes: Sequence[Sequence[np.ndarray]]) -> list[bool]:
    """Per target: does any of its image boxes (``boxes[i]``: its crops) overlap any box of
    another target."""
    n = len(boxes)
    flat = [(i, np.asarray(b, np.float64)) for i in range(n) for b in boxes[i]]
    out = [False] * n
    if n < 2:
        return out
    arr = np.stack([b for _, b in flat])
    owner = np.array([i for i, _ in flat])
    ious = box_iou(arr[:, None], arr[None])
    touch = (ious > 0) & (owner[:, None] != owner[None])
    for k in np.flatnonzero(touch.any(axis=1)):
        out[int(owner[k])] = True
    return out


def splice(
    out: Mapping[str, np.ndarray],
    computed: Sequence[int],
    reused: Mapping[int, Mapping[str, np.ndarray]],
    n: int,
) -> dict[str, np.ndarray]:
    """Frame-graph outputs for all ``n`` targets (then any extra rows) from a call on some.

    ``out`` has a row per target in ``computed``, then the extra rows (search crops);
    ``reused`` gives the other targets' rows (their references' outputs). Keys are those of
    ``out``, or of a reference when the graph did not run.
    """
    if len(computed) + len(reused) != n:
        raise ValueError(f"{len(computed)} computed and {len(reused)} reused rows, not {n}")
    keys = list(out) if out else list(next(iter(reused.values())))
    extra = (len(next(iter(out.values()))) - len(computed)) if out else 0
    full: dict[str, np.ndarray] = {}
    for k in keys:
        like = out[k][0] if out else next(iter(reused.values()))[k]
        arr = np.empty((n + extra, *like.shape), dtype=like.dtype)
        for pos, i in enumerate(computed):
            arr[i] = out[k][pos]
        for i, row in reused.items():
            arr[i] = row[k]
        if extra:
            arr[n:] = out[k][len(computed) :]
        full[k] = arr
    return full
