"""``steptrack live``: track cameras and network streams as they run (see docs/live.md).

The same pipeline as ``steptrack track`` (:func:`steptrack.tracking.pipeline.run`) with a live
source (:class:`LiveSource` over a :class:`Capture` thread) and live sinks: segmented tracks
CSVs (and a video beside each), a UDP publisher, processors, a status page and snapshots
for ``--resume``.
"""

from __future__ import annotations

from .capture import Capture, CaptureConfig, LiveSource, Stamp
from .options import LiveOptions
from .publish import Processor, UdpPublisher, load_processor
from .recorder import VideoRecorder
from .run import LiveSummary, build, run_live

__all__ = [
    "Capture",
    "CaptureConfig",
    "LiveOptions",
    "LiveSource",
    "LiveSummary",
    "Processor",
    "Stamp",
    "UdpPublisher",
    "VideoRecorder",
    "build",
    "load_processor",
    "run_live",
]
