"""Frozen per-frame results returned by the Tracker."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TargetResult:
    """One target on one frame, in image coordinates."""

    target_id: str
    box_xyxy: np.ndarray  # (4,) float64
    box_score: float
    keypoints: np.ndarray  # (K, 3): x, y, score
    memory_updated: bool
    lost: bool
    reacquired: bool = False  # left the lost state on this frame by the wide search
    contested: bool = False  # its decoding slid onto another target's animal and was refused
    reused: bool = False  # still: the outputs of its last computed frame (tracking/change.py)


@dataclass(frozen=True)
class FrameResult:
    """All targets on one frame, in the order they were given to ``init``."""

    frame_index: int
    targets: tuple[TargetResult, ...]

    def __iter__(self) -> Iterator[TargetResult]:
        return iter(self.targets)

    def __len__(self) -> int:
        return len(self.targets)

    def __getitem__(self, i: int) -> TargetResult:
        return self.targets[i]

    @property
    def reacquired(self) -> tuple[str, ...]:
        """Ids of the targets re-acquired on this frame."""
        return tuple(t.target_id for t in self.targets if t.reacquired)

    def by_id(self, target_id: str) -> TargetResult:
        for t in self.targets:
            if t.target_id == target_id:
                return t
        raise KeyError(target_id)
