"""The labelled-data types every label reader returns, and the helpers the readers share.

:class:`PoseData` holds keypoint names, skeleton edges and :class:`LabeledFrame` s of
:class:`Instance` s; the readers are :mod:`steptrack.labels.readers` (SLEAP, COCO, dispatch)
and :mod:`steptrack.labels.dlc_labels` (DeepLabCut), which both build on this module.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

log = logging.getLogger("steptrack.labels.readers")

__all__ = ["Instance", "LabeledFrame", "PoseData", "check_file", "edges_from_names"]


@dataclass(frozen=True)
class Instance:
    """One annotated animal: (K, 2) keypoints (NaN = missing), optional track and box."""

    keypoints: np.ndarray
    track: str | None = None
    box_xyxy: np.ndarray | None = None


@dataclass(frozen=True)
class LabeledFrame:
    """The instances annotated on one frame of ``source`` (absolute path)."""

    source: str
    frame_index: int
    instances: tuple[Instance, ...]


@dataclass
class PoseData:
    """A labelled data set: keypoint names, skeleton edges and frames."""

    keypoint_names: tuple[str, ...]
    skeleton: tuple[tuple[int, int], ...]
    frames: list[LabeledFrame]
    is_video: bool

    @property
    def num_keypoints(self) -> int:
        """K, the number of keypoints per instance."""
        return len(self.keypoint_names)

    @property
    def tracks(self) -> tuple[str, ...]:
        """Distinct track names, in order of first appearance."""
        seen: dict[str, None] = {}
        for f in self.frames:
            for inst in f.instances:
                if inst.track is not None:
                    seen.setdefault(inst.track, None)
        return tuple(seen)


# --------------------------------------------------------------------------- helpers


def check_file(path: str | os.PathLike) -> Path:
    """The label file's absolute path, else InputError (it does not exist)."""
    p = Path(path).expanduser()
    if not p.exists():
        raise InputError(f"label file not found: {p}")
    return p.resolve()


def edges_from_names(
    pairs: Sequence[Sequence[str]], names: Sequence[str], where: Path
) -> tuple[tuple[int, int], ...]:
    """Map named skeleton edges to index pairs, skipping unknown names."""
    index = {n: i for i, n in enumerate(names)}
    out = []
    for pair in pairs:
        if len(pair) != 2 or pair[0] not in index or pair[1] not in index:
            log.warning("%s: skipping skeleton edge %s (unknown bodypart)", where, list(pair))
            continue
        out.append((index[pair[0]], index[pair[1]]))
    return tuple(out)
