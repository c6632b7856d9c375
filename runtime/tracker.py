"""The STEP tracking loop (design.md §5): memory {s0, s0} at init, confidence-rolling-2
updates, cached memory between updates, a lost state, batched targets, top-down mode."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .bundle import Bundle
from .encoding import box_ltrb_map, cell_centers, decode, gaussian_map
from .errors import InputError
from .geometry import (
    Crop,
    box_iou,
    search_crop,
    warp_crop,
    xywh_to_xyxy,
    xyxy_center_size,
)
from .results import FrameResult, TargetResult
from .spec import ModelSpec


class Runner(Protocol):
    """What the tracker needs from a network: the two graphs (ONNX or PyTorch)."""

    spec: ModelSpec

    def memory(self, mem_feat, mem_bom, mem_bgm) -> dict[str, np.ndarray]: ...
    def frame(self, crops: np.ndarray, cache: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...
    def zero_cache(self, n: int) -> dict[str, np.ndarray]: ...


@dataclass(frozen=True)
class TrackerConfig:
    """Tracking-loop settings (all have the paper's or a measured default)."""

    tau: float = 0.6
    min_update_interval: int = 1
    lost_threshold: float = 0.25
    lost_search_scale: float = 1.25
    size_smoothing: float = 0.5  # weight of the new box size in the search-region size
    overlap_block_iou: float = 0.5  # refuse a memory update onto another target
    hold_on_overlap: bool = True  # of two overlapping targets, the one that jumped holds still
    full_recompute: bool = False  # rerun the memory graph every frame (benchmark / parity)
    snap_crops: bool = True  # search-region centre to whole pixels, side to a 1% log grid


def should_update_memory(
    box_score: float, kp_scores: np.ndarray, tau: float, frames_since_update: int,
    min_interval: int, blocked: bool = False,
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
    for i in range(n):
        for j in range(n):
            if i != j and ious[i, j] > thr and moved[i] > moved[j]:
                hold[i] = True
    return hold


def snap_region(center: np.ndarray, size: np.ndarray, step: float = 0.01):
    """Centre to whole pixels; sqrt(w*h) to a log grid of ``step`` (aspect kept)."""
    c = np.round(np.asarray(center, dtype=np.float64))
    sz = np.maximum(np.asarray(size, dtype=np.float64), 1e-6)
    g = float(np.sqrt(sz[0] * sz[1]))
    q = float(np.exp(np.round(np.log(g) / np.log1p(step)) * np.log1p(step)))
    return c, sz * (q / g)


def cells_inside(crop: Crop, box_xyxy: np.ndarray, feature_size: int, stride: int) -> np.ndarray:
    """(H, W) bool: feature cells of ``crop`` whose centres fall inside an image-space box."""
    b = crop.box_to_crop(box_xyxy)
    c = cell_centers(feature_size, stride)
    return (c[..., 0] >= b[0]) & (c[..., 0] <= b[2]) & (c[..., 1] >= b[1]) & (c[..., 1] <= b[3])


def overlap_blocked(boxes_xyxy: np.ndarray, i: int, thr: float) -> bool:
    """True when target i's box overlaps another target's box by IoU > thr."""
    if len(boxes_xyxy) < 2:
        return False
    ious = box_iou(boxes_xyxy[i][None], boxes_xyxy)
    ious[i] = 0.0
    return bool(np.max(ious) > thr)


@dataclass
class TargetState:
    """Everything the tracker keeps for one target."""

    target_id: str
    center: np.ndarray  # search-region centre (image)
    size: np.ndarray  # smoothed target size for the search region
    last_good_center: np.ndarray
    last_good_size: np.ndarray
    memory: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # (feat, bom, bgm) per slot
    lost: bool = False
    frames_since_update: int = 0
    updates: int = 0


@dataclass
class Stats:
    """Per-stage times (seconds, summed) and counters, for benchmarks and summaries."""

    times: dict[str, float] = field(default_factory=lambda: {
        "crop": 0.0, "frame_graph": 0.0, "memory_graph": 0.0, "postprocess": 0.0})
    frames: int = 0
    target_frames: int = 0
    memory_runs: int = 0  # memory-graph calls
    memory_target_runs: int = 0  # target rows through the memory graph
    memory_target_updates: int = 0  # memory updates decided by the confidence rule

    def add(self, key: str, t0: float) -> float:
        t = time.perf_counter()
        self.times[key] += t - t0
        return t


def _validate_frame(frame: Any) -> np.ndarray:
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8:
        raise InputError(f"frame must be a uint8 numpy array, got {type(frame).__name__} "
                         f"{getattr(frame, 'dtype', '')}")
    if frame.ndim == 2:
        frame = np.repeat(frame[:, :, None], 3, axis=2)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise InputError(f"frame must be HxWx3 (BGR), got shape {frame.shape}")
    return frame


def validate_boxes(boxes_xywh: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 4) float boxes with positive size that overlap the frame, else InputError."""
    b = np.asarray(boxes_xywh, dtype=np.float64)
    if b.ndim == 1:
        b = b[None]
    if b.ndim != 2 or b.shape[1] != 4 or len(b) == 0:
        raise InputError(f"boxes must be (N, 4) x,y,w,h, got shape {b.shape}")
    for x, y, w, h in b:
        if not np.all(np.isfinite([x, y, w, h])) or w <= 0 or h <= 0:
            raise InputError(f"box {x:g},{y:g},{w:g},{h:g} must have a positive width and height")
        if x >= width or y >= height or x + w <= 0 or y + h <= 0:
            raise InputError(f"box {x:g},{y:g},{w:g},{h:g} lies outside the {width}x{height} frame")
    return b


class Tracker:
    """Tracks one or many targets from first-frame boxes; one state per target, batched graphs.

    Example:
        >>> tr = Tracker(steptrack.load("flies"))
        >>> tr.init(frame0, [[650, 170, 110, 110]])
        >>> result = tr.step(frame1)
    """

    def __init__(
        self,
        bundle: Bundle | None = None,
        threads: int | None = None,
        tau: float | None = None,
        min_update_interval: int | None = None,
        precision: str | None = None,
        runner: Runner | None = None,
        config: TrackerConfig | None = None,
    ) -> None:
        if runner is None:
            if bundle is None:
                raise ValueError("Tracker needs a bundle or a runner")
            from .session import OrtRunner

            runner = OrtRunner(bundle, threads=threads, precision=precision)
        self.runner = runner
        self.spec = runner.spec
        base = config or TrackerConfig(tau=self.spec.tau,
                                       min_update_interval=self.spec.min_update_interval)
        if tau is not None:
            base = _replace(base, tau=float(tau))
        if min_update_interval is not None:
            base = _replace(base, min_update_interval=int(min_update_interval))
        if base.min_update_interval < 1:
            raise ValueError("min_update_interval must be >= 1")
        self.config = base
        self.states: list[TargetState] = []
        self.cache: dict[str, np.ndarray] = {}
        self.stats = Stats()
        self.frame_index = -1
        self._border = 0.0

    # ------------------------------------------------------------- helpers
    def _crop_for(self, center, size, scale: float = 1.0) -> Crop:
        s = self.spec
        if self.config.snap_crops:
            # Snapping absorbs sub-pixel noise between runs (ONNX vs PyTorch, threads), so
            # tiny numerical differences cannot grow through the loop into different tracks.
            center, size = snap_region(center, size)
        return search_crop(center, size, s.search_area_factor * scale, s.crop_size)

    def _encode_box(self, crop: Crop, box_xyxy: np.ndarray):
        s = self.spec
        b = crop.box_to_crop(box_xyxy)
        c = (b[:2] + b[2:]) / 2
        bom = box_ltrb_map(b, s.feature_size, s.stride, s.crop_size)
        bgm = gaussian_map(c[None], s.feature_size, s.stride, s.sigma_cells)
        return bom, bgm

    def _run_memory(self, idx: Sequence[int]) -> None:
        """Rerun the memory graph for the targets in idx and write their cache rows."""
        if not idx:
            return
        t0 = time.perf_counter()
        feats = np.stack([np.stack([m[0] for m in self.states[i].memory]) for i in idx])
        boms = np.stack([np.stack([m[1] for m in self.states[i].memory]) for i in idx])
        bgms = np.stack([np.stack([m[2] for m in self.states[i].memory]) for i in idx])
        out = self.runner.memory(feats.astype(np.float32), boms, bgms)
        for k, v in out.items():
            self.cache[k][list(idx)] = v
        self.stats.memory_runs += 1
        self.stats.memory_target_runs += len(idx)
        self.stats.add("memory_graph", t0)

    def _frame(self, frame: np.ndarray, crops: list[Crop]) -> dict[str, np.ndarray]:
        t0 = time.perf_counter()
        batch = np.stack([warp_crop(frame, c, self._border) for c in crops])
        t0 = self.stats.add("crop", t0)
        out = self.runner.frame(batch, self.cache)
        self.stats.add("frame_graph", t0)
        return out

    def _decode(self, out: dict[str, np.ndarray], i: int, crop: Crop,
                exclude: np.ndarray | None = None):
        """Decode target i; ``exclude`` (image xyxy) masks the cells of another target's box."""
        s = self.spec
        bgm, kgm = out["bgm"][i], out["kgm"][i]
        if exclude is not None:
            inside = cells_inside(crop, exclude, s.feature_size, s.stride)
            if not inside.all():
                bgm = np.where(inside, -np.inf, bgm)
                kgm = np.where(inside[None], -np.inf, kgm)
        d = decode(bgm, out["ltrb"][i], kgm, out["kom"][i], s.stride, s.crop_size)
        box = crop.box_to_image(d.box_xyxy)
        kps = d.keypoints.copy()
        kps[:, :2] = crop.to_image(kps[:, :2])
        return box, d.box_score, kps

    # ---------------------------------------------------------------- API
    def init(self, frame: np.ndarray, boxes_xywh, ids: Sequence[str] | None = None) -> FrameResult:
        """Start tracking the given boxes (x, y, w, h) on this frame; memory = {s0, s0}."""
        frame = _validate_frame(frame)
        h, w = frame.shape[:2]
        boxes = validate_boxes(boxes_xywh, w, h)
        ids = [str(i) for i in (ids if ids is not None else range(len(boxes)))]
        if len(ids) != len(boxes) or len(set(ids)) != len(ids):
            raise InputError("target ids must be unique, one per box")
        self._border = tuple(float(v) for v in frame.reshape(-1, 3).mean(axis=0))
        self.stats = Stats()
        self.frame_index = 0
        xyxy = xywh_to_xyxy(boxes)
        self.cache = self.runner.zero_cache(len(boxes))
        crops = []
        self.states = []
        for tid, b in zip(ids, xyxy):
            c, sz = xyxy_center_size(b)
            crops.append(self._crop_for(c, sz))
            self.states.append(TargetState(tid, c, sz, c.copy(), sz.copy(), []))
        out = self._frame(frame, crops)
        for i, (st, crop, b) in enumerate(zip(self.states, crops, xyxy)):
            bom, bgm = self._encode_box(crop, b)
            slot = (out["feat"][i], bom, bgm)
            st.memory = [slot] * self.spec.num_memory
        self._run_memory(list(range(len(self.states))))
        # Keypoints on the init frame come from a second pass with the real memory.
        out = self._frame(frame, crops)
        results = []
        for i, (st, crop, b) in enumerate(zip(self.states, crops, xyxy)):
            _, _, kps = self._decode(out, i, crop)
            results.append(TargetResult(st.target_id, b.copy(), 1.0, kps, True, False))
        return FrameResult(0, tuple(results))

    def reinit(self, frame: np.ndarray, boxes: Mapping[str, Any]) -> None:
        """Restart the memory of chosen targets from new boxes (x, y, w, h) on this frame."""
        frame = _validate_frame(frame)
        h, w = frame.shape[:2]
        index = {st.target_id: i for i, st in enumerate(self.states)}
        unknown = [k for k in boxes if str(k) not in index]
        if unknown:
            raise InputError(f"reinit names unknown target(s): {', '.join(map(str, unknown))}")
        idx = [index[str(k)] for k in boxes]
        xyxy = xywh_to_xyxy(validate_boxes(np.array([boxes[k] for k in boxes]), w, h))
        crops = []
        for b in xyxy:
            c, sz = xyxy_center_size(b)
            crops.append(self._crop_for(c, sz))
        batch = np.stack([warp_crop(frame, c, self._border) for c in crops])
        out = self.runner.frame(batch, {k: v[idx] for k, v in self.cache.items()})
        for j, (i, crop, b) in enumerate(zip(idx, crops, xyxy)):
            st = self.states[i]
            c, sz = xyxy_center_size(b)
            bom, bgm = self._encode_box(crop, b)
            st.memory = [(out["feat"][j], bom, bgm)] * self.spec.num_memory
            st.center, st.size, st.last_good_center, st.last_good_size = c, sz, c.copy(), sz.copy()
            st.lost, st.frames_since_update = False, 0
        self._run_memory(idx)

    def step(self, frame: np.ndarray, boxes_xywh=None) -> FrameResult:
        """Track on the next frame. With ``boxes_xywh`` (one per target) crop from those (STEP*)."""
        if not self.states:
            raise InputError("Tracker.step() called before init()")
        frame = _validate_frame(frame)
        cfg = self.config
        self.frame_index += 1
        given = None
        if boxes_xywh is not None:
            given = xywh_to_xyxy(validate_boxes(boxes_xywh, frame.shape[1], frame.shape[0]))
            if len(given) != len(self.states):
                raise InputError(f"top-down mode needs {len(self.states)} boxes, got {len(given)}")
        crops = []
        for i, st in enumerate(self.states):
            if given is not None:
                c, sz = xyxy_center_size(given[i])
                crops.append(self._crop_for(c, sz))
            elif st.lost:
                crops.append(self._crop_for(st.last_good_center, st.last_good_size,
                                            cfg.lost_search_scale))
            else:
                crops.append(self._crop_for(st.center, st.size))
        if cfg.full_recompute:
            self._run_memory(list(range(len(self.states))))
        out = self._frame(frame, crops)
        t0 = time.perf_counter()
        decoded = [self._decode(out, i, c) for i, c in enumerate(crops)]
        boxes = np.stack([d[0] for d in decoded])
        hold = np.zeros(len(boxes), dtype=bool)
        if cfg.hold_on_overlap and given is None:
            hold = overlap_movers(boxes, np.stack([st.center for st in self.states]),
                                  cfg.overlap_block_iou)
            for i in np.flatnonzero(hold):
                # Look again outside the target it collapsed onto (the one that stayed).
                ious = box_iou(boxes[i][None], boxes)
                ious[i] = -1.0
                decoded[i] = self._decode(out, i, crops[i], exclude=boxes[int(np.argmax(ious))])
        to_update = []
        results = []
        for i, (st, crop, (box, score, kps)) in enumerate(zip(self.states, crops, decoded)):
            st.frames_since_update += 1
            mem_box = given[i] if given is not None else box
            blocked = overlap_blocked(boxes, i, cfg.overlap_block_iou)
            update = should_update_memory(score, kps[:, 2], cfg.tau, st.frames_since_update,
                                          cfg.min_update_interval, blocked)
            st.lost = score < cfg.lost_threshold
            if not st.lost and not hold[i]:
                c, sz = xyxy_center_size(mem_box)
                a = cfg.size_smoothing
                st.center = c
                st.size = a * np.maximum(sz, 1.0) + (1 - a) * st.size
                if update or score > cfg.tau:
                    st.last_good_center, st.last_good_size = c.copy(), st.size.copy()
            if update:
                bom, bgm = self._encode_box(crop, mem_box)
                st.memory = [st.memory[0], *st.memory[2:], (out["feat"][i], bom, bgm)]
                st.frames_since_update = 0
                st.updates += 1
                to_update.append(i)
            results.append(TargetResult(st.target_id, box, float(score), kps, update, st.lost))
        self.stats.add("postprocess", t0)
        self.stats.memory_target_updates += len(to_update)
        if not cfg.full_recompute:
            self._run_memory(to_update)
        self.stats.frames += 1
        self.stats.target_frames += len(self.states)
        return FrameResult(self.frame_index, tuple(results))

    def reset(self) -> None:
        """Forget all targets."""
        self.states, self.cache, self.frame_index = [], {}, -1

    def __enter__(self) -> Tracker:
        return self

    def __exit__(self, *exc) -> None:
        self.reset()


def _replace(cfg: TrackerConfig, **kw) -> TrackerConfig:
    import dataclasses

    return dataclasses.replace(cfg, **kw)
