"""The checks behind a :class:`steptrack.cli.track.TrackJob`: options to validated values.

Each function checks one part of ``steptrack track``'s options (numbers, boxes, start
frame, outputs, reinit, resume) and raises a one-line :class:`InputError` naming the option
or file; none of them creates a file (:func:`check_partial` only cuts a torn last line off
the ``.partial`` it is about to continue, under the run's lock). The run record that
``--resume`` compares is :mod:`steptrack.cli.track_record`.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BundleError, InputError
from ..io.atomic import lock_path
from ..io.boxes import BoxSpec, load_boxes_file, load_reinit_file, parse_box
from ..io.outputs import claim_tracks_outputs, done_record_path
from ..io.tracks import partial_path
from .track_record import record_path

VIDEO_OUT_SUFFIXES = (".mp4", ".avi", ".mov", ".m4v", ".mkv")


def max_threads() -> int:
    """The largest ``--threads``: the library's bound (:func:`steptrack.tracker.max_threads`)."""
    from ..tracker import max_threads as bound

    return bound()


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
        named = [("tracks CSV", self.tracks), ("DeepLabCut output", self.dlc),
                 ("SLEAP output", self.slp), ("overlay video", self.overlay)]
        return [(w, p) for w, p in named if p is not None]

    def extras(self) -> list[tuple[str, Path]]:
        """(what, path) of every file made with the tracks CSV (the overlay's .avi fallback too)."""
        out = self.finals()[1:]
        if self.overlay is not None and self.overlay.suffix.lower() != ".avi":
            out.append(("overlay video (.avi fallback)", self.overlay.with_suffix(".avi")))
        return out + ([("tracks CSV's frame record", self.frames)] if self.frames else [])

    def claim(self, overwrite: bool, resume: bool) -> None:
        """The output rule (:func:`steptrack.io.outputs.claim_tracks_outputs`), checked under
        the run's locks (so a live run on them is named by its lock, not by its .partial).

        Raises:
            OutputError: an existing output this run may not replace.
        """
        claim_tracks_outputs(self.tracks, self.extras(), partial_path(self.tracks),
                             record_path(self.tracks), overwrite, resume)

    def every_path(self) -> list[tuple[str, Path]]:
        """The final outputs, then every file a run writes beside them."""
        finals = self.finals()
        beside = [("tracks CSV's frame record", self.frames)] if self.frames is not None else []
        return finals + [
            ("tracks CSV's .partial", partial_path(self.tracks)),
            ("tracks CSV's run record", record_path(self.tracks)),
            ("finished tracks CSV's run record", done_record_path(self.tracks)),
            *beside,
        ] + [(f"{w}'s lock file", lock_path(p)) for w, p in finals]


def check_numbers(args: argparse.Namespace) -> None:
    """Ranges of the numeric options and exactly one way of giving the targets."""
    if args.start_frame is not None and args.start_frame < 0:
        raise InputError(f"--start-frame must be >= 0, got {args.start_frame}")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames must be >= 1, got {args.max_frames}")
    if args.pcutoff is not None and not 0.0 <= args.pcutoff <= 1.0:
        raise InputError(f"--pcutoff must be between 0 and 1, got {args.pcutoff}")
    if args.threads is not None and not 1 <= args.threads <= max_threads():
        raise InputError(
            f"--threads must be between 1 and {max_threads()} (4 x the {os.cpu_count() or 1} "
            f"CPUs), got {args.threads}"
        )
    if args.tau is not None and not 0.0 < args.tau < 1.0:
        raise InputError(f"--tau must be between 0 and 1 (exclusive), got {args.tau}")
    if args.min_update_interval is not None and args.min_update_interval < 1:
        raise InputError(f"--min-update-interval must be >= 1, got {args.min_update_interval}")
    given = [
        n for n, v in (("--box", args.box), ("--boxes", args.boxes), ("--init", args.init)) if v
    ]
    if len(given) != 1:
        raise InputError(
            "give the targets with exactly one of --box, --boxes or --init auto"
            + (f" (got {' and '.join(given)})" if given else "")
        )
    if args.init and (args.targets is None or args.targets < 1):
        raise InputError("--init auto needs --targets N (N >= 1)")
    if not args.init and (args.targets is not None or args.init_frame is not None):
        raise InputError("--targets and --init-frame go with --init auto")


