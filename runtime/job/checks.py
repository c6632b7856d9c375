"""The checks behind a job's plan (:mod:`steptrack.job.plan`): asked-for values to checked ones.

Each function checks one part of a :class:`~steptrack.job.TrackJob` against the files
(boxes, start frame, outputs, reinit, resume) and raises a one-line :class:`InputError`
naming the value or file; none of them creates a file (:func:`check_partial` only cuts a
torn last line off the ``.partial`` it is about to continue, under the run's lock). The
run record that ``resume`` compares is :mod:`steptrack.job.record`.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, ParameterError
from ..files.locks import lock_path
from ..files.outputs import claim_tracks_outputs
from ..files.records import done_record_path, frame_record_path, run_record_path
from ..io.boxes import BoxSpec, load_boxes_file, load_reinit_file
from ..io.tracks import partial_path
from .request import TrackJob

VIDEO_OUT_SUFFIXES = (".mp4", ".avi", ".mov", ".m4v", ".mkv")


@dataclass(frozen=True)
class Outputs:
    """Where a run writes; only ``tracks`` is always written (``frames``: image folders)."""

    tracks: Path
    dlc: Path | None = None
    slp: Path | None = None
    overlay: Path | None = None
    frames: Path | None = None  # the frame record beside ``tracks`` (io.frame_record)

    def finals(self) -> list[tuple[str, Path]]:
        """(what, path) of every output under its final name, tracks first."""
        named = [
            ("tracks CSV", self.tracks),
            ("DeepLabCut output", self.dlc),
            ("SLEAP output", self.slp),
            ("overlay video", self.overlay),
        ]
        return [(w, p) for w, p in named if p is not None]

    def extras(self) -> list[tuple[str, Path]]:
        """(what, path) of every file made with the tracks CSV (the overlay's .avi fallback too)."""
        out = self.finals()[1:]
        if self.overlay is not None and self.overlay.suffix.lower() != ".avi":
            out.append(("overlay video (.avi fallback)", self.overlay.with_suffix(".avi")))
        return out + ([("tracks CSV's frame record", self.frames)] if self.frames else [])

    def claim(self, overwrite: bool, resume: bool) -> None:
        """The output rule (:func:`steptrack.files.outputs.claim_tracks_outputs`), checked under
        the run's locks (so a live run on them is named by its lock, not by its .partial).

        Raises:
            OutputError: an existing output this run may not replace.
        """
        claim_tracks_outputs(
            self.tracks,
            self.extras(),
            partial_path(self.tracks),
            run_record_path(self.tracks),
            overwrite,
            resume,
        )

    def every_path(self) -> list[tuple[str, Path]]:
        """The final outputs, then every file a run writes beside them."""
        finals = self.finals()
        beside = [("tracks CSV's frame record", self.frames)] if self.frames is not None else []
        return (
            finals
            + [
                ("tracks CSV's .partial", partial_path(self.tracks)),
                ("tracks CSV's run record", run_record_path(self.tracks)),
                ("finished tracks CSV's run record", done_record_path(self.tracks)),
                *beside,
            ]
            + [(f"{w}'s lock file", lock_path(p)) for w, p in finals]
        )


def given_boxes(job: TrackJob) -> list[BoxSpec] | None:
    """The job's boxes, read from its boxes file (None: automatic initialisation)."""
    from ..checks import check_target_count

    if isinstance(job.boxes, Path):
        specs = load_boxes_file(job.boxes)
        check_target_count(len(specs), str(job.boxes))  # before the model or video loads
        return specs
    return None if job.boxes is None else list(job.boxes)


def resolve_start_frame(job: TrackJob, specs: list[BoxSpec] | None) -> int:
    """The start frame, the boxes file's frame or the auto-init frame (they must agree); 0."""
    start = job.start_frame
    frames = {s.frame for s in specs or [] if s.frame is not None}
    if len(frames) > 1:
        raise InputError(f"{job.boxes}: boxes are for different frames {sorted(frames)}")
    if frames:
        (bf,) = frames
        if start is None:
            start = bf
        elif bf != start:
            raise ParameterError(
                "start_frame", f"{job.boxes}: boxes are for frame {bf} but {{name}} is {start}"
            )
    if job.init_frame is not None:
        if start is not None and start != job.init_frame:
            raise ParameterError(
                "init_frame", f"{{name}} {job.init_frame} and the start frame {start} differ"
            )
        start = job.init_frame
    return 0 if start is None else int(start)


def check_boxes(specs: list[BoxSpec], width: int, height: int, frame: int) -> None:
    """Every box has a positive size and overlaps the frame (the tracker's own check)."""
    from ..tracking.tracker import validate_boxes

    for s in specs:
        try:
            validate_boxes(s.box, width, height)
        except InputError as e:
            raise InputError(f"target {s.target_id!r} on frame {frame}: {e}") from None


def check_writable(path: Path, what: str) -> None:
    """The output's folder exists and accepts a new file; nothing is left behind."""
    if path.is_dir():
        raise InputError(f"{path}: {what} path is a folder")
    parent = path.parent
    if not parent.is_dir():
        raise InputError(f"{path}: {what} folder {parent} does not exist")
    try:
        with tempfile.NamedTemporaryFile(dir=parent, prefix=".steptrack-check-"):
            pass
    except OSError as e:
        raise InputError(f"{path}: cannot write the {what} there ({e.strerror})") from None


def _identity(p: Path) -> tuple[Path, tuple[int, int] | None]:
    """What makes two paths the same file: the resolved path, or device and inode."""
    try:
        st = os.stat(p)
        inode: tuple[int, int] | None = (st.st_dev, st.st_ino)
    except OSError:
        inode = None
    return Path(os.path.realpath(p)), inode


def check_outputs(job: TrackJob, video: Path, inputs: Sequence[tuple[str, Path]] = ()) -> Outputs:
    """The output paths: right suffixes, writable, and distinct from each other and from
    every input (the video, the boxes and reinit files, the model's files), including the
    ``.partial``, run record and lock files a run writes beside them."""
    from ..io.dlc import check_dlc_path
    from ..io.slp import check_slp_path

    stem = video.name if video.is_dir() else video.stem
    tracks = job.out if job.out is not None else Path.cwd() / f"{stem}.tracks.csv"
    o = Outputs(
        tracks=tracks,
        dlc=job.dlc,
        slp=job.slp,
        overlay=job.video_out,
        frames=frame_record_path(tracks) if video.is_dir() else None,
    )
    if o.tracks.suffix.lower() != ".csv":
        raise InputError(f"{o.tracks}: the tracks output must end in .csv")
    seen: list[tuple[Path, tuple[int, int] | None, str]] = []
    for what, p in [("input video", video), *inputs, *o.every_path()]:
        real, inode = _identity(p)
        for real2, inode2, what2 in seen:
            if real == real2 or (inode is not None and inode == inode2):
                raise InputError(f"{p}: the {what} would overwrite the {what2}")
        seen.append((real, inode, what))
    if o.dlc is not None:
        check_dlc_path(o.dlc)
    if o.slp is not None:
        check_slp_path(o.slp)
    if o.overlay is not None and o.overlay.suffix.lower() not in VIDEO_OUT_SUFFIXES:
        raise InputError(f"{o.overlay}: overlay video must end in {', '.join(VIDEO_OUT_SUFFIXES)}")
    for what, p in o.finals():
        check_writable(p, what)
    return o


def input_paths(job: TrackJob, bundle: Any, precision: str) -> list[tuple[str, Path]]:
    """(what, path) of the files a run reads besides the video."""
    return job.inputs() + [("model file", f) for f in _model_files(bundle, precision)]


def _model_files(bundle: Any, precision: str) -> list[Path]:
    files = [Path(bundle.path) / "model.json"]
    files += [bundle.graph(kind, precision) for kind in ("memory", "frame")]
    return files


def load_reinit(
    path: Path, ids: list[str], start: int, width: int, height: int
) -> dict[int, dict[str, np.ndarray]]:
    """``--reinit``: frames after the start, known target ids, boxes on the frame."""
    reinit = load_reinit_file(path)
    for frame, boxes_at in reinit.items():
        if frame <= start:
            raise InputError(f"{path}: reinit frame {frame} is not after the start frame {start}")
        unknown = [tid for tid in boxes_at if tid not in ids]
        if unknown:
            raise InputError(
                f"{path}: unknown target id {unknown[0]!r} (targets: {', '.join(ids)})"
            )
        check_boxes([BoxSpec(t, b) for t, b in boxes_at.items()], width, height, frame)
    return reinit


def check_partial(
    part: Path, ids: Sequence[str], keypoints: tuple[str, ...], start: int, expected: int | None
) -> int | None:
    """Truncate a ``.partial`` to whole frames, check it belongs to this run; its last frame."""
    from ..io.tracks import header, last_complete_frame
    from ..io.tracks_read import read_tracks

    with open(part, encoding="utf-8", newline="") as f:
        first = f.readline()
    if first.rstrip("\r\n") != ",".join(header(keypoints)):
        raise InputError(f"{part}: written with other keypoints; delete it or drop --resume")
    last = last_complete_frame(part, len(ids))
    if last is None:
        return None
    t = read_tracks(part)
    if t.target_ids != list(ids):
        raise InputError(
            f"{part}: has targets {', '.join(t.target_ids)}, this run {', '.join(ids)}; "
            "delete it or drop --resume"
        )
    if int(t.frames[0]) != start:
        raise InputError(
            f"{part}: starts at frame {int(t.frames[0])}, this run at {start}; "
            "pass the same --start-frame or drop --resume"
        )
    if expected is not None and last >= start + expected:
        raise InputError(f"{part}: has frames up to {last}, past this run's last frame")
    return last
