"""What a :class:`~steptrack.tracking.tracker.Tracker` keeps and counts, apart from it.

:class:`TrackerState` is a tracker between two frames (``Tracker.snapshot`` makes one,
``Tracker.restore`` puts it back; :mod:`steptrack.live.snapshot` writes it to
``state.npz``); :class:`Stats` holds the per-stage times and counters that benchmarks and
summaries read. Both are importable from :mod:`steptrack.tracking.tracker` too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from .step import TargetState


@dataclass
class Stats:
    """Per-stage times (seconds, summed) and counters, for benchmarks and summaries.

    Times include the frame and memory passes of ``init`` and ``reinit``; ``frames`` and
    ``target_frames`` count ``step`` calls only.
    """

    times: dict[str, float] = field(
        default_factory=lambda: {
            "crop": 0.0,
            "frame_graph": 0.0,
            "memory_graph": 0.0,
            "postprocess": 0.0,
        }
    )
    frames: int = 0
    target_frames: int = 0
    memory_runs: int = 0  # memory-graph calls
    memory_target_runs: int = 0  # target rows through the memory graph
    memory_target_updates: int = 0  # memory updates decided by the confidence rule
    reinit_targets: int = 0  # targets restarted by reinit
    search_frames: int = 0  # steps with at least one target searching (lost)
    search_crops: int = 0  # extra crops scored by the search
    reacquired: int = 0  # targets taken back by the wide search
    contested: int = 0  # target frames refused for sliding onto a held animal (tracking/drift.py)
    search_seconds: float = 0.0  # time of those steps, whole (ms per lost frame)
    reused: int = 0  # target frames that reused their last computed outputs (tracking/change.py)

    def add(self, key: str, t0: float) -> float:
        """Add the time since ``t0`` to ``key``; returns now (the next stage's start)."""
        t = time.perf_counter()
        self.times[key] += t - t0
        return t


@dataclass(frozen=True)
class TrackerState:
    """A tracker between two frames (:meth:`~steptrack.tracking.tracker.Tracker.snapshot`), to put back with :meth:`~steptrack.tracking.tracker.Tracker.restore`.

    The cache is not kept: it is a function of the targets' memory frames, and
    :meth:`~steptrack.tracking.tracker.Tracker.restore` rebuilds it with the memory graph.

    Attributes:
        model: the bundle's name (a state is restored only on a tracker of the same model).
        frame_index: the number of the last frame tracked.
        frame_size: (height, width) of the frames the boxes are in.
        border: the colour outside the image in crops (the init frame's mean, BGR).
        targets: one state per target, in the tracker's order.
        noise: the change test's noise level so far (:mod:`steptrack.tracking.change`).
    """

    model: str
    frame_index: int
    frame_size: tuple[int, int]
    border: tuple[float, ...]
    targets: tuple[TargetState, ...]
    noise: float | None = None
