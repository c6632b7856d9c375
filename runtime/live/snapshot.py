"""Restart without a person: every target's memory and last box, snapshotted atomically.

:class:`SnapshotSink` writes ``DIR/state.npz`` every ``every_s`` seconds of capture (and at
the end): per target its memory frames (features and box maps), search centre and size,
last confident box, lost flag and update counters, plus the frame number and the frame
size (:meth:`steptrack.Tracker.snapshot`). A run started with ``--resume`` wraps its tracker
in :class:`ResumedTracker`, whose ``init`` puts that state back
(:meth:`steptrack.Tracker.restore`: the memory graph rebuilds the cache from the memory
frames) and steps on the first live frame: the same ids continue from their last boxes, and a
target whose animal has moved is lost there and found again by the wide search.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..files.atomic import atomic_output
from ..files.records import LIVE_STATE
from ..results import FrameResult
from ..tracking.state import TrackerState
from ..tracking.step import MemorySlot, TargetState
from ..tracking.tracker import Tracker
from .timing import FrameClock

log = logging.getLogger(__name__)

STATE_FILE = LIVE_STATE  # io/records.py names the record files
STATE_VERSION = 1
_VECTORS = ("center", "size", "last_good_center", "last_good_size")


def save_state(path: Path, tracker: Tracker, frame_index: int, utc: float) -> None:
    """Write the tracker's :meth:`~steptrack.Tracker.snapshot` to ``path`` atomically, as of
    the source's frame ``frame_index`` (module doc)."""
    state = tracker.snapshot()
    arrays: dict[str, np.ndarray] = {}
    targets = []
    for i, st in enumerate(state.targets):
        for name in _VECTORS:
            arrays[f"t{i}_{name}"] = np.asarray(getattr(st, name), np.float64)
        for j, m in enumerate(st.memory):
            arrays[f"t{i}_m{j}_feat"], arrays[f"t{i}_m{j}_bom"] = m.feat, m.bom
            arrays[f"t{i}_m{j}_bgm"] = m.bgm
        targets.append({"id": st.target_id, "lost": bool(st.lost), "memory": len(st.memory),
                        "frames_since_update": int(st.frames_since_update),
                        "updates": int(st.updates)})  # fmt: skip
    height, width = state.frame_size
    meta = {
        "version": STATE_VERSION,
        "frame": int(frame_index),
        "utc": utc,
        "height": int(height),
        "width": int(width),
        "model": state.model,
        "border": list(state.border),
        "targets": targets,
    }
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]


def load_state(path: Path) -> tuple[dict[str, Any], list[TargetState]]:
    """The snapshot's meta and target states (no search in progress).

    Raises:
        InputError: missing, unreadable or of another version.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            if meta.get("version") != STATE_VERSION:
                raise InputError(f"{path}: snapshot version {meta.get('version')}, "
                                 f"expected {STATE_VERSION}")  # fmt: skip
            states = []
            for i, t in enumerate(meta["targets"]):
                mem = tuple(
                    MemorySlot(z[f"t{i}_m{j}_feat"], z[f"t{i}_m{j}_bom"], z[f"t{i}_m{j}_bgm"])
                    for j in range(t["memory"])
                )
                vec = {n: z[f"t{i}_{n}"] for n in _VECTORS}
                states.append(TargetState(str(t["id"]), memory=mem, lost=bool(t["lost"]),
                                          frames_since_update=int(t["frames_since_update"]),
                                          updates=int(t["updates"]), **vec))  # fmt: skip
    except FileNotFoundError:
        raise InputError(f"{path}: no snapshot to resume from") from None
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"{path}: not a steptrack live snapshot ({e})") from None
    return meta, states


class ResumedTracker:
    """A tracker whose ``init`` puts a snapshot back (:meth:`~steptrack.Tracker.restore`)
    instead of starting from boxes.

    Args:
        tracker: a fresh :class:`~steptrack.Tracker` of the snapshot's model.
        meta, states: from :func:`load_state`.
    """

    def __init__(self, tracker: Tracker, meta: Mapping[str, Any], states: Sequence[TargetState]):
        self.tracker, self.meta, self.states = tracker, dict(meta), list(states)
        self.ids = [s.target_id for s in self.states]
        if meta.get("model") != tracker.spec.name:
            raise InputError(f"the snapshot is of model {meta.get('model')!r}, not "
                             f"{tracker.spec.name!r}; resume with the same --model")  # fmt: skip
        self.state = TrackerState(
            str(meta["model"]),
            int(meta["frame"]),
            (int(meta["height"]), int(meta["width"])),
            tuple(float(v) for v in meta["border"]),
            tuple(self.states),
        )

    def init(
        self, frame: np.ndarray, boxes_xywh: Any, ids: Sequence[str] | None = None
    ) -> FrameResult:
        """Restore the snapshot on this frame (same size as before) and step on it."""
        (h, w), (sh, sw) = frame.shape[:2], self.state.frame_size
        if (h, w) != (sh, sw):
            raise InputError(f"frames are {w}x{h}, the snapshot's were {sw}x{sh}: another camera?")
        self.tracker.restore(self.state)
        return self.tracker.step(frame)

    def step(self, frame: np.ndarray) -> FrameResult:
        return self.tracker.step(frame)

    def reinit(self, frame: np.ndarray, boxes: Mapping[str, np.ndarray]) -> None:
        self.tracker.reinit(frame, boxes)

    def rescale(self, width: int, height: int) -> None:
        self.tracker.rescale(width, height)


class SnapshotSink:
    """Snapshots the tracker every ``every_s`` seconds of capture and at the end."""

    def __init__(self, path: Path, tracker: Tracker, clock: FrameClock, every_s: float = 5.0):
        self.path, self.tracker, self.clock, self.every_s = Path(path), tracker, clock, every_s
        self._last = math.nan
        self._frame = -1
        self.written = 0

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        if result is None or not self.tracker.states:
            return
        self._frame = frame_index
        mono = self.clock.stamp.mono
        if math.isnan(self._last) or mono - self._last >= self.every_s:
            self._save()
            self._last = mono

    def _save(self) -> None:
        save_state(self.path, self.tracker, self._frame, self.clock.stamp.utc)
        self.written += 1

    def close(self) -> None:
        if self._frame >= 0 and self.tracker.states:
            self._save()

    def abort(self) -> None:
        self.close()
