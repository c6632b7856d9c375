"""The tidy tracks CSV: one row per frame and target (see notes/CONTRACTS.md).

Columns: ``frame,target,x1,y1,x2,y2,box_score,lost,memory_update,decode_failed,reacquired,
contested,reused``, then
``<kp>_x,<kp>_y,<kp>_score`` per keypoint. Missing values are written as ``nan``.
``TracksWriter`` writes ``<path>.partial`` and renames it to ``path`` only when the run
finished, so a final file is never partial; a failed write (a full disk) is a one-line
:class:`~steptrack.errors.OutputError`. :func:`last_complete_frame` cuts a ``.partial`` back
to whole frames for ``--resume``. The reader is :mod:`steptrack.io.tracks_read`.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError
from ..files.atomic import open_nofollow, write_failed
from ..files.records import PARTIAL_SUFFIX as PARTIAL_SUFFIX  # named with the record files
from ..files.records import partial_path as partial_path
from ..results import FrameResult

log = logging.getLogger(__name__)

BASE_COLUMNS = (
    "frame",
    "target",
    "x1",
    "y1",
    "x2",
    "y2",
    "box_score",
    "lost",
    "memory_update",
    "decode_failed",
    "reacquired",
    "contested",
    "reused",
)
#: Absent from files of older versions (read as 0).
OPTIONAL_COLUMNS = ("decode_failed", "reacquired", "contested", "reused")
NAN_TEXT = "nan"


def header(keypoint_names: Sequence[str]) -> list[str]:
    """The column names for these keypoints, in file order."""
    cols = list(BASE_COLUMNS)
    for k in keypoint_names:
        cols += [f"{k}_x", f"{k}_y", f"{k}_score"]
    return cols


@dataclass(frozen=True)
class Row:
    """One numeric row before formatting; NaN marks missing values."""

    frame: int
    target: str
    box_xyxy: np.ndarray  # (4,)
    box_score: float
    lost: bool
    memory_update: bool
    decode_failed: bool
    keypoints: np.ndarray  # (K, 3)
    reacquired: bool = False
    contested: bool = (
        False  # its decoding slid onto another target's animal (steptrack.tracking.drift)
    )
    reused: bool = False  # still: its last computed frame's outputs (steptrack.tracking.change)


def rows_for(
    frame_index: int,
    result: FrameResult | None,
    target_ids: Sequence[str],
    num_keypoints: int | None = None,
    pcutoff: float | None = None,
) -> list[Row]:
    """The rows of one frame, one per target in ``target_ids`` order.

    ``result=None`` means the frame failed to decode: every target gets NaN values and
    ``decode_failed``. With ``pcutoff``, keypoints scoring below it get NaN x, y (the score
    is kept). A target missing from ``result`` gets a NaN row. ``num_keypoints`` defaults
    to the result's; it is needed when ``result`` is None.
    """
    rows: list[Row] = []
    by_id = {} if result is None else {t.target_id: t for t in result.targets}
    if num_keypoints is None:
        if not by_id:
            raise ValueError("num_keypoints is needed for a frame without results")
        num_keypoints = len(next(iter(by_id.values())).keypoints)
    for tid in target_ids:
        t = by_id.get(tid)
        if t is None:
            rows.append(
                Row(
                    frame=int(frame_index),
                    target=str(tid),
                    box_xyxy=np.full(4, np.nan),
                    box_score=math.nan,
                    lost=False,
                    memory_update=False,
                    decode_failed=result is None,
                    keypoints=np.full((num_keypoints, 3), np.nan),
                )
            )
            continue
        kp = np.array(t.keypoints, dtype=np.float64).reshape(-1, 3)
        if kp.shape[0] != num_keypoints:
            raise ValueError(f"target {tid} has {kp.shape[0]} keypoints, expected {num_keypoints}")
        if pcutoff is not None:
            with np.errstate(invalid="ignore"):
                low = ~(kp[:, 2] >= pcutoff)
            kp[low, :2] = np.nan
        rows.append(
            Row(
                frame=int(frame_index),
                target=str(tid),
                box_xyxy=np.asarray(t.box_xyxy, dtype=np.float64).reshape(4),
                box_score=float(t.box_score),
                lost=bool(t.lost),
                memory_update=bool(t.memory_updated),
                decode_failed=False,
                keypoints=kp,
                reacquired=bool(getattr(t, "reacquired", False)),
                contested=bool(getattr(t, "contested", False)),
                reused=bool(getattr(t, "reused", False)),
            )
        )
    return rows


def _f(value: float, fmt: str) -> str:
    return NAN_TEXT if not math.isfinite(value) else fmt % value


def format_row(row: Row) -> str:
    """One CSV line (with newline) for ``row``; coordinates '%.3f', scores '%.4f'."""
    b = row.box_xyxy
    parts = [
        str(row.frame),
        _csv_field(row.target),
        _f(b[0], "%.3f"),
        _f(b[1], "%.3f"),
        _f(b[2], "%.3f"),
        _f(b[3], "%.3f"),
        _f(row.box_score, "%.4f"),
        "1" if row.lost else "0",
        "1" if row.memory_update else "0",
        "1" if row.decode_failed else "0",
        "1" if row.reacquired else "0",
        "1" if row.contested else "0",
        "1" if row.reused else "0",
    ]
    for x, y, s in row.keypoints:
        parts += [_f(x, "%.3f"), _f(y, "%.3f"), _f(s, "%.4f")]
    return ",".join(parts) + "\n"


def _csv_field(text: str) -> str:
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


class TracksWriter:
    """Stream rows to ``<path>.partial``; ``close(success=True)`` renames it to ``path``.

    Args:
        path: the final CSV path.
        keypoint_names: keypoint order of the columns.
        resume: append to an existing ``.partial`` (already truncated to whole frames by
            :func:`last_complete_frame`) instead of starting a new one.
        pcutoff: mask keypoints scoring below this (x, y -> NaN).
        flush_every: write buffered rows to disk every this many frames.
    """

    def __init__(
        self,
        path: str | Path,
        keypoint_names: Sequence[str],
        resume: bool = False,
        pcutoff: float | None = None,
        flush_every: int = 25,
    ) -> None:
        self.path = Path(path)
        self.partial = partial_path(self.path)
        self.keypoint_names = tuple(keypoint_names)
        self.pcutoff = pcutoff
        self.flush_every = max(1, int(flush_every))
        self._buffer: list[str] = []
        self._frames_buffered = 0
        self.frames_written = 0
        head = ",".join(header(self.keypoint_names)) + "\n"
        try:
            if resume and self.partial.exists():
                with open(self.partial, encoding="utf-8", newline="") as f:
                    first = f.readline()
                if first != head:
                    raise InputError(
                        f"{self.partial}: columns differ from this run's (other model or "
                        "keypoints?); delete it or run without --resume"
                    )
                self._file = open(
                    open_nofollow(self.partial, append=True), "a", encoding="utf-8", newline=""
                )
            else:
                self._file = open(open_nofollow(self.partial), "w", encoding="utf-8", newline="")
                self._file.write(head)
                self._file.flush()
        except OSError as e:
            raise write_failed(self.partial, e.strerror) from None
        self.closed = False
        self.committed = False

    def write(
        self, frame_index: int, result: FrameResult | None, target_ids: Sequence[str]
    ) -> None:
        """Add one frame's rows (``result=None``: the frame failed to decode)."""
        for row in rows_for(
            frame_index, result, target_ids, len(self.keypoint_names), self.pcutoff
        ):
            self._buffer.append(format_row(row))
        self._frames_buffered += 1
        self.frames_written += 1
        if self._frames_buffered >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Write buffered rows and flush them to the OS.

        Raises:
            OutputError: the write failed (e.g. the disk is full).
        """
        try:
            if self._buffer:
                text = "".join(self._buffer)
                self._buffer.clear()
                self._file.write(text)
            self._frames_buffered = 0
            self._file.flush()
        except OSError as e:
            raise write_failed(self.partial, e.strerror) from None

    def finish(self) -> None:
        """Flush, fsync and close the ``.partial`` (still under its temporary name).

        Raises:
            OutputError: a write, the sync or the close failed.
        """
        if self.closed:
            return
        self.closed = True
        try:
            self.flush()
            try:
                os.fsync(self._file.fileno())
                self._file.close()
            except OSError as e:
                raise write_failed(self.partial, e.strerror) from None
        finally:
            self._discard_file()

    def commit(self) -> Path:
        """Rename the finished ``.partial`` to the final path (once)."""
        if not self.committed:
            try:
                os.replace(self.partial, self.path)
            except OSError as e:
                raise OutputError(
                    f"{self.path}: cannot rename {self.partial} there ({e.strerror})"
                ) from None
            self.committed = True
        return self.path

    def _discard_file(self) -> None:
        """Close the file without raising; rows a failed write lost are cut on resume."""
        try:
            self._file.close()
        except OSError:
            pass

    def close(self, success: bool = True) -> Path:
        """Finish: on success rename to the final path, else keep the ``.partial``.

        Returns:
            The path that now holds the rows.
        """
        if success:
            self.finish()
            return self.commit()
        if not self.closed:
            self.closed = True
            try:
                self.flush()
            except OutputError as e:
                log.debug("%s", e)
            finally:
                self._discard_file()
        return self.partial

    def __enter__(self) -> TracksWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(success=exc_type is None)


def last_complete_frame(partial: str | Path, n_targets: int) -> int | None:
    """Truncate a ``.partial`` tracks file to its last whole frame and return that frame.

    A frame is whole when all ``n_targets`` rows are present and every line is complete
    (newline-terminated, right number of fields). Anything after the last whole frame is
    cut off the file. Returns ``None`` when no frame is whole (the file keeps its header).

    Raises:
        InputError: the file has no valid header.
    """
    p = Path(partial)
    with open(p, "rb") as f:
        data = f.read()
    lines = data.split(b"\n")
    # The last element is b"" when the file ends with a newline, else a torn line.
    complete = lines[:-1]
    if not complete:
        raise InputError(f"{p}: not a steptrack tracks file (no header)")
    head = complete[0].decode("utf-8", errors="replace").split(",")
    if tuple(head[: len(BASE_COLUMNS)]) != BASE_COLUMNS:
        raise InputError(f"{p}: not a steptrack tracks file")
    n_fields = len(head)
    offset = len(complete[0]) + 1
    keep_until = offset  # byte offset after the last whole frame
    last_whole: int | None = None
    cur_frame: int | None = None
    cur_rows = 0
    for raw in complete[1:]:
        fields = next(csv.reader([raw.decode("utf-8", errors="replace")]), [])
        if len(fields) != n_fields:
            break
        try:
            frame = int(fields[0])
        except ValueError:
            break
        if frame != cur_frame:
            if cur_frame is not None and cur_rows != n_targets:
                break
            cur_frame, cur_rows = frame, 0
        cur_rows += 1
        offset += len(raw) + 1
        if cur_rows == n_targets:
            last_whole = cur_frame
            keep_until = offset
        elif cur_rows > n_targets:
            raise InputError(f"{p}: frame {frame} has more than {n_targets} rows")
    if keep_until < len(data):
        log.info("%s: dropping %d bytes after frame %s", p, len(data) - keep_until, last_whole)
        with open(p, "r+b") as f:
            f.truncate(keep_until)
    return last_whole
