"""Overlay video: boxes, keypoints, skeleton, target ids and frame numbers drawn on frames.

Confident keypoints are filled dots in the target's colour; keypoints scoring below
``pcutoff`` are hollow grey rings. A lost target's box is dashed red.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Collection, Sequence
from pathlib import Path

os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ..errors import InputError  # noqa: E402
from ..files.atomic import fsync_path, unique_temp, write_failed  # noqa: E402
from ..results import FrameResult  # noqa: E402
from .cvlog import quiet_opencv  # noqa: E402

log = logging.getLogger(__name__)

# BGR, distinguishable on both dark and light backgrounds.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (0, 200, 255),
    (255, 120, 0),
    (80, 220, 80),
    (220, 80, 220),
    (60, 60, 255),
    (255, 220, 60),
    (0, 140, 255),
    (200, 200, 0),
)
LOW_COLOR = (150, 150, 150)
LOST_COLOR = (0, 0, 255)
TEXT_COLOR = (255, 255, 255)


def color_for(index: int) -> tuple[int, int, int]:
    """The palette colour of the target at ``index``."""
    return PALETTE[index % len(PALETTE)]


def _dashed_rect(img: np.ndarray, p1, p2, color, thickness: int, dash: int = 8) -> None:
    x1, y1 = p1
    x2, y2 = p2
    for a, b in (
        ((x1, y1), (x2, y1)),
        ((x2, y1), (x2, y2)),
        ((x2, y2), (x1, y2)),
        ((x1, y2), (x1, y1)),
    ):
        length = float(np.hypot(b[0] - a[0], b[1] - a[1]))
        n = max(int(length // dash), 1)
        for i in range(0, n, 2):
            t0, t1 = i / n, min((i + 1) / n, 1.0)
            q0 = (int(round(a[0] + (b[0] - a[0]) * t0)), int(round(a[1] + (b[1] - a[1]) * t0)))
            q1 = (int(round(a[0] + (b[0] - a[0]) * t1)), int(round(a[1] + (b[1] - a[1]) * t1)))
            cv2.line(img, q0, q1, color, thickness, cv2.LINE_AA)


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float, color) -> None:
    thick = max(1, int(round(scale * 2)))
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


def placeholder_frame(width: int, height: int, frame_index: int) -> np.ndarray:
    """A dark frame marking a frame that failed to decode."""
    img = np.full((height, width, 3), 40, dtype=np.uint8)
    scale = max(0.4, min(width, height) / 800)
    _text(img, f"frame {frame_index}: decode failed", (10, int(30 * scale) + 10), scale, LOST_COLOR)
    return img


def draw_frame(
    frame: np.ndarray,
    result: FrameResult | None,
    frame_index: int,
    edges: Sequence[tuple[int, int]] = (),
    pcutoff: float | None = None,
) -> np.ndarray:
    """Draw one frame's results on a copy of ``frame`` (BGR uint8)."""
    img = frame.copy()
    h, w = img.shape[:2]
    unit = max(min(w, h) / 500.0, 0.5)
    radius = max(2, int(round(2.5 * unit)))
    thick = max(1, int(round(unit)))
    scale = 0.45 * unit
    cut = 0.0 if pcutoff is None else float(pcutoff)
    if result is not None:
        for ti, t in enumerate(result.targets):
            color = color_for(ti)
            b = np.asarray(t.box_xyxy, dtype=np.float64)
            if np.all(np.isfinite(b)):
                p1 = (int(round(b[0])), int(round(b[1])))
                p2 = (int(round(b[2])), int(round(b[3])))
                if t.lost:
                    _dashed_rect(img, p1, p2, LOST_COLOR, thick, dash=max(6, 4 * thick))
                else:
                    cv2.rectangle(img, p1, p2, color, thick, cv2.LINE_AA)
                label = f"{t.target_id}" + (" lost" if t.lost else "")
                _text(img, label, (p1[0], max(p1[1] - 4 * thick, 12)), scale, TEXT_COLOR)
            kp = np.asarray(t.keypoints, dtype=np.float64).reshape(-1, 3)
            ok = np.all(np.isfinite(kp[:, :2]), axis=1)
            with np.errstate(invalid="ignore"):
                conf = ok & (kp[:, 2] >= cut)
            for a, bb in edges:
                if a < len(kp) and bb < len(kp) and ok[a] and ok[bb]:
                    c = color if conf[a] and conf[bb] else LOW_COLOR
                    pa = (int(round(kp[a, 0])), int(round(kp[a, 1])))
                    pb = (int(round(kp[bb, 0])), int(round(kp[bb, 1])))
                    cv2.line(img, pa, pb, c, thick, cv2.LINE_AA)
            for k in range(len(kp)):
                if not ok[k]:
                    continue
                pk = (int(round(kp[k, 0])), int(round(kp[k, 1])))
                if conf[k]:
                    cv2.circle(img, pk, radius, color, -1, cv2.LINE_AA)
                else:
                    cv2.circle(img, pk, radius, LOW_COLOR, max(1, thick // 2), cv2.LINE_AA)
    _text(img, f"{frame_index}", (8, int(22 * unit) + 4), 0.6 * unit, TEXT_COLOR)
    return img


def letterbox(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``frame`` centred on a black canvas of ``size`` (width, height), never stretched.

    A frame that fits is drawn at its own scale (padded with black); a larger one is
    downscaled to fit, keeping its aspect ratio. A frame of ``size`` is returned as it is.
    """
    w, h = size
    fh, fw = frame.shape[:2]
    if (fw, fh) == (w, h):
        return frame
    s = min(1.0, w / fw, h / fh)
    nw, nh = max(1, min(w, round(fw * s))), max(1, min(h, round(fh * s)))
    if (nw, nh) != (fw, fh):
        frame = cv2.resize(frame, (nw, nh), interpolation=cv2.INTER_AREA)
    out = np.zeros((h, w, 3), dtype=np.uint8)
    x0, y0 = (w - nw) // 2, (h - nh) // 2
    out[y0 : y0 + nh, x0 : x0 + nw] = frame
    return out


def open_writer(
    path: Path, fourcc: str, fps: float, size: tuple[int, int]
) -> cv2.VideoWriter | None:
    with quiet_opencv():
        w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*fourcc), float(fps), size)
    if w.isOpened():
        return w
    w.release()
    path.unlink(missing_ok=True)
    return None


def check_video(path: Path, frames: int) -> str | None:
    """Why the video at ``path`` is not a readable video of ``frames`` frames (None: it is)."""
    try:
        if path.stat().st_size == 0:
            return "the video file is empty"
    except OSError as e:
        return e.strerror
    with quiet_opencv():
        cap = cv2.VideoCapture(str(path))
        try:
            if not cap.isOpened():
                return "the written video cannot be read back"
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            if frames and count != frames:
                return f"the written video holds {max(count, 0)} of {frames} frames"
            ok, _ = cap.read()
            if frames and not ok:
                return "the written video's first frame does not decode"
            if frames > 1:
                cap.set(cv2.CAP_PROP_POS_FRAMES, frames - 1)
                ok, _ = cap.read()
                if not ok:
                    return "the written video's last frame does not decode"
        finally:
            cap.release()
    return None


class OverlayWriter:
    """Write overlay frames to a video via a temp file renamed on success.

    Tries 'mp4v', then 'avc1', then falls back to MJPG in an ``.avi`` (the final path's
    suffix changes; see :attr:`path`; a fallback path in ``reserved`` is never used). The
    temp file has a name unique to this run (:func:`~steptrack.files.atomic.unique_temp`), and
    closing checks that the video is readable and holds every frame written before it is
    renamed into place: OpenCV's writer reports no failed write (a full disk) itself.

    Args:
        path: output video path.
        fps: frame rate (``None`` -> 25).
        size: (width, height) of the frames.
        reserved: paths that are inputs or other outputs of the run.

    Raises:
        InputError: no codec could open the file.
    """

    def __init__(
        self,
        path: str | Path,
        fps: float | None,
        size: tuple[int, int],
        reserved: Collection[Path] = (),
    ) -> None:
        self.requested = Path(path)
        self.size = (int(size[0]), int(size[1]))
        self.fps = float(fps) if fps else 25.0
        self.frames_written = 0
        self.finished = False
        taken = {Path(os.path.abspath(r)) for r in reserved}
        attempts: list[tuple[str, Path]] = []
        if self.requested.suffix.lower() == ".avi":
            attempts.append(("MJPG", self.requested))
        else:
            attempts += [("mp4v", self.requested), ("avc1", self.requested)]
            fallback = self.requested.with_suffix(".avi")
            if Path(os.path.abspath(fallback)) not in taken:
                attempts.append(("MJPG", fallback))
        self._writer: cv2.VideoWriter | None = None
        for fourcc, final in attempts:
            tmp = unique_temp(final, reserved)
            w = open_writer(tmp, fourcc, self.fps, self.size)
            if w is not None:
                self._writer, self.path, self._tmp, self.fourcc = w, final, tmp, fourcc
                break
        if self._writer is None:
            raise InputError(f"{self.requested}: no video codec could open it for writing")
        if self.path != self.requested:
            log.warning("mp4 codecs unavailable; writing the overlay as MJPG to %s", self.path)
        else:
            log.debug("overlay codec %s -> %s", self.fourcc, self.path)

    def write(self, frame: np.ndarray) -> None:
        """Append one BGR uint8 frame; one of another size (an image folder of mixed
        sizes) is centred at its own scale on black, downscaled only when larger
        (:func:`letterbox`)."""
        if (frame.shape[1], frame.shape[0]) != self.size:
            frame = letterbox(frame, self.size)
        if self._writer is None:
            raise RuntimeError(f"{self.path}: the overlay video is already closed")
        self._writer.write(np.ascontiguousarray(frame))
        self.frames_written += 1

    def finish(self) -> None:
        """Release the writer and check the temp video: readable, every frame in it.

        Raises:
            OutputError: the video is unreadable or short (the temp file is removed).
        """
        if self.finished:
            return
        self.finished = True
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        problem = check_video(self._tmp, self.frames_written)
        if problem is None:
            try:
                fsync_path(self._tmp)
            except OSError as e:
                problem = e.strerror
        if problem is not None:
            self._tmp.unlink(missing_ok=True)
            raise write_failed(self.path, problem)

    def commit(self) -> Path:
        """Rename the checked temp video to :attr:`path`."""
        self.finish()
        if self._tmp.exists():
            try:
                os.replace(self._tmp, self.path)
            except OSError as e:
                self._tmp.unlink(missing_ok=True)
                raise write_failed(self.path, e.strerror) from None
        return self.path

    def discard(self) -> None:
        """Release the writer and delete the temp video."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        self.finished = True
        self._tmp.unlink(missing_ok=True)

    def close(self, success: bool = True) -> Path | None:
        """Release; on success check and rename the temp file to :attr:`path`, else delete it."""
        if success:
            return self.commit()
        self.discard()
        return None

    def __enter__(self) -> OverlayWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(success=exc_type is None)
