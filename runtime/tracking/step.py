"""One tracking step as pure functions over a small per-target state (docs/architecture.md §3).

A step for N targets reads: :func:`~steptrack.tracking.crops.plan_crop` for each target,
one batched frame-graph call (the Tracker's), :func:`decode_target` for each target, the
close-contact claims of :mod:`steptrack.tracking.contact`, :func:`resolve_collisions` across
targets, then :func:`update_due` and :func:`advance` for each target. Nothing here runs a
network or keeps state between calls: each function takes its inputs and returns new values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..encoding import box_ltrb_map, cell_centers, decode, decode_batch, gaussian_map
from ..geometry import Crop, box_iou, xyxy_center_size
from ..model.spec import CropGeometry
from ..tracker_config import TrackerConfig
from .change import Reference


@dataclass(frozen=True, eq=False)
class MemorySlot:
    """One memory frame of a target: its backbone features and its box encoding."""

    feat: np.ndarray  # (C, H, W) features from the frame graph
    bom: np.ndarray  # (4, H, W) LTRB box map B_om
    bgm: np.ndarray  # (H, W) box Gaussian B_gm


@dataclass(frozen=True, eq=False)
class Candidate:
    """Where a lost target may be: a confident decoding awaiting confirmation."""

    box_xyxy: np.ndarray  # (4,) image box
    score: float
    hits: int = 1  # consecutive frames on which the confidence rule held on it


@dataclass(frozen=True, eq=False)
class Search:
    """A lost target's re-acquisition progress (see :mod:`steptrack.tracking.reacquire`)."""

    frames: int = 0  # frames lost so far
    cursor: int = 0  # next tile of the sweep, in its nearest-first order
    sweeps: int = 0  # completed sweeps of the whole frame
    candidate: Candidate | None = None


@dataclass(frozen=True, eq=False)
class TargetState:
    """Everything the tracker keeps for one target between frames."""

    target_id: str
    center: np.ndarray  # search-region centre (image x, y)
    size: np.ndarray  # smoothed target size (w, h) for the search region
    last_good_center: np.ndarray  # where a lost target is searched for
    last_good_size: np.ndarray
    memory: tuple[MemorySlot, ...]  # slot 0 is the initial frame, the last the most recent
    lost: bool = False
    frames_since_update: int = 0
    updates: int = 0  # memory updates by the confidence rule since init
    search: Search | None = None  # while lost (and re-acquisition is on)
    reference: Reference | None = None  # last computed frame a still one may reuse (change.py)


@dataclass(frozen=True, eq=False)
class Estimate:
    """One target's decoding on one frame (image coordinates) and what collisions made of it."""

    box_xyxy: np.ndarray  # (4,)
    box_score: float
    keypoints: np.ndarray  # (K, 3): x, y, score
    anchor_xyxy: np.ndarray  # the box the state follows: this box, or the given one (top-down)
    hold: bool = False  # collapsed onto another target: keep the last position
    blocked: bool = False  # overlaps another target: no memory update
    reacquired: bool = False  # a lost target taken back by the wide search on this frame
    contested: bool = False  # slid onto another target's animal: refused (steptrack.tracking.drift)


@dataclass(frozen=True, eq=False)
class Claim:
    """Cells another target holds on this frame, excluded from a target's score maps.

    The cells inside ``box_xyxy``; with ``center``, only those nearer that centre than the
    decoded target's own (the overlap of two touching animals is split down the middle).
    """

    box_xyxy: np.ndarray
    center: np.ndarray | None = None


# ------------------------------------------------------------------ rules


def should_update_memory(
    box_score: float,
    kp_scores: np.ndarray,
    tau: float,
    frames_since_update: int,
    min_interval: int,
    blocked: bool = False,
) -> bool:
    """Paper rule: box score > tau and at least half the keypoint scores > tau (and spacing)."""
    if blocked or frames_since_update < min_interval:
        return False
    k = np.asarray(kp_scores, dtype=np.float64)
    return bool(box_score > tau and k.size > 0 and np.mean(k > tau) >= 0.5)


