"""The checks behind a :class:`steptrack.cli.track.TrackJob`: options to validated values.

Each function checks one part of ``steptrack track``'s options (numbers, boxes, start
frame, outputs, reinit, resume) and raises a one-line :class:`InputError` naming the option
or file; none of them creates a file.
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.boxes import BoxSpec, load_boxes_file, load_reinit_file, parse_box

VIDEO_OUT_SUFFIXES = (".mp4", ".avi", ".mov", ".m4v", ".mkv")


@dataclass(frozen=True)
class Outputs:
    """Where a run writes; only ``tracks`` is always written."""

    tracks: Path
    dlc: Path | None = None
    slp: Path | None = None
    overlay: Path | None = None



def check_numbers(args: argparse.Namespace) -> None:
    """Ranges of the numeric options and exactly one way of giving the targets."""
    if args.start_frame is not None and args.start_frame < 0:
        raise InputError(f"--start-frame must be >= 0, got {args.start_frame}")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames must be >= 1, got {args.max_frames}")
    if args.pcutoff is not None and not 0.0 <= args.pcutoff <= 1.0:
        raise InputError(f"--pcutoff must be between 0 and 1, got {args.pcutoff}")
    if args.threads is not None and args.threads < 1:
        raise InputError(f"--threads must be >= 1, got {args.threads}")
    if args.tau is not None and not 0.0 <= args.tau <= 1.0:
        raise InputError(f"--tau must be between 0 and 1, got {args.tau}")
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


def check_outputs(args: argparse.Namespace, video: Path) -> Outputs:
    """The output paths: right suffixes, distinct from each other and the video, writable."""
    from ..io.dlc import check_dlc_path
    from ..io.slp import check_slp_path

    stem = video.name if video.is_dir() else video.stem
    o = Outputs(
        tracks=Path(args.out) if args.out else Path.cwd() / f"{stem}.tracks.csv",
        dlc=Path(args.dlc) if args.dlc else None,
        slp=Path(args.slp) if args.slp else None,
        overlay=Path(args.video_out) if args.video_out else None,
    )
    if o.tracks.suffix.lower() != ".csv":
        raise InputError(f"{o.tracks}: the tracks output must end in .csv")
    named = [
        ("tracks CSV", o.tracks),
        ("DeepLabCut output", o.dlc),
        ("SLEAP output", o.slp),
        ("overlay video", o.overlay),
    ]
    seen: dict[Path, str] = {video.resolve(): "input video"}
    for what, p in named:
        if p is not None:
            if p.resolve() in seen:
                raise InputError(f"{p}: the {what} would overwrite the {seen[p.resolve()]}")
            seen[p.resolve()] = what
    if o.dlc is not None:
        check_dlc_path(o.dlc)
    if o.slp is not None:
        check_slp_path(o.slp)
    if o.overlay is not None and o.overlay.suffix.lower() not in VIDEO_OUT_SUFFIXES:
        raise InputError(f"{o.overlay}: overlay video must end in {', '.join(VIDEO_OUT_SUFFIXES)}")
    for what, p in named:
        if p is not None:
            check_writable(p, what)
    return o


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
    part: Path, ids: list[str], keypoints: tuple[str, ...], start: int, expected: int | None
) -> int | None:
    """Truncate a ``.partial`` to whole frames, check it belongs to this run; its last frame."""
    from ..io.tracks import header, last_complete_frame, read_tracks

    with open(part, encoding="utf-8", newline="") as f:
        first = f.readline()
    if first.rstrip("\r\n") != ",".join(header(keypoints)):
        raise InputError(f"{part}: written with other keypoints; delete it or drop --resume")
    last = last_complete_frame(part, len(ids))
    if last is None:
        return None
    t = read_tracks(part)
    if t.target_ids != ids:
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
