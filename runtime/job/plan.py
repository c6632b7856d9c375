"""A job checked against its files: the :class:`Plan` a run executes, and what ``resume`` continues.

:func:`build_plan` checks everything a run needs while the video is open, before any output
file exists: the boxes parse and lie on the start frame (or automatic initialisation finds
them there), the model loads at its precision, the tracker's settings (the bundle's, then
the job's) are in range, every output folder is writable and no output (nor its
``.partial``, run record or lock file) is an input or another output.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..io.boxes import BoxSpec
from ..io.tracks import partial_path
from ..io.video import VideoReader
from ..model.bundle import Bundle
from ..tracker_config import TrackerConfig
from .checks import Outputs, check_boxes, check_outputs, check_partial, input_paths, load_reinit
from .record import (
    check_done_record,
    check_finished_csv,
    check_record,
    make_record,
    record_path,
    recorded,
)
from .request import TrackJob

__all__ = ["Plan", "build_plan", "resolve_resume"]

log = logging.getLogger(__name__)


def _rec(param: str) -> Any:
    """Metadata of a recorded field: ``param`` is the job parameter a refusal names."""
    return {"record": param}


@dataclass(frozen=True)
class Plan:
    """One checked job: what the run reads, writes and tracks with.

    The fields with ``record`` metadata go into the run record as they are (with the
    video's and the model's identity and every tracker setting): see
    :func:`steptrack.job.record.make_record`.
    """

    job: TrackJob
    video: Path
    frame_count: int
    bundle: Bundle
    outputs: Outputs
    config: TrackerConfig  # the bundle's settings, then the job's
    precision: str = field(metadata=_rec("precision"))
    threads: int = field(metadata=_rec("threads"))  # the runner's (the job's, or the default)
    start: int = field(metadata=_rec("start_frame"))  # the frame the boxes are on
    targets: tuple[str, ...] = field(metadata=_rec("targets"))
    boxes: np.ndarray = field(metadata=_rec("boxes"))  # (T, 4) xywh on the start frame
    init: str = field(metadata=_rec("init"))  # "boxes" or "auto"
    reinit: dict[int, dict[str, np.ndarray]] = field(metadata=_rec("reinit"))
    static_camera: bool = field(metadata=_rec("static_camera"))
    reserved: frozenset[Path] = frozenset()  # inputs and every path the run writes
    resume_after: int | None = None  # last frame already in the .partial
    finished: bool = False  # resumed with the CSV complete: only DLC / SLEAP left to write

    @property
    def record(self) -> dict[str, Any]:
        """The run record (:func:`steptrack.job.record.make_record`)."""
        return make_record(self)


def build_plan(job: TrackJob, specs: list[BoxSpec] | None, start: int, reader: VideoReader) -> Plan:
    """Check the rest of the job against the open video; creates no file."""
    from ..model import bundle as bundles
    from ..model.session import default_threads

    if specs is not None:
        check_boxes(specs, reader.width, reader.height, start)
    bundle = bundles.load(job.model)
    precision = job.precision or bundle.spec.default_precision
    bundle.graph("frame", precision)  # BundleError when the bundle lacks that precision
    config = TrackerConfig.from_spec(bundle.spec, **job.settings)
    if "pcutoff" not in job.settings and config.pcutoff is not None:
        log.info(
            "keypoints scoring below %g are written as NaN: the pcutoff model %r "
            "recorded (--pcutoff changes it)",
            config.pcutoff,
            bundle.name,
        )
    inputs = input_paths(job, bundle, precision)
    outputs = check_outputs(job, reader.path, inputs)
    if specs is None:
        specs = _find_targets(job, reader, start, bundle)
    ids = [s.target_id for s in specs]
    reinit = (
        load_reinit(job.reinit, ids, start, reader.width, reader.height)
        if job.reinit is not None
        else {}
    )
    reserved = {reader.path, *(p for _, p in inputs), *(p for _, p in outputs.every_path())}
    return Plan(
        job=job, video=reader.path, frame_count=reader.frame_count, bundle=bundle,
        outputs=outputs, config=config, precision=precision,
        threads=job.threads or default_threads(), start=start, targets=tuple(ids),
        boxes=np.stack([s.box for s in specs]), init=job.init, reinit=reinit,
        static_camera=job.static_camera, reserved=frozenset(reserved),
    )  # fmt: skip


def _find_targets(job: TrackJob, reader: VideoReader, start: int, bundle: Bundle) -> list[BoxSpec]:
    """Automatic initialisation: ``job.targets`` boxes on the start frame."""
    from ..autoinit.targets import find_targets

    found = find_targets(
        str(reader.path), int(job.targets or 0), init_frame=start, box_rule=bundle.spec.box_rule
    )
    specs = [BoxSpec(str(i), b) for i, b in enumerate(np.asarray(found, np.float64).reshape(-1, 4))]
    check_boxes(specs, reader.width, reader.height, start)
    return specs


def resolve_resume(plan: Plan, reader: VideoReader) -> Plan | None:
    """What ``resume`` continues (under the run's locks); None: the output is complete.

    Raises:
        InputError: the ``.partial`` (or the finished CSV) belongs to another run.
    """
    if not plan.job.resume:
        return plan
    tracks = plan.outputs.tracks
    part = partial_path(tracks)
    params = recorded(plan)
    if part.exists():
        check_record(tracks, plan.record, part, params)
        last = check_partial(part, list(plan.targets), plan.bundle.spec.keypoints, plan.start,
                             reader.expected_frames)  # fmt: skip
        return dataclasses.replace(plan, resume_after=last)
    if tracks.exists():
        if record_path(tracks).exists():  # the CSV is done; its DLC / SLEAP files are not
            check_record(tracks, plan.record, tracks, params)
            check_finished_csv(tracks)
            return dataclasses.replace(plan, finished=True)
        _check_finished(plan)
        log.warning("%s is already complete: nothing to resume", tracks)
        return None
    log.debug("no %s to resume; starting from the beginning", part)
    return plan


def _check_finished(plan: Plan) -> None:
    """A finished tracks CSV is this run's (keypoints, targets, start) and nothing is missing."""
    from ..io.tracks_read import read_tracks

    out = plan.outputs
    check_done_record(out.tracks, plan.record, plan.job.max_frames, recorded(plan))
    t = read_tracks(out.tracks)
    if (
        t.keypoint_names != tuple(plan.bundle.spec.keypoints)
        or t.target_ids != list(plan.targets)
        or (len(t.frames) and int(t.frames[0]) != plan.start)
    ):
        raise InputError(
            f"{out.tracks}: a finished run with other keypoints, targets or start "
            "frame; drop --resume to track again"
        )
    for what, p in out.finals()[1:]:
        if not p.exists() and not (what == "overlay video" and p.with_suffix(".avi").exists()):
            raise InputError(
                f"{out.tracks} is complete but {p} was never written; drop --resume to track again"
            )
