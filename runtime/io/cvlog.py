"""OpenCV's own log lines off around an open or a probe: steptrack says what failed, once.

One context manager for every place that opens or probes a video, a camera or a writer
(FFmpeg's warnings of a failed open, a reconnect or a codec probe are noise beside the
one-line error the caller raises). OpenCV is imported when the block is entered.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def quiet_opencv() -> Iterator[None]:
    """OpenCV's log silenced for the block and set back after it, whatever happens."""
    try:
        import cv2

        logging_ = cv2.utils.logging
        level = logging_.getLogLevel()
        logging_.setLogLevel(logging_.LOG_LEVEL_SILENT)
    except (ImportError, AttributeError):  # pragma: no cover - an OpenCV without it
        yield
        return
    try:
        yield
    finally:
        logging_.setLogLevel(level)
