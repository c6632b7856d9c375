"""``steptrack models``: list the shipped model bundles."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``models`` arguments."""
    parser.add_argument("--names", action="store_true", help="print names only")


def run(args: argparse.Namespace) -> int:
    """Print one line per shipped bundle (or its name only); returns 0."""
    from ..errors import BundleError
    from ..model import bundle as bundles

    names = bundles.list_bundles()
    if args.names:
        for n in names:
            sys.stdout.write(n + "\n")
        return 0
    if not names:
        sys.stdout.write("no shipped model bundles\n")
        return 0
    for n in names:
        try:
            b = bundles.load(n)
        except BundleError as e:
            sys.stdout.write(f"{n}  (broken: {e})\n")
            continue
        default = " (default)" if n == bundles.DEFAULT_MODEL else ""
        s = b.spec
        sys.stdout.write(
            f"{n}{default}  {s.num_keypoints} keypoints, crop {s.crop_size}px, "
            f"precisions: {', '.join(s.files)}\n"
        )
    return 0
