"""Opening a live source: what kind it is, how it is read (:class:`CaptureConfig`), the
OpenCV (or GenICam) capture of it, and waiting for a camera or stream that is down at start
(:func:`wait_open`, with the capture's backoff). :class:`~steptrack.live.capture.Capture`
reads what these open.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..errors import InputError
from .camera_settings import is_genicam
from .clock import REAL_CLOCK, Clock
from .signals import handling

log = logging.getLogger(__name__)

DROP_POLICIES = ("oldest", "newest", "none")

STREAM_SCHEMES = ("rtsp://", "rtsps://", "http://", "https://", "udp://", "tcp://", "rtmp://",
                  "srt://")  # fmt: skip


@dataclass(frozen=True)
class CaptureConfig:
    """How a source is read.

    Attributes:
        queue_size: frames waiting for the tracker at most (>= 1).
        drop: ``"oldest"`` drops the longest-waiting frame when the queue is full,
            ``"newest"`` the frame just captured, ``"none"`` makes the reader wait (a
            file, or a TCP sender that waits too: every frame is tracked, late).
        realtime: pace a video file at its frame rate (a rehearsal of a camera).
        loop: start a video file again at its end (soak runs).
        duration_s: stop after this many seconds of capture (None: until stopped).
        reconnect: reopen a camera or stream that fails (files end instead).
        backoff_s: first and longest wait between reopening tries.
        open_timeout_s: how long one open or read of a stream may block.
        fps: the frame rate to assume when the source reports none (gaps, pacing).
        pace_fps: with ``realtime``, pace at this rate instead of the file's (benchmarks).
        max_frames: stop after capturing this many frames (None: no limit).
        keep_dropped: keep the images of up to this many dropped frames until their rows
            are written (``--record-video`` writes them; 0: keep none). Keeping one costs
            the reader a dict insert (the image is the one it already holds, not a copy).
    """

    queue_size: int = 2
    drop: str = "oldest"
    realtime: bool = False
    loop: bool = False
    duration_s: float | None = None
    reconnect: bool = True
    backoff_s: tuple[float, float] = (0.25, 8.0)
    open_timeout_s: float = 5.0
    fps: float = 25.0
    pace_fps: float | None = None
    max_frames: int | None = None
    keep_dropped: int = 0

    def __post_init__(self) -> None:
        if self.queue_size < 1:
            raise InputError(f"queue size must be >= 1, got {self.queue_size}")
        if self.drop not in DROP_POLICIES:
            raise InputError(f"drop policy must be one of {', '.join(DROP_POLICIES)}, "
                             f"got {self.drop!r}")  # fmt: skip
        if self.duration_s is not None and not self.duration_s > 0:
            raise InputError(f"duration must be > 0 s, got {self.duration_s}")


def source_kind(source: str) -> str:
    """``"camera"`` (an index, /dev/video* or ``genicam:...``), ``"stream"`` (a URL) or
    ``"file"``."""
    if source.isdigit() or source.startswith("/dev/video") or is_genicam(source):
        return "camera"
    if source.lower().startswith(STREAM_SCHEMES):
        return "stream"
    return "file"


def open_capture(source: str, timeout_s: float) -> Any:
    """An opened ``cv2.VideoCapture`` for ``source`` (streams through FFmpeg), or None."""
    import cv2

    if is_genicam(source):  # as the camera has it set (the CLI passes a GenicamOpener)
        from .genicam import open_genicam

        return open_genicam(source, timeout_s)
    kind = source_kind(source)
    ms = int(timeout_s * 1000)
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms]
    if kind == "camera":
        cap = cv2.VideoCapture(int(source) if source.isdigit() else source, cv2.CAP_ANY, params)
    elif kind == "stream":
        if source.lower().startswith(("rtsp://", "rtsps://")):
            # RTP over the RTSP connection: no packet loss on a busy host, a clean EOF
            # when the server goes; OPENCV_FFMPEG_CAPTURE_OPTIONS set by the user wins
            os.environ.setdefault("OPENCV_FFMPEG_CAPTURE_OPTIONS", "rtsp_transport;tcp")
        cap = cv2.VideoCapture(source, cv2.CAP_FFMPEG, params)
    else:
        cap = cv2.VideoCapture(source)
    if not cap.isOpened():
        cap.release()
        return None
    return cap


Opener = Callable[[str, float], Any]


class SourceStopped(Exception):
    """The run was stopped (a signal) while it waited for its source to open."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def wait_open(
    source: str,
    config: CaptureConfig,
    opener: Opener = open_capture,
    clock: Clock = REAL_CLOCK,
    stop: threading.Event | None = None,
) -> Any:
    """Open ``source``; a camera or stream that does not open is tried again with the
    capture's backoff until it does (a line when it fails, one when it opens), as a
    mid-run outage is: a service restarted while the camera is down waits for it.

    Raises:
        InputError: a file that does not open (a wrong path is not waited for).
        SourceStopped: SIGINT, SIGTERM, SIGHUP or ``stop`` while waiting.
    """
    cap = opener(source, config.open_timeout_s)
    kind = source_kind(source)
    if cap is not None:
        return cap
    if kind == "file":
        raise InputError(f"{source}: cannot open this {kind}")
    stop = stop or threading.Event()
    why: list[str] = []

    def handler(signum: int, frame: object) -> None:
        why.append(signal.Signals(signum).name)
        stop.set()

    with handling(handler):
        wait, longest = config.backoff_s
        began, tries = clock.monotonic(), 1
        log.warning("%s: cannot open this %s; trying again (every %.2g s up to %.2g s) until "
                    "it opens or the run is stopped", source, kind, wait, longest)  # fmt: skip
        while not clock.wait(stop, wait):
            tries += 1
            cap = opener(source, config.open_timeout_s)
            if cap is not None:
                log.warning("%s: opened after %.1f s (%d tries)", source,
                            clock.monotonic() - began, tries)  # fmt: skip
                return cap
            wait = min(longest, wait * 2)
    log.warning("%s: stopped while waiting for it to open", source)
    raise SourceStopped(why[0] if why else "stop")


class Reusing:
    """An opener that gives ``cap`` (opened already) first, then opens as ``opener``."""

    def __init__(self, cap: Any, opener: Opener) -> None:
        self.pending, self.opener = [cap], opener

    def __call__(self, source: str, timeout_s: float) -> Any:
        return self.pending.pop() if self.pending else self.opener(source, timeout_s)

    def release_unused(self) -> None:
        """Release ``cap`` if nothing took it (the run failed before opening its source)."""
        while self.pending:
            self.pending.pop().release()
