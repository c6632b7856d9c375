"""Targets lost at start: a first-frame box that holds no animal, or a stale one (a stream
joined late, a resumed run whose animals moved), loses its target within a few frames, and
the tracker may later re-acquire the targets crosswise. :class:`StartCheck` (a sink) says
so once per target: one warning line in the log (printed with ``--quiet`` too), a flag on
the status page and in ``live.json``.

:class:`BoxCheck` refuses such boxes before any row is written: on the first frame the
network looks at each given box (the init pass, :attr:`steptrack.Tracker.init_scores`), and a
box where it finds no animal ends the run with one line. A box holds an animal when the
network finds one there: a box score of at least the tracker's ``lost_threshold`` (under
it a tracked target is called lost, so the box would be a target lost on its first frame),
centred inside the given box (an empty box beside an animal finds that animal, outside it).
Boxes drawn by hand are tighter, looser or off-centre next to the training box rule, so
the found box's overlap with the given one is not asked. Measured on the flies training
frames (0-2399, every 60th; one box at a time; ``benchmarks/box_check.py``, flies v7): all
320 good boxes pass (80 label boxes, and each shrunk to 0.6x, grown to 1.5x and moved by 20%
of its size; box scores 0.37-0.99), 45 of 160 boxes of the same sizes placed away from both
flies pass.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import InputError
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


def empty_boxes(
    ids: Sequence[str],
    given: np.ndarray,
    scores: Sequence[float],
    found: Sequence[np.ndarray],
    threshold: float,
) -> list[str]:
    """The ids whose given ``(T, 4)`` xyxy box holds no animal by the network's ``scores``
    and ``found`` xyxy boxes on the same frame (module doc)."""
    bad = []
    for tid, g, s, f in zip(ids, np.asarray(given, float), scores, found):
        cx, cy = (f[0] + f[2]) / 2, (f[1] + f[3]) / 2
        if not (s >= threshold and g[0] <= cx <= g[2] and g[1] <= cy <= g[3]):
            bad.append(tid)
    return bad


def holds_no_animal(tracker: Any, frame: np.ndarray, boxes_xywh: np.ndarray) -> str | None:
    """What is wrong with these boxes on ``frame`` (``tracker`` is initialised on it, as a
    run's first frame would initialise it), or None when each holds an animal: the check
    of the boxes drawn on the status page, before the run starts."""
    result = tracker.init(frame, boxes_xywh)
    ids = [t.target_id for t in result.targets]
    given = np.stack([t.box_xyxy for t in result.targets])
    scores = tracker.init_scores
    bad = empty_boxes(ids, given, scores, tracker.init_boxes, tracker.config.lost_threshold)
    if not bad:
        return None
    which = ", ".join(f"{t} (box score {scores[ids.index(t)]:.2f})" for t in bad)
    return f"box(es) {which} hold no animal: draw them again, around an animal"


class BoxCheck:
    """The first frame's boxes must hold animals, else the run ends before any row (module
    doc); ``tracker`` is the run's :class:`steptrack.Tracker` (its ``init_scores`` and
    ``init_boxes``), ``threshold`` its ``lost_threshold``."""

    def __init__(self, tracker: Any, threshold: float) -> None:
        self.tracker, self.threshold = tracker, threshold
        self.done = False

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        if self.done or result is None:
            return
        self.done = True
        ids = [t.target_id for t in result.targets]
        given = np.stack([t.box_xyxy for t in result.targets])
        scores, found = self.tracker.init_scores, self.tracker.init_boxes
        bad = empty_boxes(ids, given, scores, found, self.threshold)
        if not bad:
            return
        score = {t: s for t, s in zip(ids, scores)}
        which = ", ".join(f"{t} (box score {score[t]:.2f})" for t in bad)
        raise InputError(f"frame {frame_index}: the box of target(s) {which} holds no "
                         "animal (stale boxes? a stream joined late): start with --init auto "
                         f"--targets {len(ids)} or draw the boxes on the status page (--init "
                         "page --serve PORT); --no-box-check starts anyway")  # fmt: skip

    def close(self) -> None:
        """Nothing to finish."""

    def abort(self) -> None:
        """Nothing to undo."""