def given_boxes(args: argparse.Namespace) -> list[BoxSpec] | None:
    """The ``--box`` / ``--boxes`` targets (None with ``--init auto``)."""
    if args.box:
        return [
            BoxSpec(str(i), parse_box(b.replace(" ", "").split(","), f"--box {b!r}"))
            for i, b in enumerate(args.box)
        ]
    if args.boxes:
        return load_boxes_file(args.boxes)
    return None


def resolve_start_frame(args: argparse.Namespace, specs: list[BoxSpec] | None) -> int:
    """``--start-frame``, the boxes file's frame or ``--init-frame`` (they must agree); 0."""
    start = args.start_frame
    frames = {s.frame for s in specs or [] if s.frame is not None}
    if len(frames) > 1:
        raise InputError(f"{args.boxes}: boxes are for different frames {sorted(frames)}")
    if frames:
        (bf,) = frames
        if start is None:
            start = bf
        elif bf != start:
            raise InputError(f"{args.boxes}: boxes are for frame {bf} but --start-frame is {start}")
    if args.init and args.init_frame is not None:
        if start is not None and start != args.init_frame:
            raise InputError(f"--init-frame {args.init_frame} and --start-frame {start} differ")
        start = args.init_frame
    return 0 if start is None else int(start)


def check_boxes(specs: list[BoxSpec], width: int, height: int, frame: int) -> None:
    """Every box has a positive size and overlaps the frame (the tracker's own check)."""
    from ..tracker import validate_boxes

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


def check_outputs(
    args: argparse.Namespace, video: Path, inputs: Sequence[tuple[str, Path]] = ()
) -> Outputs:
    """The output paths: right suffixes, writable, and distinct from each other and from
    every input (the video, the boxes and reinit files, the model's files), including the
    ``.partial``, run record and lock files a run writes beside them."""
    from ..io import frame_record
    from ..io.dlc import check_dlc_path
    from ..io.slp import check_slp_path

    stem = video.name if video.is_dir() else video.stem
    tracks = Path(args.out) if args.out else Path.cwd() / f"{stem}.tracks.csv"
    o = Outputs(
        tracks=tracks,
        dlc=Path(args.dlc) if args.dlc else None,
        slp=Path(args.slp) if args.slp else None,
        overlay=Path(args.video_out) if args.video_out else None,
        frames=frame_record.record_path(tracks) if video.is_dir() else None,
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


def recorded_pcutoff(spec: Any) -> float | None:
    """The pcutoff a bundle recorded from its training labels (a DLC ``config.yaml``), if any.

    Export writes it to ``provenance.pcutoff``; the training config it also records
    (``provenance.config.data.pcutoff``) is read when that is missing.

    Raises:
        BundleError: the recorded value is not a number between 0 and 1.
    """
    prov = spec.provenance or {}
    value = prov.get("pcutoff")
    if value is None:
        cfg = prov.get("config")
        data = cfg.get("data") if isinstance(cfg, Mapping) else None
        value = data.get("pcutoff") if isinstance(data, Mapping) else None
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
        raise BundleError(f"model {spec.name!r}: recorded pcutoff {value!r} is not a number "
                          "between 0 and 1")
    return float(value)


def input_paths(args: argparse.Namespace, bundle: Any, precision: str) -> list[tuple[str, Path]]:
    """(what, path) of the files a run reads besides the video."""
    out: list[tuple[str, Path]] = []
    if args.boxes:
        out.append(("boxes file", Path(args.boxes)))
    if args.reinit:
        out.append(("reinit file", Path(args.reinit)))
    for f in _model_files(bundle, precision):
        out.append(("model file", f))
    return out


def _model_files(bundle: Any, precision: str) -> list[Path]:
    files = [Path(bundle.path) / "model.json"]
    files += [bundle.graph(kind, precision) for kind in ("memory", "frame")]
    return files


def load_reinit(
    path: str, ids: list[str], start: int, width: int, height: int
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
