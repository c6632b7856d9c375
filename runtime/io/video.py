"""Frame sources: a video file or a folder of images, decoded ahead on a background thread.

``VideoReader`` yields ``(frame_index, frame)`` where ``frame`` is a BGR uint8 array, or
``None`` when that frame failed to decode (never a substitute black frame). A failed read
before the end given by the file header is retried on the following frames, so one corrupt
frame in the middle of a file does not end the video early. A video frame of another size
than the first is corrupt and yielded as ``None``; an image folder's images are yielded at
their own size (a DeepLabCut project's frames may come from two cameras or resolutions;
:meth:`steptrack.Tracker.rescale` follows them). Image folders are listed and
decoded by :mod:`steptrack.io.images` (``IMAGE_SUFFIXES``, ``is_image``, ``list_images`` and
``read_image`` are importable from here too).
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
from collections.abc import Iterator
from pathlib import Path

# FFmpeg prints container errors ("moov atom not found") straight to stderr; keep the
# one-line error contract unless the user asked for FFmpeg's logs explicitly. Must be set
# before the first capture is opened.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ..errors import InputError  # noqa: E402
from .cvlog import quiet_opencv  # noqa: E402
from .images import IMAGE_SUFFIXES, is_image, list_images, open_folder, read_image  # noqa: E402

__all__ = ["IMAGE_SUFFIXES", "VideoReader", "is_image", "list_images", "read_frame", "read_image"]

log = logging.getLogger(__name__)

# After a failed read inside the header's frame count, try this many more frames before
# deciding the stream has really ended.
MAX_CONSECUTIVE_FAILURES = 100

_END = object()


class VideoReader:
    """Read frames from a video file or an image folder, prefetching on a thread.

    Args:
        path: a video file OpenCV can decode, or a folder of images.
        start_frame: first frame index to yield.
        max_frames: yield at most this many frames (``None``: to the end).
        prefetch: size of the decoded-frame queue; 0 decodes in the caller's thread.
        fps: frame rate to report for an image folder (files use their header).

    Raises:
        InputError: missing path, unreadable file, empty folder, ``start_frame`` past the end.
    """

    def __init__(
        self,
        path: str | Path,
        start_frame: int = 0,
        max_frames: int | None = None,
        prefetch: int = 2,
        fps: float | None = None,
    ) -> None:
        self.path = Path(path)
        self.start_frame = int(start_frame)
        self.max_frames = None if max_frames is None else int(max_frames)
        self.prefetch = int(prefetch)
        if self.start_frame < 0:
            raise InputError(f"start frame must be >= 0, got {self.start_frame}")
        if self.max_frames is not None and self.max_frames < 1:
            raise InputError(f"max frames must be >= 1, got {self.max_frames}")
        self._cap: cv2.VideoCapture | None = None
        self._files: list[Path] = []
        self._thread: threading.Thread | None = None
        self._queue: queue.Queue | None = None
        self._stop = threading.Event()
        self._iterated = False
        self.failed_frames: list[int] = []
        self.frames_read = 0
        if not self.path.exists():
            raise InputError(f"{self.path}: no such file or folder")
        if self.path.is_dir():
            self._open_folder(fps)
        else:
            self._open_file()

    # -- opening ------------------------------------------------------------------------

    def _open_folder(self, fps: float | None) -> None:
        self._files, first = open_folder(self.path, self.start_frame)
        self.frame_count = len(self._files)
        self.fps = None if fps is None else float(fps)
        self.height, self.width = first.shape[:2]
        self.first_frame: np.ndarray | None = first
        self.frame_count_exact = True

    def _open_file(self) -> None:
        if not os.access(self.path, os.R_OK):
            raise InputError(f"{self.path}: permission denied")
        with quiet_opencv():
            cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise InputError(f"{self.path}: not a readable video (OpenCV cannot open it)")
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        self.fps = fps if np.isfinite(fps) and fps > 0 else None
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.frame_count = count if count > 0 else 0
        self.frame_count_exact = False
        if self.frame_count and self.start_frame >= self.frame_count:
            cap.release()
            raise InputError(
                f"{self.path}: start frame {self.start_frame} is past the end "
                f"({self.frame_count} frames)"
            )
        ok, first = cap.read()
        if not ok or first is None:
            cap.release()
            raise InputError(f"{self.path}: not a readable video (no frame decodes)")
        # Frame numbers come from timestamps, counted from the stream's first frame.
        self._ts_base = 0
        base = self._ts_index(cap)
        self._ts_base = base if base is not None else 0
        if self.start_frame > 0:
            cap, first, _ = self._seek(cap)
        self.height, self.width = first.shape[:2]
        self.first_frame = first
        self._cap = cap

    def _ts_index(self, cap: cv2.VideoCapture) -> int | None:
        """The number of the frame just read from its timestamp (None: no usable one)."""
        if self.fps is None:
            return None
        ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
        if not math.isfinite(ms) or ms < 0:
            return None
        return int(round(ms * self.fps / 1000.0)) - self._ts_base

    def _index_after(self, cap: cv2.VideoCapture, prev: int, failed: int) -> int:
        """The number of the frame just read, ``failed`` reads after frame ``prev``.

        Its timestamp says where it belongs, so frames the demuxer dropped leave a gap; a
        frame without a timestamp later than ``prev`` is counted instead (each failed read
        then counts as one frame).
        """
        ts = self._ts_index(cap)
        if ts is not None and ts > prev:
            return ts
        return prev + 1 + failed

    def _seek(self, cap: cv2.VideoCapture) -> tuple[cv2.VideoCapture, np.ndarray, int]:
        """Position on the start frame; the capture, that frame and its number.

        OpenCV seeks by its own frame count, which is off after frames the demuxer dropped,
        so where it lands is read from the timestamp: past the start, seek earlier; then
        read forward to the start frame. Without timestamps, an inexact seek falls back to
        reading forward from the first frame.
        """
        start = self.start_frame
        if self.fps is not None:
            for back in (0, 16, 128):
                target = max(0, start - back)
                cap.set(cv2.CAP_PROP_POS_FRAMES, target)
                ok, frame = cap.read()
                ts = self._ts_index(cap) if ok and frame is not None else None
                if ts is None:
                    break
                if ts > start and target > 0:
                    continue  # landed past the start frame
                return self._forward(cap, frame, ts)
        else:
            cap.set(cv2.CAP_PROP_POS_FRAMES, start)
            if int(cap.get(cv2.CAP_PROP_POS_FRAMES)) == start:
                ok, frame = cap.read()
                if ok and frame is not None:
                    return cap, frame, start
        log.debug("%s: seeking to frame %d failed; reading forward", self.path, start)
        cap.release()
        cap = cv2.VideoCapture(str(self.path))
        ok, frame = cap.read()
        if not ok or frame is None:
            cap.release()
            raise InputError(f"{self.path}: not a readable video (no frame decodes)")
        return self._forward(cap, frame, 0)

    def _forward(
        self, cap: cv2.VideoCapture, frame: np.ndarray, index: int
    ) -> tuple[cv2.VideoCapture, np.ndarray, int]:
        """Read on from frame ``index`` to the start frame."""
        start, failed = self.start_frame, 0
        while index < start:
            ok, nxt = cap.read()
            if not ok or nxt is None:
                failed += 1
                if failed > MAX_CONSECUTIVE_FAILURES:
                    cap.release()
                    raise InputError(f"{self.path}: start frame {start} is past the end")
                continue
            frame, index, failed = nxt, self._index_after(cap, index, failed), 0
        if index > start:
            cap.release()
            raise InputError(
                f"{self.path}: start frame {start} is missing from the stream "
                f"(the next frame that decodes is {index})"
            )
        return cap, frame, index

    # -- decoding ------------------------------------------------------------------------

    def _read_image(self, index: int) -> np.ndarray | None:
        try:
            return read_image(self._files[index])
        except InputError:
            return None

    def _limit(self) -> int | None:
        """One past the last index to yield, when known."""
        end = None
        if self.max_frames is not None:
            end = self.start_frame + self.max_frames
        if self._files:
            end = self.frame_count if end is None else min(end, self.frame_count)
        return end

    def _generate(self) -> Iterator[tuple[int, np.ndarray | None]]:
        """Yield frames in order (runs on the reader thread)."""
        end = self._limit()
        index = self.start_frame
        first = self.first_frame
        self.first_frame = None  # the reader owns it now; free the reference
        if self._files:
            while end is None or index < end:
                if self._stop.is_set():
                    return
                frame = first if index == self.start_frame else self._read_image(index)
                if frame is None:
                    log.warning("%s: could not decode image", self._files[index])
                    self.failed_frames.append(index)
                yield index, frame  # at its own size (see the module doc)
                index += 1
            return
        yield from self._generate_file(first, end)

    def _same_size(self, frame: np.ndarray) -> bool:
        """A video frame has the first frame's size (:attr:`width`, :attr:`height`)."""
        return frame.shape[:2] == (self.height, self.width)

    def _generate_file(
        self, first: np.ndarray | None, end: int | None
    ) -> Iterator[tuple[int, np.ndarray | None]]:
        """A video file's frames, numbered by timestamp (see :meth:`_index_after`)."""
        cap = self._cap
        assert cap is not None
        prev, failed, other_size = self.start_frame, 0, 0
        yield prev, first
        while end is None or prev + 1 < end:
            if self._stop.is_set():
                return
            ok, frame = cap.read()
            if not ok or frame is None:
                # The end of the stream, or a corrupt frame when the header says more
                # follow (its count is often a little too large, so trailing failures are
                # not reported as frames).
                if prev + 1 + failed >= self.frame_count or failed >= MAX_CONSECUTIVE_FAILURES:
                    break
                failed += 1
                continue
            index = self._index_after(cap, prev, failed)
            missing = list(range(prev + 1, index if end is None else min(index, end)))
            if missing:
                log.warning(
                    "%s: frame(s) %s %s; marked as decode failures", self.path,
                    _ranges(missing), "failed to decode" if failed >= len(missing)
                    else "missing from the stream (by timestamp)",
                )  # fmt: skip
                self.failed_frames += missing
                for i in missing:
                    yield i, None
            if end is not None and index >= end:
                break
            if not self._same_size(frame):
                if not other_size:
                    log.warning(
                        "%s: frame %d is %dx%d, not %dx%d like the first frame; frames of "
                        "another size are marked as decode failures", self.path, index,
                        frame.shape[1], frame.shape[0], self.width, self.height,
                    )  # fmt: skip
                other_size += 1
                self.failed_frames.append(index)
                yield index, None
            else:
                yield index, frame
            prev, failed = index, 0
        if other_size > 1:
            log.warning("%s: %d frames of another size marked as decode failures",
                        self.path, other_size)  # fmt: skip
        stop_at = prev + 1
        if self.frame_count and stop_at < self.frame_count and (end is None or stop_at < end):
            msg = (
                f"{self.path}: video ended at frame {stop_at}, "
                f"header says {self.frame_count} frames"
            )
            if self.frame_count - stop_at > 2:
                log.warning(msg)
            else:
                log.debug(msg)

    def _worker(self) -> None:
        q = self._queue
        assert q is not None
        try:
            for item in self._generate():
                while not self._stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
        except Exception as e:  # forwarded to the consumer thread
            self._put_final(e)
            return
        self._put_final(_END)

    def _put_final(self, item: object) -> None:
        q = self._queue
        assert q is not None
        while not self._stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def __iter__(self) -> Iterator[tuple[int, np.ndarray | None]]:
        if self._iterated:
            raise RuntimeError("a VideoReader can be iterated only once")
        self._iterated = True
        if self.prefetch <= 0:
            for item in self._generate():
                self.frames_read += 1
                yield item
            return
        self._queue = queue.Queue(maxsize=self.prefetch)
        self._thread = threading.Thread(target=self._worker, name="steptrack-video", daemon=True)
        self._thread.start()
        while True:
            item = self._queue.get()
            if item is _END:
                return
            if isinstance(item, Exception):
                raise item
            self.frames_read += 1
            yield item

    # -- lifetime -------------------------------------------------------------------------

    @property
    def files(self) -> list[Path]:
        """An image folder's files in reading order (frame i is ``files[i]``); [] for a video."""
        return list(self._files)

    @property
    def expected_frames(self) -> int | None:
        """Number of frames iteration should yield, when the header gives a count."""
        end = self._limit()
        if end is None and self.frame_count:
            end = self.frame_count
        return None if end is None else max(end - self.start_frame, 0)

    def close(self) -> None:
        """Stop the reader thread and release the file."""
        self._stop.set()
        if self._thread is not None:
            if self._queue is not None:
                try:
                    while True:
                        self._queue.get_nowait()
                except queue.Empty:
                    pass
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass


def _ranges(indices: list[int]) -> str:
    """'3, 7-9' style summary of sorted frame indices."""
    out: list[str] = []
    start = prev = indices[0]
    for i in indices[1:] + [None]:
        if i is not None and i == prev + 1:
            prev = i
            continue
        out.append(str(start) if start == prev else f"{start}-{prev}")
        if i is not None:
            start = prev = i
    return ", ".join(out)


def read_frame(path: str | Path, index: int = 0) -> np.ndarray:
    """Decode one frame of a video or image folder.

    Raises:
        InputError: the path cannot be read or that frame does not decode.
    """
    with VideoReader(path, start_frame=index, max_frames=1, prefetch=0) as r:
        frame = r.first_frame
    if frame is None:
        raise InputError(f"{path}: cannot decode frame {index}")
    return frame
