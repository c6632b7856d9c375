"""What one live run is told: :class:`LiveOptions`, and their bounds (:func:`check_options`).

The options are the command's (``steptrack live``) or a library caller's, checked: their
tracker settings on construction, their bounds (targets, segment length, queue, ``--init
page`` without ``--serve``) by :func:`check_options` before anything is loaded or written.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..checks import check_target_count
from ..errors import InputError, ParameterError
from ..io.boxes import BoxSpec
from ..tracker_config import TrackerConfig
from .capture import CaptureConfig
from .clock import REAL_CLOCK, Clock
from .predict import PredictConfig
from .sources import Opener, open_capture

MIN_SEGMENT_S = 1.0  # shorter segments make a file (and rewrite live.json) every frame
MAX_QUEUE = 64  # frames waiting for the tracker: a 1080p frame is 6 MB, so 64 is ~400 MB


@dataclass(frozen=True)
class LiveOptions:
    """Everything one live run needs (the command's options, checked).

    ``settings`` are :class:`~steptrack.TrackerConfig` settings over the bundle's (``tau``,
    ``pcutoff``...), as a :class:`~steptrack.job.TrackJob`'s: checked on construction
    (:class:`~steptrack.errors.ParameterError` naming the setting), handed to the tracker.
    """

    source: str
    out_dir: Path
    boxes: tuple[BoxSpec, ...] = ()  # on the first frame; empty with resume
    model: str | None = None
    precision: str | None = None
    threads: int | None = None
    split: bool = True  # several targets as slices at once (steptrack.model.session.SplitGraph)
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    segment_s: float = 3600.0
    publish: tuple[str, ...] = ()  # udp://HOST:PORT
    processors: tuple[str, ...] = ()  # module:Class
    serve: str | None = None  # [HOST:]PORT
    dlc: str | None = None  # "h5" or "csv": a DeepLabCut file per finished segment
    slp: bool = False  # a SLEAP file per finished segment
    resume: bool = False
    auto_targets: int | None = None  # --init auto --targets N: find the animals first
    auto_seconds: float = 10.0  # how long auto-init watches the scene
    page: bool = False  # --init page: the boxes are drawn on the status page (needs serve)
    page_targets: int | None = None  # --init page --targets N: that many boxes
    check_boxes: bool = True  # given boxes that hold no animal on the first frame: refused
    snapshot_s: float = 5.0
    quiet: bool = False
    record_video: bool = False  # an MP4 beside each segment, frame k = row frame k
    wait_for_source: bool = False  # a camera or stream down at start is waited for (resume too)
    clock: Clock = field(default=REAL_CLOCK, compare=False, repr=False)  # tests: a fake one
    opener: Opener = field(default=open_capture, compare=False, repr=False)  # tests: fakes
    settings: Mapping[str, Any] = field(default_factory=dict)  # TrackerConfig settings
    triggers: Path | None = None  # --triggers rules.toml (steptrack.live.triggers)
    predict: PredictConfig | None = None  # --predict-ms / --predict auto

    def __post_init__(self) -> None:
        object.__setattr__(self, "settings", dict(self.settings))
        if "threads" in self.settings:
            raise ParameterError(
                "threads", "give {name} as LiveOptions.threads, not in its settings"
            )
        TrackerConfig().replace(**self.settings)  # unknown names and ranges, once


def check_options(options: LiveOptions) -> None:
    """The bounds of a live run's options, checked before anything is loaded or written.

    Raises:
        InputError: too many targets, a segment under :data:`MIN_SEGMENT_S`, a queue over
            :data:`MAX_QUEUE`, ``page`` without ``serve``.
    """
    o = options
    check_target_count(o.page_targets or 0, "--targets")
    check_target_count(o.auto_targets or len(o.boxes), "--targets" if o.auto_targets else
                       "--boxes")  # fmt: skip
    if o.page and o.serve is None:
        raise InputError("--init page needs --serve [HOST:]PORT (the page the boxes are "
                         "drawn on)")  # fmt: skip
    if not o.segment_s >= MIN_SEGMENT_S:
        raise InputError(
            f"--segment {o.segment_s:g}s: segments are at least {MIN_SEGMENT_S:g} "
            "s long (each is a file, and finishing one rewrites live.json)"
        )
    if not 1 <= o.capture.queue_size <= MAX_QUEUE:
        raise InputError(
            f"--queue must be between 1 and {MAX_QUEUE} frames, got {o.capture.queue_size}"
        )