def overlap_movers(boxes_xyxy: np.ndarray, prev_centers: np.ndarray, thr: float) -> np.ndarray:
    """(N,) bool: targets whose box overlaps another's (IoU > thr) and moved further than it.

    When two targets collapse onto one animal, the one that jumped is the likely mistake.
    """
    n = len(boxes_xyxy)
    hold = np.zeros(n, dtype=bool)
    if n < 2:
        return hold
    centers = (boxes_xyxy[:, :2] + boxes_xyxy[:, 2:]) / 2
    moved = np.linalg.norm(centers - prev_centers, axis=1)
    ious = box_iou(boxes_xyxy[:, None], boxes_xyxy[None])
    np.fill_diagonal(ious, 0.0)  # pairs i != j only
    return np.any((ious > thr) & (moved[:, None] > moved[None, :]), axis=1)


def overlap_blocked(boxes_xyxy: np.ndarray, i: int, thr: float) -> bool:
    """True when target i's box overlaps another target's box by IoU > thr."""
    if len(boxes_xyxy) < 2:
        return False
    ious = box_iou(boxes_xyxy[i][None], boxes_xyxy)
    ious[i] = 0.0
    return bool(np.max(ious) > thr)


# ------------------------------------------------------------------ decoding


def cells_inside(crop: Crop, box_xyxy: np.ndarray, feature_size: int, stride: int) -> np.ndarray:
    """(H, W) bool: feature cells of ``crop`` whose centres fall inside an image-space box."""
    b = crop.box_to_crop(box_xyxy)
    c = cell_centers(feature_size, stride)
    return (c[..., 0] >= b[0]) & (c[..., 0] <= b[2]) & (c[..., 1] >= b[1]) & (c[..., 1] <= b[3])


