"""``steptrack train CONFIG --out RUN``: train STEP on labelled data (needs steptrack[train]).

The arguments are parsed here, without torch; :func:`steptrack.export.train.train` does the
work and is imported only when the command runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import import_train_side


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``train`` arguments."""
    parser.add_argument("config", help="training config (TOML)")
    parser.add_argument(
        "--out", required=True, help="run directory (checkpoints, metrics.jsonl)"
    )
    parser.add_argument("--max-steps", type=int, default=None, help="override optim.max_steps")
    parser.add_argument(
        "--resume", action="store_true", help="continue from RUN_DIR/checkpoint.pt"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Train from the config into ``--out``; returns 0."""
    config = import_train_side("config")
    train = import_train_side("train")
    cfg = config.load_config(args.config)
    train.train(
        cfg,
        Path(args.out),
        max_steps=args.max_steps,
        resume=args.resume,
        seed=args.seed,
        device=args.device,
        quiet=args.quiet,
    )
    return 0
