"""``steptrack boxes LABELS [--image NAME | --frame N]``: boxes from labels for ``--boxes``.

Prints a boxes JSON (``[{"id", "box": [x, y, w, h], "frame", "source"}]``) made by the
training box rule from one labelled frame (:func:`steptrack.labels.label_boxes.label_boxes`),
so ``steptrack track VIDEO_OR_FOLDER --boxes FILE`` starts there.
"""

from __future__ import annotations

import argparse
import json
import sys

from ..errors import InputError
from .common import add_overwrite, option_names

OPTIONS = {"image": "--image", "frame": "--frame", "source": "--source"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``boxes`` arguments."""
    parser.add_argument(
        "labels", metavar="LABELS", help="DeepLabCut project/CSV/H5, SLEAP .slp or COCO JSON"
    )
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--image", metavar="NAME", help="a labelled image, e.g. img0005.png")
    which.add_argument(
        "--frame",
        type=int,
        metavar="N",
        help="a frame as steptrack track numbers it (video frame, or image position in its "
        "folder); default: the first labelled frame",
    )
    parser.add_argument(
        "--source", metavar="TEXT", help="with several videos/folders: the one containing TEXT"
    )
    parser.add_argument("--model", metavar="NAME|DIR", help="bundle whose box rule to use")
    parser.add_argument("--out", metavar="FILE", help="write the JSON here instead of stdout")
    add_overwrite(parser, "--out (a boxes JSON)")


def run(args: argparse.Namespace) -> int:
    """Print (or write) the boxes JSON; returns 0."""
    from ..files.atomic import write_text
    from ..labels.label_boxes import label_boxes
    from ..labels.readers import read_labels

    if args.out:
        from ..files.outputs import BOXES_JSON, claim_output

        claim_output(args.out, BOXES_JSON, args.overwrite, "--out file")
    if args.frame is not None and args.frame < 0:
        raise InputError(f"--frame must be >= 0, got {args.frame}")
    rule = None
    if args.model:
        from ..analysis.eval_files import load_spec

        rule = load_spec(args.model).box_rule
    pose = read_labels(args.labels)
    with option_names(OPTIONS):
        boxes = label_boxes(pose, image=args.image, frame=args.frame, source=args.source, rule=rule)
    text = "[\n" + ",\n".join("  " + json.dumps(b.to_json()) for b in boxes) + "\n]\n"
    if args.out:
        write_text(args.out, text)
    else:
        sys.stdout.write(text)
    return 0
