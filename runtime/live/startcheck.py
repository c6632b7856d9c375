"""Targets lost at start: a first-frame box that holds no animal, or a stale one (a stream
joined late, a resumed run whose animals moved), loses its target within a few frames, and
the tracker may later re-acquire the targets crosswise. :class:`StartCheck` (a sink) says
so once per target: one warning line in the log (printed with ``--quiet`` too), a flag on
the status page and in ``live.json``.
"""

from __future__ import annotations

import logging

import numpy as np

from ..results import FrameResult

log = logging.getLogger(__name__)

START_FRAMES = 50  # a target lost within this many tracked frames after init is "lost at start"


class StartCheck:
    """Flags the targets lost within the first :data:`START_FRAMES` tracked frames."""

    def __init__(self, frames: int = START_FRAMES) -> None:
        self.frames = frames
        self.seen = 0  # tracked frames so far (the init frame is the first)
        self.lost_at_start: dict[str, int] = {}  # target id -> frame it was lost on
        self.best: dict[str, float] = {}  # the best box score after init, per target

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        if result is None or self.seen > self.frames:
            return
        self.seen += 1
        for t in result.targets:
            if self.seen > 1 and np.isfinite(t.box_score):
                self.best[t.target_id] = max(self.best.get(t.target_id, 0.0), float(t.box_score))
            if t.lost and t.target_id not in self.lost_at_start and self.seen <= self.frames:
                self.lost_at_start[t.target_id] = frame_index
                log.warning("target %s lost at start (frame %d, tracked frame %d of the run; "
                            "best box score %.2f): its first box may hold no animal or be "
                            "stale; if it is re-acquired, check its identity",
                            t.target_id, frame_index, self.seen,
                            self.best.get(t.target_id, 0.0))  # fmt: skip

    def close(self) -> None:
        """Nothing to finish."""

    def abort(self) -> None:
        """Nothing to undo."""
