"""The STEP tracking loop (design.md §5): memory {s0, s0} at init, confidence-rolling-2
updates, cached memory between updates, a lost state, batched targets, top-down mode.

The :class:`Tracker` is the facade: it validates input, runs the two graphs (batched over
targets) and keeps one :class:`~steptrack.step.TargetState` per target; what happens in
one step between the graph calls is the pure functions of :mod:`steptrack.step`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .bundle import Bundle
from .errors import InputError
from .geometry import Crop, warp_crop, xywh_to_xyxy, xyxy_center_size
from .results import FrameResult, TargetResult
from .spec import ModelSpec
from .step import (
    MemorySlot,
    TargetState,
    TrackerConfig,
    advance,
    cells_inside,
    decode_target,
    memory_slot,
    overlap_blocked,
    overlap_movers,
    plan_crop,
    region_crop,
    resolve_collisions,
    should_update_memory,
    snap_region,
    start_state,
    update_due,
)

__all__ = [
    "MemorySlot", "Runner", "Stats", "TargetState", "Tracker", "TrackerConfig",
    "cells_inside", "overlap_blocked", "overlap_movers", "should_update_memory",
    "snap_region", "validate_boxes",
]

Arrays = dict[str, np.ndarray]


class Runner(Protocol):
    """What the tracker needs from a network: the two graphs (ONNX or PyTorch).

    ``memory`` takes (N, M, C, H, W) features, (N, M, 4, H, W) box maps and (N, M, H, W)
    box Gaussians of M memory frames and returns the cache rows; ``frame`` takes (N, S, S, 3)
    float32 crops and the cache and returns at least feat, bgm, ltrb, kgm and kom.
    """

    spec: ModelSpec

    def memory(self, mem_feat: np.ndarray, mem_bom: np.ndarray,
               mem_bgm: np.ndarray) -> Arrays: ...
    def frame(self, crops: np.ndarray, cache: Arrays) -> Arrays: ...
    def zero_cache(self, n: int) -> Arrays: ...


@dataclass
class Stats:
    """Per-stage times (seconds, summed) and counters, for benchmarks and summaries.

    Times include the frame and memory passes of ``init`` and ``reinit``; ``frames`` and
    ``target_frames`` count ``step`` calls only.
    """

    times: dict[str, float] = field(default_factory=lambda: {
        "crop": 0.0, "frame_graph": 0.0, "memory_graph": 0.0, "postprocess": 0.0})
    frames: int = 0
    target_frames: int = 0
    memory_runs: int = 0  # memory-graph calls
    memory_target_runs: int = 0  # target rows through the memory graph
    memory_target_updates: int = 0  # memory updates decided by the confidence rule
    reinit_targets: int = 0  # targets restarted by reinit

    def add(self, key: str, t0: float) -> float:
        """Add the time since ``t0`` to ``key``; returns now (the next stage's start)."""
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


def validate_boxes(boxes_xywh: Any, width: int, height: int) -> np.ndarray:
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
        self.runner: Runner = runner
        self.spec = runner.spec
        overrides: dict[str, Any] = {}
        if tau is not None:
            overrides["tau"] = float(tau)
        if min_update_interval is not None:
            overrides["min_update_interval"] = int(min_update_interval)
        self.config = (dataclasses.replace(config, **overrides) if config is not None
                       else TrackerConfig.from_spec(self.spec, **overrides))
        self.states: list[TargetState] = []
        self.cache: Arrays = {}
        self.stats = Stats()
        self.frame_index = -1
        self._border: float | tuple[float, ...] = 0.0

    # ------------------------------------------------------------- graphs
    def _run_memory(self, idx: Sequence[int], memories: Sequence[tuple[MemorySlot, ...]]) -> None:
        """Run the memory graph on the memories of targets idx and write their cache rows."""
        if not idx:
            return
        t0 = time.perf_counter()
        feats = np.stack([np.stack([m.feat for m in slots]) for slots in memories])
        boms = np.stack([np.stack([m.bom for m in slots]) for slots in memories])
        bgms = np.stack([np.stack([m.bgm for m in slots]) for slots in memories])
        out = self.runner.memory(feats.astype(np.float32), boms, bgms)
        for k, v in out.items():
            self.cache[k][list(idx)] = v
        self.stats.memory_runs += 1
        self.stats.memory_target_runs += len(idx)
        self.stats.add("memory_graph", t0)

    def _frame(self, frame: np.ndarray, crops: Sequence[Crop],
               rows: Sequence[int] | None = None) -> Arrays:
        """Run the frame graph on the crops, with the cache of all targets or of ``rows``."""
        t0 = time.perf_counter()
        batch = np.stack([warp_crop(frame, c, self._border) for c in crops])
        t0 = self.stats.add("crop", t0)
        cache = self.cache if rows is None else {k: v[list(rows)] for k, v in self.cache.items()}
        out = self.runner.frame(batch, cache)
        self.stats.add("frame_graph", t0)
        return out

    def _start(self, frame: np.ndarray, idx: Sequence[int], ids: Sequence[str],
               xyxy: np.ndarray, updates: Sequence[int]) -> tuple[list[Crop], list[TargetState]]:
        """(Re)start targets ``idx`` from image boxes: memory {s0, s0} and their cache rows.

        Returns the crops (for a second pass on the same frame) and the new states.
        """
        g, cfg = self.spec.geometry, self.config
        crops = [region_crop(*xyxy_center_size(b), g, cfg) for b in xyxy]
        out = self._frame(frame, crops, rows=idx)
        states = [start_state(tid, b, memory_slot(out["feat"][j], crop, b, g),
                              self.spec.num_memory, updates=u)
                  for j, (tid, crop, b, u) in enumerate(zip(ids, crops, xyxy, updates))]
        self._run_memory(idx, [st.memory for st in states])
        return crops, states

    # ---------------------------------------------------------------- API
    def init(self, frame: np.ndarray, boxes_xywh: Any,
             ids: Sequence[str] | None = None) -> FrameResult:
        """Start tracking the given boxes (x, y, w, h) on this frame; memory = {s0, s0}."""
        frame = _validate_frame(frame)
        h, w = frame.shape[:2]
        boxes = validate_boxes(boxes_xywh, w, h)
        names = [str(i) for i in (ids if ids is not None else range(len(boxes)))]
        if len(names) != len(boxes) or len(set(names)) != len(names):
            raise InputError("target ids must be unique, one per box")
        self._border = tuple(float(v) for v in frame.reshape(-1, 3).mean(axis=0))
        self.stats = Stats()
        self.frame_index = 0
        xyxy = xywh_to_xyxy(boxes)
        self.cache = self.runner.zero_cache(len(boxes))
        crops, self.states = self._start(frame, range(len(boxes)), names, xyxy,
                                         [0] * len(boxes))
        # Keypoints on the init frame come from a second pass with the real memory.
        out = self._frame(frame, crops)
        g = self.spec.geometry
        results = []
        for i, (st, crop, b) in enumerate(zip(self.states, crops, xyxy)):
            kps = decode_target(out, i, crop, g).keypoints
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
        _, fresh = self._start(frame, idx, [self.states[i].target_id for i in idx], xyxy,
                               [self.states[i].updates for i in idx])
        for i, st in zip(idx, fresh):
            self.states[i] = st
        self.stats.reinit_targets += len(idx)

    def _given(self, boxes_xywh: Any, frame: np.ndarray) -> list[np.ndarray | None]:
        """One entry per target: its given xyxy box (top-down mode) or None (tracked)."""
        if boxes_xywh is None:
            return [None] * len(self.states)
        given = xywh_to_xyxy(validate_boxes(boxes_xywh, frame.shape[1], frame.shape[0]))
        if len(given) != len(self.states):
            raise InputError(f"top-down mode needs {len(self.states)} boxes, got {len(given)}")
        return list(given)

    def step(self, frame: np.ndarray, boxes_xywh: Any = None) -> FrameResult:
        """Track on the next frame. With ``boxes_xywh`` (one per target) crop from those (STEP*)."""
        if not self.states:
            raise InputError("Tracker.step() called before init()")
        frame = _validate_frame(frame)
        given = self._given(boxes_xywh, frame)
        cfg, g, n = self.config, self.spec.geometry, len(self.states)
        self.frame_index += 1
        crops = [plan_crop(st, b, g, cfg) for st, b in zip(self.states, given)]
        if cfg.full_recompute:
            self._run_memory(range(n), [st.memory for st in self.states])
        out = self._frame(frame, crops)
        t0 = time.perf_counter()
        estimates = [decode_target(out, i, c, g, anchor=b)
                     for i, (c, b) in enumerate(zip(crops, given))]
        estimates = resolve_collisions(estimates, np.stack([st.center for st in self.states]),
                                       out, crops, g, cfg, top_down=boxes_xywh is not None)
        to_update, results = [], []
        for i, (st, crop, est) in enumerate(zip(self.states, crops, estimates)):
            slot = None
            if update_due(st, est, cfg):
                slot = memory_slot(out["feat"][i], crop, est.anchor_xyxy, g)
                to_update.append(i)
            self.states[i] = new = advance(st, est, slot, cfg)
            results.append(TargetResult(st.target_id, est.box_xyxy, float(est.box_score),
                                        est.keypoints, slot is not None, new.lost))
        self.stats.add("postprocess", t0)
        self.stats.memory_target_updates += len(to_update)
        if not cfg.full_recompute:
            self._run_memory(to_update, [self.states[i].memory for i in to_update])
        self.stats.frames += 1
        self.stats.target_frames += n
        return FrameResult(self.frame_index, tuple(results))

    def reset(self) -> None:
        """Forget all targets."""
        self.states, self.cache, self.frame_index = [], {}, -1

    def __enter__(self) -> Tracker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.reset()
