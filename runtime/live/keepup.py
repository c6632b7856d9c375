"""Whether tracking keeps up with the source, said in one warning line with what to change.

A live run whose tracking takes longer than the source's frame period drops frames at the
queue (``--drop oldest``, the default), and the rows of those frames are ``dropped``. A
station left unattended should say so in its log while it runs, not only in the counters
at the end: :class:`KeepUpCheck` (a sink) counts the frames the queue dropped in windows of
:data:`WINDOW` captured frames, after the first window (start-up: the model's first calls
are slow), and warns once when a window dropped more than :data:`DROP_WARN` of its frames,
with the tracker's own time a frame against the frame period. The bar is the groups-live
one: at most 2% of the frames dropped. The last whole window's numbers are also on the
status page (``recent_dropped_pct``, ``tracking_ms``: the headroom against the frame period).
"""

from __future__ import annotations

import logging
import math
import os
from typing import Any

log = logging.getLogger(__name__)

DROP_WARN = 0.02  # share of a window's captured frames the queue may drop without a warning
WINDOW = 250  # captured frames a window (10 s at 25 fps); the first one is not judged


def behind_line(
    captured: int, dropped: int, fps: float, tracking_ms: float, targets: int, load: float
) -> str | None:
    """The warning for ``dropped`` of ``captured`` frames dropped by the queue, or None when
    that is at most :data:`DROP_WARN` of them. ``tracking_ms``: the tracker's time a frame
    (NaN: not known); ``fps``: the source's rate (0: not known); ``load``: load average.
    Tracking slower than the frame period on average needs less work a frame; faster on
    average, the drops came in bursts, and the line says so."""
    if captured < 1 or dropped / captured <= DROP_WARN:
        return None
    line = (
        f"tracking falls behind the source: the queue dropped {dropped} of {captured} "
        f"frames ({100.0 * dropped / captured:.1f}%)"
    )
    period = 1000.0 / fps if fps > 0 else math.nan
    if math.isfinite(tracking_ms) and tracking_ms < period:  # enough on average: bursts
        return line + (
            f"; tracking {targets} target(s) took {tracking_ms:.0f} ms a frame on average, "
            f"within the {period:.0f} ms between frames at {fps:g} fps, so the drops came in "
            "bursts (a lost target's search, other programs on these cores; a larger --queue "
            f"absorbs short ones; load average {load:.1f})"
        )
    if math.isfinite(tracking_ms):
        line += f"; tracking {targets} target(s) took {tracking_ms:.0f} ms a frame"
        if fps > 0:
            line += f" against {period:.0f} ms between frames at {fps:g} fps"
    return line + (
        "; track fewer targets, lower the frame rate, or give the run more free cores "
        f"(load average {load:.1f})"
    )


class KeepUpCheck:
    """Warns once when a window of the run dropped too many frames (module doc).

    Args:
        capture: the run's capture (``captured`` and ``dropped`` counters, ``fps``).
        tracker: the run's tracker (its ``stats``: seconds by stage, steps) or None.
        window: captured frames a window.
    """

    def __init__(self, capture: Any, tracker: Any = None, window: int = WINDOW) -> None:
        self.capture, self.tracker, self.window = capture, tracker, window
        self.warned = False
        # the last whole window: its frames, the share the queue dropped, tracking ms a frame
        self.recent: dict[str, float | int | None] = {}
        self._mark: tuple[int, int, float, int] | None = None  # window start
        self._skipped = False  # the first window (start-up) is over

    def _now(self) -> tuple[int, int, float, int]:
        st = getattr(self.tracker, "stats", None)
        busy = sum(st.times.values()) if st is not None else math.nan
        steps = st.frames if st is not None else 0
        return int(self.capture.captured), int(self.capture.dropped), busy, steps

    def write(self, frame_index: int, frame: Any, result: Any) -> None:
        now = self._now()
        if self._mark is None:
            self._mark = now
            return
        if now[0] - self._mark[0] < self.window:
            return
        (c0, d0, b0, s0), (c1, d1, b1, s1) = self._mark, now
        ms = 1000.0 * (b1 - b0) / (s1 - s0) if s1 > s0 else math.nan
        self._mark = now
        self.recent = {
            "recent_frames": c1 - c0,
            "recent_dropped_pct": round(100.0 * (d1 - d0) / (c1 - c0), 2),
            "tracking_ms": round(ms, 1) if math.isfinite(ms) else None,
        }
        if not self._skipped:  # the first window (start-up) is shown, not judged
            self._skipped = True
            return
        if self.warned:
            return
        targets = len(getattr(self.tracker, "states", ()) or ())
        line = behind_line(c1 - c0, d1 - d0, float(self.capture.fps or 0.0), ms, targets,
                           os.getloadavg()[0])  # fmt: skip
        if line is not None:
            log.warning("%s", line)
            self.warned = True

    def status(self) -> dict[str, float | int | None]:
        """The last whole window, for the status page (empty before the first one ends)."""
        return dict(self.recent)

    def close(self) -> None:
        """Nothing to finish (the end of the run logs its counters)."""

    def abort(self) -> None:
        """Nothing to undo."""
