"""The STEP tracking loop (docs/architecture.md §3): memory {s0, s0} at init, confidence-rolling-2
updates, cached memory between updates, a lost state, batched targets, top-down mode.

The :class:`Tracker` is the facade: it validates input, runs the two graphs (batched over
targets) and keeps one :class:`~steptrack.tracking.step.TargetState` per target; what happens in
one step between the graph calls is the pure functions of :mod:`steptrack.tracking.step` (plan,
decode, collisions, update rule, advance), of :mod:`steptrack.tracking.contact` (close-contact
claims, lost targets' rows) and, while a target is
lost, of :mod:`steptrack.tracking.reacquire` (its search crops ride in the same batched call).
A still target (``TrackerConfig.reuse``) skips the frame graph and reuses the outputs of its
last computed frame (:mod:`steptrack.tracking.change`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from ..checks import check_threads, is_number, validate_boxes
from ..errors import InputError, ParameterError
from ..geometry import Crop, center_size_to_xyxy, warp_crop, xywh_to_xyxy, xyxy_center_size
from ..model.bundle import Bundle
from ..model.spec import ModelSpec
from ..results import FrameResult, TargetResult
from ..tracker_config import TrackerConfig
from .change import Reference, crop_box, crops_overlap, splice
from .contact import close_contact, report_lost
from .crops import crowded, plan_crop, region_crop, snap_region
from .drift import refuse_drift
from .reacquire import SearchPlan, plan_search, settle, stay_lost
from .rescale import rescale_state, size_ratio
from .state import Stats, TrackerState
from .step import (
    MemorySlot,
    TargetState,
    advance,
    cells_inside,
    decode_target,
    decode_targets,
    memory_slot,
    overlap_blocked,
    overlap_movers,
    resolve_collisions,
    should_update_memory,
    start_state,
    update_due,
)
from .still import reference_of, still_targets

__all__ = [
    "MemorySlot",
    "Proposer",
    "Runner",
    "Stats",
    "TargetState",
    "Tracker",
    "TrackerConfig",
    "TrackerState",
    "cells_inside",
    "overlap_blocked",
    "overlap_movers",
    "should_update_memory",
    "snap_region",
    "validate_boxes",
]

Arrays = dict[str, np.ndarray]


class Runner(Protocol):
    """What the tracker needs from a network: the two graphs (ONNX or PyTorch).

    ``memory`` takes (N, M, C, H, W) features, (N, M, 4, H, W) box maps and (N, M, H, W)
    box Gaussians of M memory frames and returns the cache rows; ``frame`` takes (N, S, S, 3)
    float32 crops and the cache and returns at least feat, bgm, ltrb, kgm and kom.
    """

    spec: ModelSpec

    def memory(self, mem_feat: np.ndarray, mem_bom: np.ndarray, mem_bgm: np.ndarray) -> Arrays: ...
    def frame(self, crops: np.ndarray, cache: Arrays) -> Arrays: ...
    def zero_cache(self, n: int) -> Arrays: ...


class Proposer(Protocol):
    """Where animals may be on a frame (e.g. :class:`steptrack.autoinit.proposals.BlobProposer`)."""

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """(M, 4) xyxy boxes in image pixels."""
        ...


def target_ids(ids: Sequence[Any] | None, n: int) -> list[str]:
    """The ids of ``n`` targets: ``0``, ``1``, ... by default; given ids are strings, or
    integers (written as their decimal text); anything else (None, floats) is refused."""
    if ids is None:
        return [str(i) for i in range(n)]
    if isinstance(ids, str | bytes) or not isinstance(ids, Sequence | np.ndarray):
        raise ParameterError("ids", f"{{name}} must be a list of strings, got {ids!r}")
    out = []
    for i in ids:
        if isinstance(i, str) and i:
            out.append(i)
        elif isinstance(i, int | np.integer) and not isinstance(i, bool):
            out.append(str(int(i)))
        else:
            raise ParameterError(
                "ids", f"{{name}} must be non-empty strings (or integers), got {i!r}"
            )
    return out


def _validate_frame(frame: Any) -> np.ndarray:
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8:
        raise InputError(
            f"frame must be a uint8 numpy array, got {type(frame).__name__} "
            f"{getattr(frame, 'dtype', '')}"
        )
    if frame.ndim == 2:
        frame = np.repeat(frame[:, :, None], 3, axis=2)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise InputError(f"frame must be HxWx3 (BGR), got shape {frame.shape}")
    return frame


class Tracker:
    """Tracks one or many targets from first-frame boxes; one state per target, batched graphs.

    Example:
        >>> tr = Tracker(steptrack.load("flies"))
        >>> tr.init(frame0, [[650, 170, 110, 110]])
        >>> result = tr.step(frame1)
    """

    def __init__(
        self,
        runner: Runner | Bundle | None = None,
        config: TrackerConfig | None = None,
        proposer: Proposer | None = None,
        *,
        threads: int | None = None,
        precision: str | None = None,
        split: bool | None = None,
        **options: Any,
    ) -> None:
        """Track with loaded graphs (``runner``, e.g. :func:`steptrack.model.session.load_runner`,
        reused across trackers), or load them from a :class:`Bundle` (the runner's options:
        ``threads`` onnxruntime threads, ``precision``, ``split``: several targets as
        slices at once, default off, :class:`~steptrack.model.session.SplitGraph`);
        ``options`` are :class:`TrackerConfig` settings applied over ``config`` (default:
        the bundle's, :meth:`TrackerConfig.from_spec`).

        Raises:
            ParameterError: a setting or ``threads`` out of its range, an unknown setting,
                or ``threads`` with a loaded runner.
        """
        if runner is None:
            raise ParameterError("runner", "Tracker needs a bundle or a runner ({name})")
        for name, given in (("threads", threads), ("split", split)):
            if given is not None and not isinstance(runner, Bundle):
                raise ParameterError(
                    name,
                    "{name} goes with a bundle: a loaded runner keeps the one it was loaded with",
                )
        spec = runner.spec
        config = (
            config.replace(**options)
            if config is not None
            else TrackerConfig.from_spec(spec, **options)
        )
        if isinstance(runner, Bundle):
            from ..model.session import load_runner

            runner = load_runner(
                runner,
                threads=check_threads(threads),
                precision=precision,
                split=bool(split),
            )
        self.runner: Runner = runner
        self.spec = runner.spec
        self.config = config
        self.proposer = proposer
        self.states: list[TargetState] = []
        self.cache: Arrays = {}
        self.stats = Stats()
        self.frame_index = -1
        # the network's box scores and xyxy boxes on the init frame, in the given boxes
        # (the live start check: a box holding no animal); the rows keep 1.0 there
        self.init_scores: tuple[float, ...] = ()
        self.init_boxes: tuple[np.ndarray, ...] = ()
        self._border: float | tuple[float, ...] = 0.0
        self._size: tuple[int, int] | None = None  # (height, width): init's, or rescale()'s
        self._noise: float | None = None  # the change test's noise level (tracking/change.py)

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

    def _frame(
        self, frame: np.ndarray, crops: Sequence[Crop], rows: Sequence[int] | None = None
    ) -> Arrays:
        """Run the frame graph on the crops, with the cache of all targets or of ``rows``."""
        t0 = time.perf_counter()
        n = crops[0].size if crops else 0
        batch = np.empty((len(crops), n, n, frame.shape[2]), np.float32)
        for c, dst in zip(crops, batch):
            warp_crop(frame, c, self._border, out=dst)  # into the batch: no per-crop copy
        t0 = self.stats.add("crop", t0)
        cache = self.cache if rows is None else {k: v[list(rows)] for k, v in self.cache.items()}
        out = self.runner.frame(batch, cache)
        self.stats.add("frame_graph", t0)
        return out

    def _start(
        self,
        frame: np.ndarray,
        idx: Sequence[int],
        ids: Sequence[str],
        xyxy: np.ndarray,
        updates: Sequence[int],
    ) -> tuple[list[Crop], list[TargetState]]:
        """(Re)start targets ``idx`` from image boxes: memory {s0, s0} and their cache rows.

        Returns the crops (for a second pass on the same frame) and the new states.
        """
        g, cfg = self.spec.geometry, self.config
        crops = [region_crop(*xyxy_center_size(b), g, cfg) for b in xyxy]
        out = self._frame(frame, crops, rows=idx)
        states = [
            start_state(
                tid, b, memory_slot(out["feat"][j], crop, b, g), self.spec.num_memory, updates=u
            )
            for j, (tid, crop, b, u) in enumerate(zip(ids, crops, xyxy, updates))
        ]
        self._run_memory(idx, [st.memory for st in states])
        return crops, states

    # ---------------------------------------------------------------- API
    def init(
        self, frame: np.ndarray, boxes_xywh: Any, ids: Sequence[str] | None = None
    ) -> FrameResult:
        """Start tracking the given boxes (x, y, w, h) on this frame; memory = {s0, s0}.

        ``ids``: one per box, strings (integers are written as their decimal text); None
        gives ``0``, ``1``, ... A None or float id is a ParameterError.
        """
        frame = _validate_frame(frame)
        h, w = frame.shape[:2]
        boxes = validate_boxes(boxes_xywh, w, h)
        names = target_ids(ids, len(boxes))
        if len(names) != len(boxes) or len(set(names)) != len(names):
            raise InputError("target ids must be unique, one per box")
        self._border = tuple(float(v) for v in frame.reshape(-1, 3).mean(axis=0))
        self._size = (h, w)
        self.stats = Stats()
        self.frame_index = 0
        self._noise = None
        xyxy = xywh_to_xyxy(boxes)
        self.cache = self.runner.zero_cache(len(boxes))
        crops, self.states = self._start(frame, range(len(boxes)), names, xyxy, [0] * len(boxes))
        # Keypoints on the init frame come from a second pass with the real memory.
        out = self._frame(frame, crops)
        g = self.spec.geometry
        results, scores, found = [], [], []
        for i, (st, crop, b) in enumerate(zip(self.states, crops, xyxy)):
            est = decode_target(out, i, crop, g)
            scores.append(float(est.box_score))
            found.append(est.box_xyxy)
            results.append(TargetResult(st.target_id, b.copy(), 1.0, est.keypoints, True, False))
        self.init_scores = tuple(scores)
        self.init_boxes = tuple(found)
        return FrameResult(0, tuple(results))

    def reinit(self, frame: np.ndarray, boxes: Mapping[str, Any]) -> None:
        """Restart the memory of chosen targets from new boxes (x, y, w, h) on this frame."""
        frame = self._same_size(_validate_frame(frame))
        h, w = frame.shape[:2]
        index = {st.target_id: i for i, st in enumerate(self.states)}
        unknown = [k for k in boxes if str(k) not in index]
        if unknown:
            raise InputError(f"reinit names unknown target(s): {', '.join(map(str, unknown))}")
        idx = [index[str(k)] for k in boxes]
        xyxy = xywh_to_xyxy(validate_boxes(np.array([boxes[k] for k in boxes]), w, h))
        _, fresh = self._start(
            frame,
            idx,
            [self.states[i].target_id for i in idx],
            xyxy,
            [self.states[i].updates for i in idx],
        )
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
        t_step = time.perf_counter()
        frame = self._same_size(_validate_frame(frame))
        given = self._given(boxes_xywh, frame)
        top_down = boxes_xywh is not None
        cfg, g, n = self.config, self.spec.geometry, len(self.states)
        self.frame_index += 1
        searching = (
            []
            if top_down or not cfg.reacquire
            else [i for i, st in enumerate(self.states) if st.lost]
        )
        crops = [
            plan_crop(st, b, g, cfg, c)
            for st, b, c in zip(self.states, given, crowded(self.states))
        ]
        plan = self._plan_search(frame, searching) if searching else SearchPlan()
        reused = self._still(frame, crops, top_down)
        crops = [reused[i].crop if i in reused else c for i, c in enumerate(crops)]
        if cfg.full_recompute:
            self._run_memory(range(n), [st.memory for st in self.states])
        if reused:
            computed = [i for i in range(n) if i not in reused]
            sub = [*(crops[i] for i in computed), *plan.crops]
            raw = self._frame(frame, sub, rows=[*computed, *plan.owners]) if sub else {}
            out = splice(raw, computed, {i: r.outputs for i, r in reused.items()}, n)
        else:
            rows = [*range(n), *plan.owners] if plan.crops else None
            out = self._frame(frame, [*crops, *plan.crops], rows=rows)
        t0 = time.perf_counter()
        apart = self._apart(crops, top_down)
        estimates = decode_targets(out, crops, g, given)
        estimates, held = close_contact(
            self.states, estimates, searching, out, crops, g, cfg, top_down
        )
        prev = np.stack([st.center for st in self.states])
        estimates = resolve_collisions(estimates, prev, out, crops, g, cfg, top_down=top_down)
        if not top_down:
            holds = [
                not st.lost and not e.hold and e.box_score >= cfg.lost_threshold
                for st, e in zip(self.states, estimates)
            ]
            estimates = refuse_drift(estimates, prev, holds, out, crops, g, cfg)
        outcomes = {}
        if searching:
            outcomes = settle(self.states, searching, estimates, crops, plan, out, held, g, cfg)
        to_update, results = [], []
        for i, (st, crop, est) in enumerate(zip(self.states, crops, estimates)):
            slot, row, oc = None, i, outcomes.get(i)
            if oc is not None and not oc.found:
                self.states[i] = new = stay_lost(st, oc.search)
                results.append(
                    TargetResult(
                        st.target_id,
                        oc.estimate.box_xyxy,
                        float(oc.estimate.box_score),
                        oc.estimate.keypoints,
                        False,
                        True,
                    )
                )
                continue
            if oc is not None:
                est, row, crop = oc.estimate, oc.row, oc.crop
            if update_due(st, est, cfg):
                slot = memory_slot(out["feat"][row], crop, est.anchor_xyxy, g)
                to_update.append(i)
            new = advance(st, est, slot, cfg)
            reacquired = oc is not None and oc.reacquired
            ref = None
            if (apart[i] and slot is None and not new.lost and not reacquired and oc is None
                    and not (est.hold or est.blocked or est.contested)):  # fmt: skip
                ref = (
                    dataclasses.replace(reused[i], reuses=reused[i].reuses + 1)
                    if i in reused
                    else reference_of(frame, crop, out, row, est, self._border)
                )
            self.states[i] = new = dataclasses.replace(new, reference=ref)
            self.stats.reacquired += int(reacquired)
            self.stats.contested += int(est.contested)
            results.append(
                TargetResult(
                    st.target_id,
                    est.box_xyxy,
                    float(est.box_score),
                    est.keypoints,
                    slot is not None,
                    new.lost,
                    reacquired,
                    est.contested,
                    i in reused,
                )
            )
        results = report_lost(results, self.states)
        self.stats.add("postprocess", t0)
        self.stats.memory_target_updates += len(to_update)
        if not cfg.full_recompute:
            self._run_memory(to_update, [self.states[i].memory for i in to_update])
        self.stats.frames += 1
        self.stats.target_frames += n
        self.stats.reused += len(reused)
        if searching:
            self.stats.search_frames += 1
            self.stats.search_crops += len(plan.crops)
            self.stats.search_seconds += time.perf_counter() - t_step
        return FrameResult(self.frame_index, tuple(results))

    def _still(
        self, frame: np.ndarray, crops: Sequence[Crop], top_down: bool
    ) -> dict[int, Reference]:
        """The targets that reuse their reference on this frame (:func:`still_targets`);
        this frame's background updates the noise."""
        cfg = self.config
        if not cfg.reuse or top_down or cfg.full_recompute:
            return {}
        t0 = time.perf_counter()
        chosen, self._noise = still_targets(
            frame, self.states, crops, cfg, self._noise, self._border
        )
        self.stats.add("crop", t0)
        return chosen

    def _apart(self, crops: Sequence[Crop], top_down: bool) -> list[bool]:
        """Per target: may this frame become its reference (reuse on, its crop apart)?"""
        cfg = self.config
        if not cfg.reuse or top_down or cfg.full_recompute:
            return [False] * len(crops)
        return [not o for o in crops_overlap([[crop_box(c)] for c in crops])]

    def _plan_search(self, frame: np.ndarray, searching: list[int]) -> SearchPlan:
        """This frame's search crops for the lost targets (proposals first on a static camera)."""
        blobs = self.proposer(frame) if self.proposer is not None else None
        held = np.array(
            [center_size_to_xyxy(st.center, st.size) for st in self.states if not st.lost]
        ).reshape(-1, 4)
        plan = plan_search(
            self.states,
            searching,
            (frame.shape[1], frame.shape[0]),
            self.spec.geometry,
            self.config,
            blobs,
            held,
            self.frame_index,
        )
        return plan

    def rescale(self, width: int, height: int) -> None:
        """Follow the scene onto frames of ``width`` x ``height`` (e.g. an image folder of two
        cameras' sizes): every target's positions and sizes are mapped by the per-axis size
        ratio (:func:`steptrack.tracking.rescale.rescale_state`; the crop-based memory is kept), and
        later frames must have the new size.

        Raises:
            InputError: before :meth:`init`, or a size that is not positive.
        """
        if self._size is None:
            raise InputError("Tracker.rescale() called before init()")
        if not (is_number(width) and is_number(height)) or int(width) < 1 or int(height) < 1:
            raise InputError(f"frame size must be positive, got {width}x{height}")
        ratio = size_ratio((self._size[1], self._size[0]), (int(width), int(height)))
        self.states = [rescale_state(st, ratio) for st in self.states]
        self._size = (int(height), int(width))

    def _same_size(self, frame: np.ndarray) -> np.ndarray:
        """``frame``, when it has the current size (boxes live in its pixels)."""
        if self._size is not None and frame.shape[:2] != self._size:
            h, w = self._size
            raise InputError(
                f"frame is {frame.shape[1]}x{frame.shape[0]}, but tracking started "
                f"on {w}x{h} frames; rescale() or init() again for another size"
            )
        return frame

    def snapshot(self) -> TrackerState:
        """The tracker's state now (targets, frame number, frame size, border), for :meth:`restore`.

        Raises:
            InputError: before :meth:`init`.
        """
        if not self.states or self._size is None:
            raise InputError("Tracker.snapshot() called before init()")
        border = tuple(float(v) for v in np.atleast_1d(self._border))
        return TrackerState(
            self.spec.name, self.frame_index, self._size, border, tuple(self.states), self._noise
        )

    def restore(self, state: TrackerState) -> None:
        """Put a :meth:`snapshot` back; the memory graph rebuilds the cache from its memory frames.

        Raises:
            InputError: a state of another model, or without targets.
        """
        if state.model != self.spec.name:
            raise InputError(
                f"the tracker state is of model {state.model!r}, not {self.spec.name!r}"
            )
        if not state.targets:
            raise InputError("the tracker state has no targets")
        h, w = state.frame_size
        self._size = (int(h), int(w))
        border = tuple(float(v) for v in state.border)
        self._border = border if len(border) > 1 else border[0]
        self.stats = Stats()
        self.frame_index = int(state.frame_index)
        self.states = list(state.targets)
        self._noise = state.noise
        self.cache = self.runner.zero_cache(len(self.states))
        self._run_memory(range(len(self.states)), [st.memory for st in self.states])

    def reset(self) -> None:
        """Forget all targets."""
        self.states, self.cache, self.frame_index = [], {}, -1
        self._size, self._noise = None, None

    def __enter__(self) -> Tracker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.reset()
