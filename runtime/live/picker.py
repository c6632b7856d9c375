"""``--init page``: the boxes are drawn on the status page, on the live frame.

Before the run, :func:`pick_boxes` shows the source's frames on the status page (a JPEG at
most twice a second; a video file that is not paced shows its first frame and waits: it
has no time) and waits for ``POST /boxes`` with ``{"token", "frame", "boxes": [[x, y, w,
h], ...]}``: the boxes, in the pixels of the frame the page showed and named. The token is
made at start and printed (stderr) with the page's address: a request without it, or with
another, is refused (403), so only the person at the station (or behind its SSH tunnel)
starts the run; boxes that hold no animal are refused (422: drawn again) by the check
``steptrack live --boxes`` makes on its first frame (:mod:`steptrack.live.startcheck`). The run then starts on that frame (the tracker is initialised on it, its
rows come first) and goes on with the frames captured after it; the frames before it are
``gap`` rows, as the frames ``--init auto`` watched are, so frame numbers stay true to time.
"""

from __future__ import annotations

import hmac
import json
import logging
import secrets
import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from ..checks import check_target_count, validate_boxes
from ..errors import InputError
from ..io.redact import redact
from .capture import Capture, Stamp
from .clock import REAL_CLOCK, Clock

log = logging.getLogger(__name__)

KEEP = 8  # frames shown on the page kept for a POST that names one (4 s at 2 a second)


class BoxPicker:
    """What the page shows while a run waits for its boxes (a status board), and the POSTed
    boxes (:meth:`post`). ``n_targets``: the number of boxes wanted (None: any, >= 1);
    ``check(frame, boxes)``: what is wrong with boxes that are boxes, else None (the
    first-frame check: :func:`steptrack.live.startcheck.holds_no_animal`)."""

    def __init__(
        self, label: str, n_targets: int | None, token: str | None = None,
        image_every_s: float = 0.5, clock: Clock = REAL_CLOCK,
        check: Callable[[np.ndarray, np.ndarray], str | None] | None = None,
    ) -> None:  # fmt: skip
        self.label, self.n_targets, self.clock = redact(label), n_targets, clock
        self.check = check
        self.token = token or secrets.token_urlsafe(18)
        self.image_every_s = image_every_s
        self.jpeg: bytes = b""
        self.jpeg_frame: int | None = None  # the frame number of ``jpeg``
        self.kept: OrderedDict[int, tuple[Stamp, np.ndarray]] = OrderedDict()
        self.picked: tuple[Stamp, np.ndarray, np.ndarray] | None = None  # frame, (T, 4) xywh
        self.event = threading.Event()  # set when boxes were accepted
        self.started = clock.monotonic()
        self._drawn = -np.inf
        self._lock = threading.Lock()

    def offer(self, stamp: Stamp, frame: np.ndarray, force: bool = False) -> None:
        """A frame from the source: shown (and kept) when the last one is old enough."""
        now = self.clock.monotonic()  # the capture's (its stamps): a test's fake one
        if not force and now - self._drawn < self.image_every_s:
            return
        import cv2

        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:  # pragma: no cover - a frame OpenCV gave cannot be encoded
            return
        with self._lock:
            self.kept[stamp.index] = (stamp, frame)
            while len(self.kept) > KEEP:
                self.kept.popitem(last=False)
            self.jpeg, self.jpeg_frame = buf.tobytes(), stamp.index
        self._drawn = now

    def status(self) -> dict[str, Any]:
        """The ``/status`` JSON while waiting: ``picking``, the boxes wanted, the frame shown."""
        with self._lock:
            shown = self.jpeg_frame
            size = None
            if shown is not None:
                h, w = self.kept[shown][1].shape[:2]
                size = [w, h]
        return {"source": self.label, "source_state": "waiting for boxes",
                "picking": self.picked is None, "targets_wanted": self.n_targets,
                "shown_frame": shown, "frame_size": size, "targets": [],
                "uptime_s": round(self.clock.monotonic() - self.started, 1)}  # fmt: skip

    def post(self, path: str, body: bytes) -> tuple[int, dict[str, Any]]:
        """``POST /boxes``: (HTTP status, JSON answer); 403 without the token."""
        if path != "/boxes":
            return 404, {"error": "no such page"}
        try:
            data = json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            data = None
        token = data.get("token") if isinstance(data, dict) else None
        if not isinstance(token, str) or not hmac.compare_digest(
            token.encode(), self.token.encode()
        ):
            return 403, {"error": "wrong or missing token (it was printed when live started)"}
        assert isinstance(data, dict)
        with self._lock:
            if self.picked is not None:
                return 409, {"error": "the boxes were given already: the run has started"}
            frame = data.get("frame")
            if isinstance(frame, bool) or not isinstance(frame, int) or frame not in self.kept:
                return 409, {"error": f"frame {frame} is no longer held: draw on the new frame"}
            stamp, image = self.kept[frame]
            try:
                boxes = self._boxes(data.get("boxes"), image)
            except InputError as e:
                return 400, {"error": str(e)}
            wrong = self.check(image, boxes) if self.check is not None else None
            if wrong is not None:
                return 422, {"error": wrong}
            self.picked = (stamp, image, boxes)
        self.event.set()
        log.info("status page: %d box(es) drawn on frame %d", len(boxes), frame)
        return 200, {"ok": True, "frame": frame, "targets": len(boxes)}

    def _boxes(self, value: Any, image: np.ndarray) -> np.ndarray:
        """The POSTed boxes, checked as ``--box`` boxes are (InputError says what is wrong)."""
        if not isinstance(value, list) or not value:
            raise InputError("draw at least one box")
        check_target_count(len(value), "boxes")
        if self.n_targets is not None and len(value) != self.n_targets:
            raise InputError(f"{len(value)} box(es) drawn, {self.n_targets} wanted (--targets)")
        if not all(
            isinstance(b, list)
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in b)
            for b in value
        ):
            raise InputError("boxes must be [x, y, w, h] numbers")
        h, w = image.shape[:2]
        return validate_boxes(value, w, h)


def pick_boxes(capture: Capture, picker: BoxPicker) -> tuple[Stamp, np.ndarray, np.ndarray]:
    """Show the (started) capture's frames on the page until boxes are POSTed; the frame
    they were drawn on is given back to the capture (the run starts on it), and (its stamp,
    its image, the (T, 4) xywh boxes) returned.

    Raises:
        InputError: the source ended before boxes were drawn.
    """
    timed = capture.kind != "file" or capture.config.realtime  # an unpaced file has no time
    later: list[tuple[Stamp, np.ndarray]] = []
    while picker.picked is None:
        if not timed and picker.jpeg_frame is not None:
            picker.event.wait(0.5)  # (a signal is handled between waits)
            continue
        item = capture.get()
        if item is None:
            raise InputError(f"{capture.source}: the source ended before the boxes were "
                             "drawn on the status page")  # fmt: skip
        if picker.picked is not None:  # taken while the boxes came: tracked after theirs
            later.append(item)
            break
        picker.offer(*item, force=picker.jpeg_frame is None)
    stamp, image, boxes = picker.picked
    for item in reversed([(stamp, image), *later]):
        capture.unget(item)
    return stamp, image, boxes
