"""``steptrack export RUN|CHECKPOINT BUNDLE_DIR``: a checkpoint to a verified model bundle.

RUN is a ``steptrack train`` run folder (its best.pt is exported). The bundle's model.json
records the training command, the train/test split and the DLC pcutoff.

Needs steptrack[train]; :func:`steptrack.export.onnx_export.export_bundle` does the work
and is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..files.atomic import atomic_output
from ..files.outputs import BUNDLE, CHECKPOINT, claim_output
from .common import add_overwrite, import_train_side


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``export`` arguments."""
    parser.add_argument(
        "checkpoint", metavar="RUN|CHECKPOINT", help="run folder (its best.pt) or a checkpoint .pt"
    )
    parser.add_argument("bundle_dir", help="output bundle folder")
    parser.add_argument(
        "--opset",
        type=int,
        default=None,
        help="ONNX opset (default: the exporter's, 18; 17 with --legacy-exporter)",
    )
    parser.add_argument(
        "--legacy-exporter",
        action="store_true",
        help="torch's TorchScript-based ONNX exporter (deprecated since torch 2.9), only to "
        "re-create a bundle exported before the torch.export-based default (v6.1's graphs)",
    )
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
    parser.add_argument(
        "--kp-decoder",
        choices=["offset", "vote"],
        default="offset",
        help="how the bundle reads keypoints from its maps (see steptrack.encoding)",
    )
    parser.add_argument(
        "--with-weights",
        action="store_true",
        help="also store the compact PyTorch weights as BUNDLE/reference.pt "
        "(so `steptrack train --init-from BUNDLE` can start from this bundle)",
    )
    add_overwrite(parser, "BUNDLE_DIR (a folder with model.json) and --reference")
    parser.add_argument("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    """Export and verify the bundle (and the ``--reference`` checkpoint); returns 0."""
    # Both outputs are checked before any work (a refusal costs nothing).
    claim_output(args.bundle_dir, BUNDLE, args.overwrite, "bundle")
    if args.reference:
        claim_output(args.reference, CHECKPOINT, args.overwrite, "--reference checkpoint")
    onnx_export = import_train_side("onnx_export")
    spec = onnx_export.export_bundle(
        args.checkpoint,
        Path(args.bundle_dir),
        opset=args.opset,
        name=args.name,
        quiet=args.quiet,
        min_update_interval=args.min_update_interval,
        kp_decoder=args.kp_decoder,
        with_weights=args.with_weights,
        overwrite=args.overwrite,
        legacy_exporter=args.legacy_exporter,
    )
    if args.reference:
        import torch  # present: the import above needed it

        checkpoints = import_train_side("checkpoint")
        ckpt = checkpoints.load_checkpoint(checkpoints.resolve_checkpoint(args.checkpoint))
        compact = checkpoints.compact_checkpoint(ckpt)
        with atomic_output(args.reference) as tmp:
            torch.save(compact, tmp)
    if not args.quiet:
        sys.stdout.write(
            f"wrote {args.bundle_dir}: max |ort - torch| = "
            f"{spec.export_check['max_abs_diff']:.2e}\n"
        )
    return 0
