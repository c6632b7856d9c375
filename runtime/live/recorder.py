"""``--record-video``: an MP4 beside each tracks segment whose frame k is the row frame k.

:class:`VideoRecorder` is a sink right after :class:`~steptrack.live.segments.SegmentedTracks`.
For every row frame it queues one video frame: a tracked frame as received; a dropped
frame's own image when the capture kept it (``CaptureConfig.keep_dropped``), else the last
written frame again (``repeated``); a black frame for a gap row (and for a frame that came
without an image). A writer thread encodes them (OpenCV ``VideoWriter``, mp4v, at the
source's frame rate) to ``DIR/.<stem>.partial.mp4``; when the segment rotates or the run
ends it releases the video, checks it (readable, one frame per row frame), syncs it and
renames it to ``DIR/<stem>.mp4``, and the run record lists it.

Tracking never waits for the encoder: the queue holds at most ``max_images`` images (plus
coalesced counts of repeats and black frames, so it stays small). When it is full the frame
in hand is written as the last written frame again, so the video stays aligned with the
rows; such overflows are counted (status page, run record) and logged.

A run killed outright (``kill -9``, power cut) leaves ``.<stem>.partial.mp4`` without the
index MP4 writes at its end. :func:`recover_videos` (``--resume``) renames a readable one
(a run that failed cleanly released it) to ``<stem>.mp4`` and an unreadable one to
``<stem>.mp4.unfinished`` (untrunc-like tools rebuild it, with a finished video of the same
run as the reference); both are listed in the run record.
"""

from __future__ import annotations

import logging
import os
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import OutputError
from ..files.atomic import fsync_path, write_failed
from ..files.outputs import check_special
from ..io.overlay import check_video, letterbox, open_writer
from ..io.tracks import partial_path
from ..results import FrameResult
from .segments import PARTIAL_VIDEO, SUFFIX, SegmentedTracks, partial_video, video_path
from .timing import FrameClock

log = logging.getLogger(__name__)

UNFINISHED = ".unfinished"
MAX_IMAGES = 32  # images waiting for the encoder at most (about 60 MB at 800x784)
KEEP_DROPPED = 32  # dropped frames' images the capture keeps for the recorder at most