def mask_box_cells(
    maps: np.ndarray, crop: Crop, box_xyxy: np.ndarray, crop_size: int
) -> np.ndarray:
    """``maps`` (..., H, W) with the cells inside an image-space box set to -inf.

    The grid is the maps' own (stride = crop_size // W), so box maps and finer keypoint maps
    are each masked on theirs. A box covering every cell leaves the maps as they are.
    """
    size = maps.shape[-1]
    inside = cells_inside(crop, box_xyxy, size, crop_size // size)
    if inside.all():
        return maps
    return np.where(inside, -np.inf, maps)


def claimed_cells(
    crop: Crop,
    claims: Sequence[Claim],
    own_center: np.ndarray | None,
    feature_size: int,
    stride: int,
) -> np.ndarray:
    """(H, W) bool: cells of ``crop`` that ``claims`` hold (see :class:`Claim`)."""
    held = np.zeros((feature_size, feature_size), dtype=bool)
    if not claims:
        return held
    img = crop.to_image(cell_centers(feature_size, stride))
    for cl in claims:
        inside = cells_inside(crop, cl.box_xyxy, feature_size, stride)
        if cl.center is not None and own_center is not None:
            inside &= np.linalg.norm(img - cl.center, axis=-1) < np.linalg.norm(
                img - own_center, axis=-1
            )
        held |= inside
    return held


def mask_claims(
    maps: np.ndarray,
    crop: Crop,
    claims: Sequence[Claim],
    own_center: np.ndarray | None,
    crop_size: int,
) -> np.ndarray:
    """``maps`` (..., H, W) with the cells ``claims`` hold set to -inf (each map's own grid).

    Unlike :func:`mask_box_cells`, a crop wholly claimed is masked whole (its scores become
    0): a lost target must not find an animal another target holds.
    """
    size = maps.shape[-1]
    held = claimed_cells(crop, claims, own_center, size, crop_size // size)
    return np.where(held, -np.inf, maps) if held.any() else maps


def decode_target(
    out: Mapping[str, np.ndarray],
    i: int,
    crop: Crop,
    geometry: CropGeometry,
    exclude: np.ndarray | None = None,
    anchor: np.ndarray | None = None,
    claims: Sequence[Claim] = (),
    own_center: np.ndarray | None = None,
) -> Estimate:
    """Decode row i of the frame-graph outputs into image space.

    Args:
        out: frame-graph outputs (bgm, ltrb, kgm, kom; batch first).
        i: the target's row. crop: its search crop.
        geometry: the bundle's crop geometry.
        exclude: an image xyxy box whose cells are masked (another target's).
        anchor: the box the state follows (top-down mode); default the decoded box.
        claims: cells other targets hold, masked (:func:`mask_claims`); ``own_center`` is
            where this target is, for claims split between two centres.
    """
    bgm, kgm = out["bgm"][i], out["kgm"][i]
    if exclude is not None:
        bgm = mask_box_cells(bgm, crop, exclude, geometry.crop_size)
        kgm = mask_box_cells(kgm, crop, exclude, geometry.crop_size)
    if claims:
        bgm = mask_claims(bgm, crop, claims, own_center, geometry.crop_size)
        kgm = mask_claims(kgm, crop, claims, own_center, geometry.crop_size)
    d = decode(
        bgm,
        out["ltrb"][i],
        kgm,
        out["kom"][i],
        geometry.stride,
        geometry.crop_size,
        geometry.kp_decoder,
    )
    box = crop.box_to_image(d.box_xyxy)
    kps = d.keypoints.copy()
    kps[:, :2] = crop.to_image(kps[:, :2])
    return Estimate(box, d.box_score, kps, box if anchor is None else anchor)


def decode_targets(
    out: Mapping[str, np.ndarray],
    crops: Sequence[Crop],
    geometry: CropGeometry,
    anchors: Sequence[np.ndarray | None],
) -> list[Estimate]:
    """:func:`decode_target` of rows 0..N-1 (no masks) in one vectorised pass: the same
    estimates, with the per-target work of the decoding done once for all targets."""
    n = len(crops)
    if n == 1:  # one target: the batched pass would only add its reshapes
        return [decode_target(out, 0, crops[0], geometry, anchor=anchors[0])]
    boxes, scores, kps = decode_batch(
        out["bgm"][:n],
        out["ltrb"][:n],
        out["kgm"][:n],
        out["kom"][:n],
        geometry.stride,
        geometry.crop_size,
        geometry.kp_decoder,
    )
    scale = np.array([c.scale for c in crops], dtype=np.float64)[:, None, None]
    origin = np.array([c.origin for c in crops], dtype=np.float64)[:, None, :]
    boxes = (boxes.reshape(n, 2, 2) / scale + origin).reshape(n, 4)
    kps[:, :, :2] = kps[:, :, :2] / scale + origin
    return [
        Estimate(boxes[i], float(scores[i]), kps[i], boxes[i] if a is None else a)
        for i, a in enumerate(anchors)
    ]


def resolve_collisions(
    estimates: Sequence[Estimate],
    prev_centers: np.ndarray,
    out: Mapping[str, np.ndarray],
    crops: Sequence[Crop],
    geometry: CropGeometry,
    cfg: TrackerConfig,
    top_down: bool = False,
) -> list[Estimate]:
    """Settle targets that landed on the same animal.

    Every estimate overlapping another (IoU > ``cfg.overlap_block_iou``) is ``blocked`` from
    updating memory. With ``cfg.hold_on_overlap`` (and not top-down), of two overlapping
    targets the one that moved further from its previous centre is decoded again with the
    other's cells masked out, and ``hold`` keeps its state where it was. Blocking and the
    masks are judged on the boxes as first decoded.
    """
    boxes = np.stack([e.box_xyxy for e in estimates])
    hold = np.zeros(len(boxes), dtype=bool)
    if cfg.hold_on_overlap and not top_down:
        hold = overlap_movers(boxes, prev_centers, cfg.overlap_block_iou)
    ious = box_iou(boxes[:, None], boxes[None])  # every pair once (overlap_blocked per row)
    np.fill_diagonal(ious, -1.0)
    blocked = np.max(np.maximum(ious, 0.0), axis=1) > cfg.overlap_block_iou
    resolved = []
    for i, est in enumerate(estimates):
        if hold[i]:
            # Look again outside the target it collapsed onto (the one that stayed).
            est = decode_target(out, i, crops[i], geometry, exclude=boxes[int(np.argmax(ious[i]))])
        resolved.append(
            dataclasses.replace(
                est, hold=bool(hold[i]), blocked=bool(blocked[i]) and len(boxes) > 1
            )
        )
    return resolved


# ------------------------------------------------------------------ state


def memory_slot(
    feat: np.ndarray, crop: Crop, box_xyxy: np.ndarray, geometry: CropGeometry
) -> MemorySlot:
    """A memory frame: features ``feat`` with an image box encoded on the crop's feature grid."""
    g = geometry
    b = crop.box_to_crop(box_xyxy)
    c = (b[:2] + b[2:]) / 2
    bom = box_ltrb_map(b, g.feature_size, g.stride, g.crop_size)
    bgm = gaussian_map(c[None], g.feature_size, g.stride, g.sigma_cells)
    return MemorySlot(feat, bom, bgm)


def start_state(
    target_id: str, box_xyxy: np.ndarray, slot: MemorySlot, num_memory: int, updates: int = 0
) -> TargetState:
    """A target (re)started from a box: every memory slot is that frame ({s0, s0})."""
    c, sz = xyxy_center_size(box_xyxy)
    return TargetState(target_id, c, sz, c.copy(), sz.copy(), (slot,) * num_memory, updates=updates)


def update_due(state: TargetState, est: Estimate, cfg: TrackerConfig) -> bool:
    """The memory-update rule for this frame (counting it toward the update interval)."""
    return should_update_memory(
        est.box_score,
        est.keypoints[:, 2],
        cfg.tau,
        state.frames_since_update + 1,
        cfg.min_update_interval,
        est.blocked,
    )


def advance(
    state: TargetState, est: Estimate, update: MemorySlot | None, cfg: TrackerConfig
) -> TargetState:
    """The state after one frame.

    A target is lost while its box score is below ``cfg.lost_threshold`` (a ``contested``
    frame holds it instead, :mod:`steptrack.tracking.drift`). Unless lost or held, it moves to its
    anchor box, with the search size smoothed (sides floored at ``cfg.min_size_ratio`` of it,
    scale-free); that position becomes the last confident one when the score exceeds tau or
    memory is updated. ``update`` (the new recent memory frame, when update_due held)
    replaces the last slot; a lost target gets a :class:`Search` when ``cfg.reacquire``.
    """
    lost = est.box_score < cfg.lost_threshold and not est.contested
    center, size = state.center, state.size
    good_center, good_size = state.last_good_center, state.last_good_size
    if not lost and not est.hold:
        c, sz = xyxy_center_size(est.anchor_xyxy)
        a = cfg.size_smoothing
        center = c
        size = a * np.maximum(sz, cfg.min_size_ratio * state.size) + (1 - a) * state.size
        if update is not None or est.box_score > cfg.tau:
            good_center, good_size = c.copy(), size.copy()
    memory, since, updates = state.memory, state.frames_since_update + 1, state.updates
    if update is not None:
        memory = (memory[0], *memory[2:], update)
        since, updates = 0, updates + 1
    search = (state.search or Search()) if lost and cfg.reacquire else None
    return dataclasses.replace(
        state,
        center=center,
        size=size,
        last_good_center=good_center,
        last_good_size=good_size,
        memory=memory,
        lost=lost,
        frames_since_update=since,
        updates=updates,
        search=search,
    )
