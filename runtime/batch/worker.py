"""What a worker runs for one video: the task's tracking job, with a per-process model.

:func:`run_task` runs the :class:`~steptrack.job.TrackJob` the task carries through
:func:`steptrack.job.run`, the call under ``steptrack track``, so a batch output is what
the single command writes. The loaded models (onnxruntime sessions) are kept in this
process (:class:`~steptrack.model.session.RunnerCache`) and reused by the next video with the
same bundle, precision and thread count. A :class:`~steptrack.errors.StepError` (a missing
or corrupt video, a bad boxes file) is this video's failure and is returned, not raised,
so Dask does not retry it; anything else propagates and Dask retries the task.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from typing import Any

from ..errors import StepError
from ..model.session import RunnerCache
from .tasks import Task, count_tracks, note_attempt, write_record

log = logging.getLogger(__name__)

# This worker process's loaded models; a process tracks one video at a time, so no lock.
RUNNERS = RunnerCache(size=4)


def run_task(task: Task, runners: RunnerCache | None = None) -> dict[str, Any]:
    """Track one video; returns ``status`` (done / failed), counts, timing and the error."""
    from ..job import run

    if task.job is None:
        raise ValueError(f"task {task.name} carries no job")
    runners = RUNNERS if runners is None else runners
    t0 = time.perf_counter()
    note_attempt(task)
    logging.getLogger("steptrack").setLevel(logging.WARNING)
    loads = runners.loads
    result: dict[str, Any] = {"index": task.index, "pid": os.getpid(), "model_loaded": False}
    try:
        run(dataclasses.replace(task.job, resume=task.resume), runners)
    except StepError as e:
        return {**result, "status": "failed", "error": str(e),
                "model_loaded": runners.loads > loads}  # fmt: skip
    frames, targets = count_tracks(task.tracks)
    seconds = time.perf_counter() - t0
    write_record(task, frames, targets, seconds)
    return {**result, "status": "done", "frames": frames, "targets": targets,
            "seconds": seconds, "model_loaded": runners.loads > loads}  # fmt: skip
