"""One task per video: its tracking job, output names, record and summary.

A task's outputs are ``DIR/<name>.tracks.csv`` plus the chosen formats (``<name>.dlc.h5``
or ``.dlc.csv``, ``<name>.slp``, ``<name>.overlay.mp4``), where ``<name>`` is the video's
stem, made unique with ``-2``, ``-3``, ... when two videos share one. Beside them,
``DIR/.batch/`` keeps per video a record of the finished run (``<name>.json``: what the
outputs were made from, frames, targets) and an attempts log (``<name>.attempts``: one line
per try). ``--resume`` skips a video whose outputs all exist, whose ``.partial`` is gone and
whose record matches the video, boxes, model and options of this batch (the model as the
job's run record names it: its manifest and graph files hashed, so a changed ``.onnx``
tracks the video again).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import socket
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from .. import jsonsafe
from ..errors import StepError
from ..files.atomic import write_text
from ..files.records import BATCH_DIR, batch_attempts_path, batch_record_path, partial_path
from ..job import TrackJob
from ..model.bundle import DEFAULT_MODEL
from .videos import Entry

STATE_DIR = BATCH_DIR  # the per-video records: io/records.py names them
SUMMARY_NAME = "summary.csv"
SUMMARY_COLUMNS = (
    "video", "output", "status", "frames", "targets", "seconds", "fps", "attempts", "error",
)  # fmt: skip


@dataclass(frozen=True)
class Formats:
    """The outputs besides the tracks CSV: DLC (``"h5"`` / ``"csv"`` / None), SLEAP, overlay."""

    dlc: str | None = None
    slp: bool = False
    overlay: bool = False


@dataclass(frozen=True)
class Task:
    """One video's run; picklable, so it travels to the worker as it is.

    Attributes:
        index: the video's position in the batch (the summary's row order).
        video: the video as given (absolute).
        name: the unique output stem.
        out_dir: the output folder (absolute).
        job: the tracking job (:class:`steptrack.job.TrackJob`, ``resume`` off).
        formats: the outputs besides the tracks CSV.
        fingerprint: what the outputs depend on (JSON text), compared by ``--resume``.
        resume: continue the ``.partial`` of an interrupted run.
    """

    index: int
    video: str
    name: str
    out_dir: str
    job: TrackJob | None = None
    formats: Formats = field(default_factory=Formats)
    fingerprint: str = ""
    resume: bool = False

    def path(self, suffix: str) -> Path:
        """``DIR/<name><suffix>``."""
        return Path(self.out_dir) / f"{self.name}{suffix}"

    @property
    def tracks(self) -> Path:
        """The tracks CSV."""
        return self.path(".tracks.csv")

    def outputs(self) -> list[Path]:
        """Every output the task writes (the overlay as requested; see :meth:`complete`)."""
        out = [self.tracks]
        if self.formats.dlc is not None:
            out.append(self.path(f".dlc.{self.formats.dlc}"))
        if self.formats.slp:
            out.append(self.path(".slp"))
        if self.formats.overlay:
            out.append(self.path(".overlay.mp4"))
        return out

    @property
    def record(self) -> Path:
        """The record of the finished run."""
        return batch_record_path(self.out_dir, self.name)

    @property
    def attempts_log(self) -> Path:
        """One line per attempt (PID and host of the worker)."""
        return batch_attempts_path(self.out_dir, self.name)


def output_stems(videos: Sequence[Path]) -> list[str]:
    """The video stems (an image folder: its name), repeated ones made unique in order."""
    taken: set[str] = set()
    names = []
    for v in videos:
        stem = v.name if v.is_dir() else v.stem
        name, n = stem, 1
        while name in taken:
            n += 1
            name = f"{stem}-{n}"
        taken.add(name)
        names.append(name)
    return names


def _sha256(path: Path) -> str | None:
    try:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        return h.hexdigest()
    except OSError:
        return None


def _stamp(path: Path) -> dict[str, object]:
    """Path, size and modification time of a video (an image folder: of its listing)."""
    try:
        st = path.stat()
    except OSError:
        return {"path": str(path), "missing": True}
    if path.is_dir():
        listing = sorted((p.name, p.stat().st_size) for p in path.iterdir() if p.is_file())
        digest = hashlib.sha256(json.dumps(listing).encode()).hexdigest()
        return {"path": str(path), "listing": digest}
    return {"path": str(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def _model_stamp(model: str | None) -> dict[str, object]:
    """The model as the job's run record names it (its manifest and graphs hashed:
    :func:`steptrack.job.record.model_identity`), so a changed graph re-tracks."""
    from ..job.record import model_identity
    from ..model import bundle as bundles

    name = model or bundles.DEFAULT_MODEL
    try:
        b = bundles.load(name)
        return {"model": model_identity(b, b.spec.default_precision)}
    except StepError:
        return {"model": name}


def fingerprint(
    entry: Entry,
    models: dict[str | None, dict[str, object]] | None = None,
    static_camera: bool = False,
) -> str:
    """What a run's outputs depend on, as JSON text (thread counts and formats aside).

    Args:
        entry: the video.
        models: a cache of model stamps for the entries of one batch.
    """
    models = {} if models is None else models
    if entry.model not in models:
        models[entry.model] = _model_stamp(entry.model)
    d = {
        "video": _stamp(entry.video),
        "boxes": None if entry.boxes is None else [str(entry.boxes), _sha256(entry.boxes)],
        "init": entry.init,
        "targets": entry.targets,
        **models[entry.model],
        "start_frame": entry.start_frame,
        "max_frames": entry.max_frames,
        **({"static_camera": True} if static_camera else {}),  # older records lack it
    }
    return json.dumps(d, sort_keys=True)


def track_job(
    entry: Entry, task: Task, threads: int | None, static_camera: bool = False
) -> TrackJob:
    """The tracking job of one video (every path absolute; progress bar off)."""
    f = task.formats
    return TrackJob(
        source=entry.video, boxes=entry.boxes, targets=entry.targets if entry.init else None,
        model=entry.model or DEFAULT_MODEL, out=task.tracks,
        dlc=task.path(f".dlc.{f.dlc}") if f.dlc is not None else None,
        slp=task.path(".slp") if f.slp else None,
        video_out=task.path(".overlay.mp4") if f.overlay else None,
        start_frame=entry.start_frame, max_frames=entry.max_frames,
        static_camera=static_camera, quiet=True,
        threads=threads,
    )  # fmt: skip


def make_tasks(
    entries: Sequence[Entry],
    out_dir: Path,
    formats: Formats,
    threads: int | None,
    static_camera: bool = False,
) -> list[Task]:
    """One task per entry, in order."""
    out = str(Path(out_dir).resolve())
    tasks = []
    models: dict[str | None, dict[str, object]] = {}
    for i, (entry, name) in enumerate(zip(entries, output_stems([e.video for e in entries]))):
        stamp = fingerprint(entry, models, static_camera)
        t = Task(i, str(entry.video), name, out, None, formats, stamp)
        tasks.append(replace(t, job=track_job(entry, t, threads, static_camera)))
    return tasks


def read_record(task: Task) -> dict | None:
    """The record of the task's finished run, or None."""
    try:
        return jsonsafe.loads(task.record.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def complete(task: Task) -> dict | None:
    """The record when every output exists, no ``.partial`` is left and the record matches."""
    for p in task.outputs():
        ok = p.is_file() or (p.suffix == ".mp4" and p.with_suffix(".avi").is_file())
        if not ok:
            return None
    if partial_path(task.tracks).exists():
        return None
    rec = read_record(task)
    if rec is None or rec.get("fingerprint") != task.fingerprint:
        return None
    return rec


def write_record(task: Task, frames: int, targets: int, seconds: float) -> None:
    """Record the finished run (written last, so a record means complete outputs)."""
    d = {"fingerprint": task.fingerprint, "frames": frames, "targets": targets,
         "seconds": round(seconds, 3)}  # fmt: skip
    write_text(task.record, json.dumps(d, indent=1) + "\n")


def note_attempt(task: Task) -> None:
    """Append this process's PID and host to the task's attempts log."""
    with open(task.attempts_log, "a", encoding="utf-8") as f:
        f.write(f"{os.getpid()} {socket.gethostname()}\n")


def attempts(task: Task) -> list[tuple[int, str]]:
    """(PID, host) of every attempt so far."""
    try:
        lines = task.attempts_log.read_text(encoding="utf-8").splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        parts = line.split(maxsplit=1)
        if parts and parts[0].isdigit():
            out.append((int(parts[0]), parts[1] if len(parts) > 1 else ""))
    return out


def count_tracks(path: Path) -> tuple[int, int]:
    """(frames, targets) of a tracks CSV, from its first two columns."""
    frames: set[str] = set()
    targets: set[str] = set()
    with open(path, encoding="utf-8", newline="") as f:
        reader = csv.reader(f)
        next(reader, None)
        for row in reader:
            if len(row) >= 2:
                frames.add(row[0])
                targets.add(row[1])
    return len(frames), len(targets)


def summary_row(
    task: Task,
    status: str,
    frames: int | None = None,
    targets: int | None = None,
    seconds: float | None = None,
    error: str = "",
) -> dict[str, object]:
    """One line of ``summary.csv``."""
    fps = frames / seconds if frames is not None and seconds else math.nan
    return {
        "video": task.video,
        "output": task.tracks.name,
        "status": status,
        "frames": "" if frames is None else frames,
        "targets": "" if targets is None else targets,
        "seconds": "" if seconds is None else f"{seconds:.2f}",
        "fps": "" if math.isnan(fps) else f"{fps:.2f}",
        "attempts": len(attempts(task)),
        "error": " ".join(error.split()),
    }


def write_summary(path: Path, rows: Iterable[dict[str, object]]) -> Path:
    """``summary.csv``, written atomically (a reader never sees half of it)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return write_text(path, buf.getvalue())
