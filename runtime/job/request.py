"""What a tracking job asks for (:class:`TrackJob`) and what a finished one reports.

A :class:`TrackJob` is plain values (paths, boxes, numbers, the tracker's settings), frozen
and picklable: ``steptrack track`` parses its command line into one, ``steptrack batch``
sends one to each worker as it is, and :func:`track` makes one from keyword arguments.
Its own values are checked on construction (:class:`~steptrack.errors.ParameterError`
naming the field; a front end names its option instead); everything that needs the files
(the video, the boxes on the start frame, the model, the outputs) is checked by
:func:`steptrack.job.run` before any file is written.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..checks import check_threads
from ..errors import ParameterError
from ..io.boxes import BoxSpec, parse_box
from ..model.bundle import DEFAULT_MODEL
from ..tracker_config import TrackerConfig

__all__ = ["RunSummary", "TrackJob", "as_boxes"]


@dataclass(frozen=True)
class TrackJob:
    """One tracking run, as asked for.

    Attributes:
        source: a video file or a folder of images.
        boxes: a boxes file (JSON or CSV, :mod:`steptrack.io.boxes`) or the targets' boxes
            on the start frame; None: find ``targets`` animals automatically.
        targets: how many animals automatic initialisation looks for.
        init_frame: the frame automatic initialisation looks on (it becomes the start).
        model: a shipped bundle name or a bundle folder.
        precision: the graph precision (default: the bundle's).
        threads: onnxruntime threads of the runner (default: the CPU count, at most 8).
        out: the tracks CSV (default: ``./<video stem>.tracks.csv``).
        dlc, slp, video_out: also a DeepLabCut file, a SLEAP file, an overlay video.
        start_frame: the first frame (default: the boxes file's frame, else 0).
        max_frames: track at most this many frames.
        reinit: a reinit file (restart targets from new boxes on later frames).
        static_camera: look for a lost target on a background model's foreground first.
        resume: continue the ``.partial`` of an interrupted run with the same record.
        overwrite: replace existing outputs that are steptrack outputs of the same kind
            (:mod:`steptrack.files.outputs`); without it an existing output is refused.
        quiet: no progress bar.
        settings: :class:`~steptrack.TrackerConfig` settings over the bundle's (``tau``...).
    """

    source: Path
    boxes: Path | tuple[BoxSpec, ...] | None = None
    targets: int | None = None
    init_frame: int | None = None
    model: str = DEFAULT_MODEL
    precision: str | None = None
    threads: int | None = None
    out: Path | None = None
    dlc: Path | None = None
    slp: Path | None = None
    video_out: Path | None = None
    start_frame: int | None = None
    max_frames: int | None = None
    reinit: Path | None = None
    static_camera: bool = False
    resume: bool = False
    overwrite: bool = False
    quiet: bool = False
    settings: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.source is None:
            raise ParameterError(
                "source", "{name} is missing: give a video file or a folder of images"
            )
        for name in ("source", "out", "dlc", "slp", "video_out", "reinit"):
            v = getattr(self, name)
            if v is not None:
                if not isinstance(v, str | os.PathLike) or isinstance(v, bytes):
                    raise ParameterError(name, f"{{name}} must be a path (str or Path), got {v!r}")
                object.__setattr__(self, name, Path(v))
        object.__setattr__(self, "model", str(self.model))
        settings = dict(self.settings)
        if "threads" in settings:  # before issue 31 a tracker setting; for one release
            warnings.warn(
                "TrackJob(settings={'threads': N}) is deprecated: threads is the "
                "runner's option, TrackJob(threads=N)",
                DeprecationWarning,
                stacklevel=3,
            )
            moved = settings.pop("threads")
            if self.threads is None:
                object.__setattr__(self, "threads", moved)
        object.__setattr__(self, "settings", settings)
        object.__setattr__(self, "threads", check_threads(self.threads))
        if isinstance(self.boxes, str | Path):
            object.__setattr__(self, "boxes", Path(self.boxes))
        elif self.boxes is not None:
            object.__setattr__(self, "boxes", as_boxes(self.boxes))
        for name, low in (("start_frame", 0), ("max_frames", 1), ("targets", 1), ("init_frame", 0)):
            v = getattr(self, name)
            if v is not None and (
                isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low
            ):
                raise ParameterError(name, f"{{name}} must be an integer >= {low}, got {v!r}")
        if self.boxes is None and self.targets is None:
            raise ParameterError(
                "targets", "give the targets' boxes, or {name} N to find N animals automatically"
            )
        from ..checks import check_target_count

        if isinstance(self.boxes, tuple):
            check_target_count(len(self.boxes), "boxes")
        if self.targets is not None:
            check_target_count(int(self.targets), "targets")
        if self.boxes is not None and (self.targets is not None or self.init_frame is not None):
            bad = "targets" if self.targets is not None else "init_frame"
            raise ParameterError(bad, "{name} goes with automatic initialisation (no boxes)")
        TrackerConfig().replace(**self.settings)  # unknown names and ranges, once

    @property
    def init(self) -> str:
        """``"auto"`` (automatic initialisation) or ``"boxes"``."""
        return "auto" if self.boxes is None else "boxes"

    def inputs(self) -> list[tuple[str, Path]]:
        """(what, path) of the files the job reads besides the video and the model."""
        out = [("boxes file", self.boxes)] if isinstance(self.boxes, Path) else []
        return out + ([("reinit file", self.reinit)] if self.reinit is not None else [])


def as_boxes(boxes: Any) -> tuple[BoxSpec, ...]:
    """Boxes given in code: ``{id: [x, y, w, h]}``, (N, 4) x, y, w, h (ids 0, 1, ...) or
    :class:`BoxSpec` items; ParameterError names ``boxes``."""
    if isinstance(boxes, Mapping):
        items = [(str(k), v) for k, v in boxes.items()]
    else:
        seq: list[Any] = (
            list(boxes) if not isinstance(boxes, np.ndarray) or boxes.ndim > 1 else [boxes]
        )
        if seq and all(isinstance(b, BoxSpec) for b in seq):
            return tuple(seq)
        items = [(str(i), b) for i, b in enumerate(seq)]
    if not items:
        raise ParameterError("boxes", "{name} is empty: give at least one target's box")
    try:
        return tuple(BoxSpec(t, parse_box(list(b), f"box of target {t!r}")) for t, b in items)
    except TypeError:
        raise ParameterError("boxes", f"{{name}} must be x, y, w, h boxes, got {boxes!r}") from None


@dataclass(frozen=True)
class RunSummary:
    """What a finished job did.

    Attributes:
        tracks: the tracks CSV.
        written: every file written, tracks first.
        status: ``"done"`` (tracked), ``"extras"`` (the CSV was complete; the DLC / SLEAP
            files were written) or ``"complete"`` (resumed a finished run: nothing to do).
        frames: frames read (decode failures included); targets: the target count.
        seconds: tracking time; updates, lost, reacquired: target-frame counts; failed:
            frames that failed to decode; reused: target-frames the change test gave their
            last computed outputs.
    """

    tracks: Path
    written: tuple[Path, ...] = ()
    status: str = "done"
    frames: int = 0
    targets: int = 0
    seconds: float = 0.0
    updates: int = 0
    lost: int = 0
    reacquired: int = 0
    failed: int = 0
    reused: int = 0

    @property
    def fps(self) -> float:
        """Frames per second of tracking (NaN when nothing was tracked)."""
        return self.frames / self.seconds if self.seconds > 0 else float("nan")
