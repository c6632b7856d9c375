"""``steptrack eval``: score a model on labelled frames, or a tracks CSV against labels.

* ``steptrack eval LABELS --model BUNDLE [--split test|train|all]``: the model runs on the
  labelled frames of that split, matched by source name
  (:func:`steptrack.analysis.label_eval.evaluate_labels`);
* ``steptrack eval TRACKS.csv LABELS``: a tracks CSV from ``steptrack track`` scored
  against the labels (:func:`steptrack.analysis.eval_files.evaluate_files`).

This module parses the options and prints the tables of :mod:`steptrack.analysis.report`.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import InputError
from .common import add_overwrite, option_names

OPTIONS = {
    "targets": "--targets",
    "frames": "--frames",
    "source": "--source",
    "split": "--split",
    "fps": "--fps",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``eval`` arguments."""
    parser.add_argument(
        "first",
        metavar="LABELS|TRACKS.csv",
        help="labels to run --model on, or a tracks CSV from steptrack track",
    )
    parser.add_argument(
        "ground_truth",
        nargs="?",
        metavar="LABELS",
        help="with a tracks CSV: its labels (SLEAP .slp, DeepLabCut project/CSV/H5, COCO JSON)",
    )
    parser.add_argument("--json", metavar="OUT", help="write every number to this JSON file")
    add_overwrite(parser, "--json / --images outputs")
    parser.add_argument(
        "--model",
        metavar="NAME|DIR",
        help="the bundle to run (LABELS form); with a tracks "
        "CSV: the bundle whose OKS sigmas and box rule to use",
    )
    labels = parser.add_argument_group("LABELS --model BUNDLE")
    labels.add_argument(
        "--split",
        default="test",
        help="which labelled frames: test, train or all (default test; all reports train "
        "and test side by side)",
    )
    labels.add_argument(
        "--split-file",
        metavar="split.json",
        help="the train/test split (default: the one the bundle recorded at export)",
    )
    labels.add_argument(
        "--images", metavar="DIR", help="write each test image with labels and predictions"
    )
    labels.add_argument(
        "--sequence-frames",
        type=int,
        default=8,
        metavar="N",
        help="frames of each synthetic sequence of the STEP setting (default 8)",
    )
    labels.add_argument(
        "--no-sequences", action="store_true", help="top-down per image only (faster)"
    )
    labels.add_argument("--threads", type=int, metavar="N", help="onnxruntime threads")
    tracks = parser.add_argument_group("TRACKS.csv LABELS")
    tracks.add_argument(
        "--targets",
        metavar="MAP",
        help="pair tracks with ground-truth tracks, e.g. track_0=fly0,track_1=fly1 "
        "(default: best box overlap on the first evaluated frames)",
    )
    tracks.add_argument(
        "--frames", metavar="A:B", help="evaluate frames A <= f < B only (either side optional)"
    )
    tracks.add_argument(
        "--source",
        metavar="TEXT",
        help="when the labels cover several videos / image folders: the one whose path "
        "contains TEXT",
    )
    tracks.add_argument(
        "--fps",
        type=float,
        metavar="FPS",
        help="frame rate for identity switches per hour "
        "(default: the video's; needed for image folders)",
    )


def parse_targets(text: str) -> dict[str, str]:
    """``track_0=fly0,track_1=fly1`` -> ``{"track_0": "fly0", ...}``."""
    out: dict[str, str] = {}
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise InputError(f"--targets: expected TRACK=GT pairs, got {part!r}")
        a, b = (s.strip() for s in part.split("=", 1))
        if not a or not b:
            raise InputError(f"--targets: expected TRACK=GT pairs, got {part!r}")
        out[a] = b
    return out


def parse_frames(text: str | None) -> tuple[int | None, int | None]:
    """``A:B`` (either side optional) -> (A, B): frames A <= f < B."""
    if not text:
        return None, None
    if ":" not in text:
        raise InputError(f"--frames: expected A:B, got {text!r}")
    a, b = text.split(":", 1)
    try:
        return (int(a) if a.strip() else None, int(b) if b.strip() else None)
    except ValueError:
        raise InputError(f"--frames: expected integers A:B, got {text!r}") from None


def _run_labels(args: argparse.Namespace) -> dict:
    from ..analysis.label_eval import evaluate_labels

    if not args.model:
        raise InputError("eval LABELS needs --model BUNDLE (or give TRACKS.csv LABELS)")
    if args.targets or args.frames or args.source:
        raise InputError("--targets, --frames and --source go with TRACKS.csv LABELS")
    if args.fps is not None:
        raise InputError("--fps goes with TRACKS.csv LABELS")
    if args.sequence_frames < 2:
        raise InputError(f"--sequence-frames must be >= 2, got {args.sequence_frames}")
    with option_names(OPTIONS):
        return evaluate_labels(
            args.first,
            args.model,
            split=args.split,
            split_file=args.split_file,
            images_dir=args.images,
            threads=args.threads,
            sequence_frames=args.sequence_frames,
            step_mode=not args.no_sequences,
        )


def run(args: argparse.Namespace) -> int:
    """Print the evaluation table (and write ``--json``); returns 0."""
    from ..analysis.report import format_label_table, format_table, write_json
    from ..files.outputs import DRAWINGS, EVAL_JSON, claim_output

    if args.json:  # before any work: an existing file is replaced only as --overwrite allows
        claim_output(args.json, EVAL_JSON, args.overwrite, "--json file")
    if args.images:
        claim_output(args.images, DRAWINGS, args.overwrite, "--images folder")
    if args.ground_truth is None:
        res = _run_labels(args)
        text = format_label_table(res)
        if args.images:
            text += f"\nwrote the drawn images to {args.images}"
    else:
        from ..analysis.eval_files import evaluate_files

        if args.images or args.split_file or args.split != "test":
            raise InputError("--split, --split-file and --images go with eval LABELS --model")
        targets = parse_targets(args.targets) if args.targets else None
        with option_names(OPTIONS):
            res = evaluate_files(
                args.first,
                args.ground_truth,
                targets=targets,
                model=args.model,
                frames=parse_frames(args.frames),
                source=args.source,
                fps=args.fps,
            )
        text = format_table(res)
    sys.stdout.write(text + "\n")
    if args.json:
        p = write_json(res, args.json)
        sys.stdout.write(f"wrote {p}\n")
    return 0
