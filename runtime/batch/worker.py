"""What a worker runs for one video: ``steptrack track`` itself, with a per-process model.

:func:`run_task` parses the task's arguments with ``steptrack track``'s own parser and calls
:func:`steptrack.cli.track.run`, so a batch output is what the single command writes. The
only difference is the tracker factory: the onnxruntime sessions (the loaded model) are
kept in this process and reused by the next video with the same bundle, precision and
thread count. A :class:`~steptrack.errors.StepError` (a missing or corrupt video, a bad
boxes file) is this video's failure and is returned, not raised, so Dask does not retry
it; anything else propagates and Dask retries the task.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path
from typing import Any

from ..errors import StepError
from ..pipeline import SteppingTracker
from .tasks import Task, count_tracks, note_attempt, write_record

log = logging.getLogger(__name__)

# (bundle folder, precision, threads, graph files' stamps) -> a loaded runner; one process
# tracks one video at a time, so no lock is needed.
_RUNNERS: dict[tuple[object, ...], Any] = {}
_MAX_RUNNERS = 4


def _graph_stamps(job: Any) -> tuple[object, ...]:
    stamps: list[object] = []
    for kind in ("memory", "frame"):
        st = Path(job.bundle.graph(kind, job.precision)).stat()
        stamps += [st.st_size, st.st_mtime_ns]
    return tuple(stamps)


def cached_tracker(job: Any, loaded: list[bool] | None = None) -> SteppingTracker:
    """``make_tracker(job)``, reusing the runner of an earlier job with the same model.

    Args:
        job: the :class:`steptrack.cli.track.TrackJob`.
        loaded: gets ``True`` appended when the model had to be loaded.
    """
    from ..cli import track
    from ..tracker import Tracker

    key = (str(job.bundle.path), job.precision, job.threads, _graph_stamps(job))
    runner = _RUNNERS.get(key)
    if runner is not None and runner.spec == job.bundle.spec:
        return Tracker(job.bundle, threads=job.threads, tau=job.tau, precision=job.precision,
                       min_update_interval=job.min_update_interval, runner=runner)  # fmt: skip
    tracker = track.make_tracker(job)
    if loaded is not None:
        loaded.append(True)
    runner = getattr(tracker, "runner", None)
    if runner is not None:
        if len(_RUNNERS) >= _MAX_RUNNERS:
            _RUNNERS.clear()
        _RUNNERS[key] = runner
    return tracker


def track_parser() -> argparse.ArgumentParser:
    """``steptrack track``'s parser."""
    from ..cli import track

    parser = argparse.ArgumentParser(prog="steptrack track")
    track.add_arguments(parser)
    return parser


def run_task(task: Task) -> dict[str, Any]:
    """Track one video; returns ``status`` (done / failed), counts, timing and the error."""
    from ..cli import track

    t0 = time.perf_counter()
    note_attempt(task)
    args = track_parser().parse_args([*task.argv, *(["--resume"] if task.resume else [])])
    loaded: list[bool] = []
    result: dict[str, Any] = {"index": task.index, "pid": os.getpid(), "model_loaded": False}
    try:
        rc = track.run(args, tracker_factory=lambda job: cached_tracker(job, loaded))
    except StepError as e:
        return {**result, "status": "failed", "error": str(e), "model_loaded": bool(loaded)}
    if rc != 0:
        return {**result, "status": "failed", "error": f"steptrack track exited with {rc}",
                "model_loaded": bool(loaded)}  # fmt: skip
    frames, targets = count_tracks(task.tracks)
    seconds = time.perf_counter() - t0
    write_record(task, frames, targets, seconds)
    return {**result, "status": "done", "frames": frames, "targets": targets,
            "seconds": seconds, "model_loaded": bool(loaded)}  # fmt: skip
