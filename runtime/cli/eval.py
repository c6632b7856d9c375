"""``steptrack eval``: score a tracks CSV against ground-truth labels.

The scoring is :func:`steptrack.analysis.evaluation.evaluate_files`; this module parses
``--targets`` and ``--frames`` and prints the table of :mod:`steptrack.analysis.report`.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import InputError
from .common import option_names

OPTIONS = {"targets": "--targets", "frames": "--frames", "source": "--source"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``eval`` arguments."""
    parser.add_argument("tracks", metavar="TRACKS.csv", help="tracks CSV from steptrack track")
    parser.add_argument(
        "ground_truth",
        metavar="GROUND_TRUTH",
        help="labels: SLEAP .slp, DeepLabCut project/CSV/H5, or COCO JSON",
    )
    parser.add_argument("--json", metavar="OUT", help="write every number to this JSON file")
    parser.add_argument(
        "--targets",
        metavar="MAP",
        help="pair tracks with ground-truth tracks, e.g. track_0=fly0,track_1=fly1 "
        "(default: best box overlap on the first evaluated frames)",
    )
    parser.add_argument(
        "--model", metavar="NAME|DIR", help="bundle whose OKS sigmas and box rule to use"
    )
    parser.add_argument(
        "--frames", metavar="A:B", help="evaluate frames A <= f < B only (either side optional)"
    )
    parser.add_argument(
        "--source",
        metavar="TEXT",
        help="when the labels cover several videos / image folders: the one whose path "
        "contains TEXT",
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


def run(args: argparse.Namespace) -> int:
    """Print the evaluation table (and write ``--json``); returns 0."""
    from ..analysis.evaluation import evaluate_files
    from ..analysis.report import format_table, write_json

    targets = parse_targets(args.targets) if args.targets else None
    with option_names(OPTIONS):
        res = evaluate_files(
            args.tracks,
            args.ground_truth,
            targets=targets,
            model=args.model,
            frames=parse_frames(args.frames),
            source=args.source,
        )
    sys.stdout.write(format_table(res) + "\n")
    if args.json:
        p = write_json(res, args.json)
        sys.stdout.write(f"wrote {p}\n")
    return 0