def _sync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _frame_count(path: Path) -> int:
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        return max(0, int(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
    finally:
        cap.release()


class _Jobs:
    """The bounded queue between the tracking loop and the writer thread.

    Items are ``[kind, value]``: ``open`` (segment path, frame size), ``image`` (an array),
    ``repeat`` / ``black`` (a count: runs of them are merged into one item), ``finish``,
    ``stop``. At most ``max_images`` images wait; :meth:`put` never blocks.
    """

    def __init__(self, max_images: int) -> None:
        self.max_images, self.images = max_images, 0
        self.items: deque[list[Any]] = deque()
        self.cond = threading.Condition()

    def put(self, kind: str, value: Any = None) -> bool:
        """Queue one item; False (nothing queued) when it is an image and the queue is full."""
        with self.cond:
            if kind == "image":
                if self.images >= self.max_images:
                    return False
                self.images += 1
            elif kind in ("repeat", "black"):
                if self.items and self.items[-1][0] == kind:
                    self.items[-1][1] += 1
                    return True
                value = 1
            self.items.append([kind, value])
            self.cond.notify()
            return True

    def get(self) -> list[Any]:
        with self.cond:
            while not self.items:
                self.cond.wait()
            item = self.items.popleft()
            self.images -= item[0] == "image"
            return item

    def depth(self) -> int:
        """Frames waiting (images, repeats and black frames)."""
        with self.cond:
            return sum(1 if k == "image" else (v if k in ("repeat", "black") else 0)
                       for k, v in self.items)  # fmt: skip


class _Video:
    """One segment's video in the writer thread: temp file, frame counts, finish."""

    def __init__(self, segment: Path, fps: float, size: tuple[int, int]) -> None:
        self.segment, self.fps, self.size = segment, fps, size
        self.final, self.tmp = video_path(segment), partial_video(segment)
        for p in (self.final, self.tmp):
            check_special(p, "video")
            if os.path.lexists(p):
                raise OutputError(f"{p} already exists: steptrack never replaces what it did "
                                  "not make; give another --out")  # fmt: skip
        self.writer: Any = None
        self.frames = self.repeated = self.black = 0

    def write(self, image: np.ndarray) -> None:
        if self.writer is None:
            self.writer = open_writer(self.tmp, "mp4v", self.fps, self.size)
            if self.writer is None:
                raise OutputError(f"{self.final}: the mp4v codec cannot open it for writing")
        if (image.shape[1], image.shape[0]) != self.size:
            image = letterbox(image, self.size)
        self.writer.write(np.ascontiguousarray(image))
        self.frames += 1

    def release(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None

    def finish(self) -> dict[str, Any] | None:
        """Release, check, sync and rename into place; the run record's entry (None: no
        frame was written, so there is no file)."""
        self.release()
        if not self.frames:
            return None
        problem = check_video(self.tmp, self.frames)
        try:
            if problem is None:
                fsync_path(self.tmp)
                check_special(self.final, "video")
                if os.path.lexists(self.final):
                    problem = f"{self.final.name} appeared meanwhile; kept as {self.tmp.name}"
                else:
                    os.replace(self.tmp, self.final)
                    _sync_dir(self.final.parent)
        except OSError as e:
            problem = e.strerror or str(e)
        if problem is not None:
            raise write_failed(self.final, problem)
        log.info("video %s finished (%d frames)", self.final.name, self.frames)
        return {"video": self.final.name, "segment": self.segment.name, "frames": self.frames,
                "repeated": self.repeated, "black": self.black}  # fmt: skip


class VideoRecorder:
    """The ``--record-video`` sink (module doc).

    Args:
        segments: the run's segment writer (its open segment names the video); a sink
            before this one, so a rotation is seen on the frame that starts the segment.
        source: the live source (``current_image``: a dropped frame's kept image).
        clock: the run's :class:`FrameClock` (whether the frame in hand was dropped).
        fps: the video's frame rate (the source's: frame numbers count at it).
        max_images: images waiting for the encoder at most.
        on_finished: called in the writer thread with each finished video's record entry.
        size: (width, height) of the video before any frame came (a resumed run's gap rows
            come first: the snapshot's frame size); None: the first frame's.
    """

    def __init__(
        self,
        segments: SegmentedTracks,
        source: Any,
        clock: FrameClock,
        fps: float,
        max_images: int = MAX_IMAGES,
        on_finished: Callable[[dict[str, Any]], None] | None = None,
        size: tuple[int, int] | None = None,
    ) -> None:
        self.segments, self.source, self.clock = segments, source, clock
        self.fps = float(fps) if fps and fps > 0 else 25.0
        self.on_finished = on_finished
        self.finished: list[dict[str, Any]] = []
        self.overflows = self.repeated = self.black = 0  # as queued by the tracking loop
        self.error: BaseException | None = None
        self._jobs = _Jobs(max_images)
        self._segment: Path | None = None
        self._size: tuple[int, int] | None = size
        self._behind = False
        self._thread = threading.Thread(target=self._work, daemon=True, name="steptrack-video")
        self._thread.start()

    # -- the tracking loop --------------------------------------------------------------
    def write(self, frame_index: int, frame: np.ndarray | None, result: FrameResult | None) -> None:
        """Queue the row frame's video frame (never waits for the encoder)."""
        if self.error is not None:
            raise self.error
        dropped = self.clock.stamp.dropped
        image = frame if frame is not None else (
            getattr(self.source, "current_image", None) if dropped else None)  # fmt: skip
        if image is not None and self._size is None:
            self._size = (int(image.shape[1]), int(image.shape[0]))
        seg = self.segments.path
        if seg is not None and seg != self._segment:
            if self._segment is not None:
                self._jobs.put("finish")
            if self._size is None:
                raise OutputError(f"{video_path(seg)}: no frame yet to size the video")
            self._jobs.put("open", (seg, self._size))
            self._segment = seg
        if image is not None:
            if self._jobs.put("image", image):
                if self._behind:
                    self._behind = False
                    log.info("video: the encoder caught up (%d overflow(s) so far)",
                             self.overflows)  # fmt: skip
                return
            self.overflows += 1
            if not self._behind:
                self._behind = True
                log.warning("video: the encoder is %d images behind; repeating the last "
                            "frame until it catches up", self._jobs.max_images)  # fmt: skip
        if image is not None or dropped:
            self._jobs.put("repeat")
            self.repeated += 1
        else:
            self._jobs.put("black")
            self.black += 1

    def status(self) -> dict[str, Any]:
        """What the status page shows of the recorder."""
        return {"video_queue": self._jobs.depth(), "video_overflows": self.overflows,
                "video_repeated": self.repeated, "video_black": self.black,
                "videos_finished": len(self.finished)}  # fmt: skip

    def close(self) -> None:
        """The run ended: finish the open video (after every queued frame is written)."""
        if self._segment is not None:
            self._jobs.put("finish")
            self._segment = None
        self._stop()
        if self.error is not None:
            raise self.error

    def abort(self) -> None:
        """The run failed: release the open video, kept as its temp for ``--resume``."""
        self._segment = None
        self._stop()

    def _stop(self) -> None:
        self._jobs.put("stop")
        self._thread.join()

    # -- the writer thread --------------------------------------------------------------
    def _work(self) -> None:
        video: _Video | None = None
        last: np.ndarray | None = None  # the last frame written (a repeat writes it again)
        try:
            while True:
                kind, value = self._jobs.get()
                if kind == "stop":
                    break
                if kind == "open":
                    video = _Video(value[0], self.fps, value[1])
                elif kind == "finish" and video is not None:
                    v, video = video, None
                    entry = v.finish()
                    if entry is not None:
                        self._done(entry)
                elif video is None:
                    continue
                elif kind == "image":
                    video.write(value)
                    last = value
                elif kind == "repeat":
                    img = last if last is not None else np.zeros((*video.size[::-1], 3), np.uint8)
                    for _ in range(value):
                        video.write(img)
                    video.repeated += value
                elif kind == "black":
                    last = np.zeros((video.size[1], video.size[0], 3), np.uint8)
                    for _ in range(value):
                        video.write(last)
                    video.black += value
        except BaseException as e:  # noqa: BLE001 - raised in the tracking loop
            self.error = e if isinstance(e, OutputError) else write_failed(
                video.final if video is not None else self.segments.out_dir, str(e))  # fmt: skip
            log.error("video: %s", self.error)
            while self._jobs.get()[0] != "stop":  # nothing more is written
                pass
        finally:
            if video is not None:
                video.release()

    def _done(self, entry: dict[str, Any]) -> None:
        self.finished.append(entry)
        if self.on_finished is not None:
            self.on_finished(entry)


def check_codec(folder: Path) -> None:
    """Fail now, before anything is written, when OpenCV cannot write mp4v MP4 files here.

    Raises:
        OutputError: no mp4v writer opens (one line).
    """
    from ..files.atomic import unique_temp

    probe = unique_temp(Path(folder) / "codec-check.mp4")
    try:
        w = open_writer(probe, "mp4v", 25.0, (16, 16))
        if w is None:
            raise OutputError(f"{folder}: --record-video needs OpenCV's mp4v MP4 writer, "
                              "which does not open here")  # fmt: skip
        w.release()
    finally:
        probe.unlink(missing_ok=True)


def recover_videos(out_dir: Path) -> list[dict[str, Any]]:
    """Finish the videos a killed run left (module doc); their run record entries.

    A ``.<stem>.partial.mp4`` is ours when ``<stem>.tracks.csv`` (or its ``.partial``) is in
    the folder; others are left alone.
    """
    done = []
    for part in sorted(Path(out_dir).glob("." + "*" + PARTIAL_VIDEO)):
        segment = part.with_name(part.name[1 : -len(PARTIAL_VIDEO)] + SUFFIX)
        final = video_path(segment)
        if not (segment.exists() or partial_path(segment).exists()):
            log.warning("%s: no segment %s beside it; left alone", part, segment.name)
            continue
        readable = check_video(part, 0) is None and _frame_count(part) > 0
        target = final if readable else final.with_name(final.name + UNFINISHED)
        if os.path.lexists(target):
            log.warning("%s: %s exists already; left alone", part, target.name)
            continue
        os.replace(part, target)
        entry: dict[str, Any] = {"video": target.name, "segment": segment.name}
        if readable:
            entry["frames"] = _frame_count(target)
            log.info("finished %s, left by an interrupted run", target.name)
        else:
            entry["unfinished"] = True
            log.warning("%s: left by a killed run without its index (MP4 writes it at the "
                        "end); kept as %s", part.name, target.name)  # fmt: skip
        entry["recovered"] = True
        done.append(entry)
    return done
