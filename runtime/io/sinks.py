"""The two streaming outputs of a run as :class:`steptrack.tracking.pipeline.Sink` objects.

:class:`TracksSink` streams tidy CSV rows to ``<out>.partial`` (renamed on close, kept on
abort so the run can be resumed); :class:`OverlaySink` draws each frame into a temporary
video (checked and renamed on close, deleted on abort). ``finish`` + ``commit`` split
``close`` in two, so a run can check every output before it renames any. DLC and SLEAP
files are not sinks: they are written from the finished CSV, so a resumed run needs no
state for them.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np

from ..results import FrameResult
from .overlay import OverlayWriter, draw_frame, placeholder_frame
from .tracks import TracksWriter


class _WriterSink:
    """The lifecycle every sink shares, delegated to its writer: ``finish`` (flush and check),
    ``commit`` (rename into place), ``close`` (both) and ``abort`` (the writer's own rule:
    a tracks ``.partial`` is kept for ``--resume``, an overlay temp file is deleted)."""

    writer: TracksWriter | OverlayWriter

    def finish(self) -> None:
        self.writer.finish()

    def commit(self) -> None:
        self.writer.commit()

    def close(self) -> None:
        self.writer.close(success=True)

    def abort(self) -> None:
        self.writer.close(success=False)


class TracksSink(_WriterSink):
    """Tracks CSV rows, one per target and frame.

    Args:
        path: the final CSV path (rows go to ``<path>.partial`` until :meth:`close`).
        keypoint_names: the keypoint columns.
        target_ids: row order within a frame.
        pcutoff: keypoints scoring below it are written as NaN (score kept).
        resume_after: append to an existing ``.partial`` that already holds the frames up
            to this one; frames up to it are not written again.
    """

    writer: TracksWriter

    def __init__(
        self,
        path: Path,
        keypoint_names: Sequence[str],
        target_ids: Sequence[str],
        pcutoff: float | None = None,
        resume_after: int | None = None,
    ) -> None:
        self.ids = list(target_ids)
        self.resume_after = resume_after
        self.writer = TracksWriter(
            path, keypoint_names, resume=resume_after is not None, pcutoff=pcutoff
        )

    @property
    def path(self) -> Path:
        """The final CSV path."""
        return self.writer.path

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        """Add the frame's rows (``result`` None: ``decode_failed`` rows of NaN)."""
        if self.resume_after is None or frame_index > self.resume_after:
            self.writer.write(frame_index, result, self.ids)


class OverlaySink(_WriterSink):
    """An overlay video: boxes, keypoints, skeleton, ids and frame numbers on each frame.

    Args:
        path: the video path (an MJPG ``.avi`` beside it when no mp4 codec opens).
        fps: frame rate (None: 25).
        size: (width, height) of the frames.
        skeleton: keypoint index pairs to join.
        pcutoff: keypoints scoring below it are drawn hollow and grey.
        reserved: the run's inputs and other outputs (never used as temp or fallback names).
    """

    writer: OverlayWriter

    def __init__(
        self,
        path: Path,
        fps: float | None,
        size: tuple[int, int],
        skeleton: Sequence[tuple[int, int]],
        pcutoff: float,
        reserved: Collection[Path] = (),
    ) -> None:
        self.writer = OverlayWriter(path, fps, size, reserved)
        self.size = self.writer.size
        self.skeleton = tuple(skeleton)
        self.pcutoff = pcutoff

    @property
    def path(self) -> Path:
        """Where the video is written (see :class:`OverlayWriter`)."""
        return self.writer.path

    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        """Draw and append the frame (a placeholder when it failed to decode)."""
        if frame is None:
            img = placeholder_frame(self.size[0], self.size[1], frame_index)
        else:
            img = draw_frame(frame, result, frame_index, self.skeleton, self.pcutoff)
        self.writer.write(img)
