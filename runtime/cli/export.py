"""``steptrack export CHECKPOINT BUNDLE_DIR``: a checkpoint to a verified model bundle.

Needs steptrack[train]; :func:`steptrack.export.onnx_export.export_bundle` does the work
and is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import import_train_side


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``export`` arguments."""
    parser.add_argument("checkpoint", help="checkpoint.pt / best.pt from steptrack train")
    parser.add_argument("bundle_dir", help="output bundle folder")
    parser.add_argument("--opset", type=int, default=17)
    parser.add_argument("--name", default=None, help="bundle name (default: the config's name)")
    parser.add_argument(
        "--min-update-interval",
        type=int,
        default=1,
        help="the bundle's default frames between memory updates (1: paper's rule)",
    )
    parser.add_argument(
        "--reference",
        default=None,
        help="also write a compact PyTorch checkpoint (no frozen trunk) for parity tests",
    )
    parser.add_argument("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    """Export and verify the bundle (and the ``--reference`` checkpoint); returns 0."""
    onnx_export = import_train_side("onnx_export")
    spec = onnx_export.export_bundle(
        args.checkpoint,
        Path(args.bundle_dir),
        opset=args.opset,
        name=args.name,
        quiet=args.quiet,
        min_update_interval=args.min_update_interval,
    )
    if args.reference:
        import torch  # present: the import above needed it

        train = import_train_side("train")
        compact = train.compact_checkpoint(train.load_checkpoint(args.checkpoint))
        torch.save(compact, args.reference)
    if not args.quiet:
        sys.stdout.write(
            f"wrote {args.bundle_dir}: max |ort - torch| = "
            f"{spec.export_check['max_abs_diff']:.2e}\n"
        )
    return 0
