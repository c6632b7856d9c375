"""``steptrack train LABELS --out RUN``: train STEP on labelled data (needs steptrack[train]).

LABELS is a DeepLabCut project folder (its ``config.yaml``) or CollectedData CSV/H5, a
SLEAP ``.slp``, a COCO keypoint JSON -- keypoints, mode, crop geometry and the train/test
split are then inferred (:mod:`steptrack.export.autoconfig`) -- or a TOML training config.
``--config`` overrides any value with a TOML file of the same layout. A TOML config with
``[[stage]]`` tables trains its stages in order (:func:`steptrack.export.train.train_stages`). The arguments are
parsed here, without torch; :func:`steptrack.export.train.train` does the work.
"""

from __future__ import annotations

import argparse
import logging
import shlex
from pathlib import Path

from ..errors import InputError
from .common import add_overwrite, import_train_side, log_level


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``train`` arguments."""
    parser.add_argument(
        "labels",
        metavar="LABELS",
        help="DeepLabCut project folder / CollectedData CSV or H5, SLEAP .slp, COCO JSON, "
        "or a training config (.toml)",
    )
    parser.add_argument(
        "--out", required=True, help="run folder (config.toml, split.json, checkpoints, metrics)"
    )
    parser.add_argument(
        "--config", metavar="OVERRIDES.toml", help="TOML whose values replace inferred ones"
    )
    parser.add_argument("--max-steps", type=int, default=None, help="override optim.max_steps")
    parser.add_argument(
        "--time-budget",
        metavar="DURATION",
        help="stop after this long (e.g. 45m, 1h30m) and keep the best checkpoint",
    )
    parser.add_argument(
        "--init-from",
        metavar="BUNDLE|CKPT",
        help="start from a bundle's weights (e.g. flies), a run folder or a checkpoint .pt",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue from RUN/checkpoint.pt (RUN/config.toml)"
    )
    add_overwrite(parser, "--out (a steptrack train run folder: its own files only)")
    parser.add_argument("--seed", type=int, default=0, help="training and split seed")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--quiet", action="store_true", help="no progress, probe or summary")


def command_line(args: argparse.Namespace) -> str:
    """The ``steptrack train`` command these arguments stand for (recorded in the bundle)."""
    words = ["steptrack", "train", args.labels, "--out", args.out]
    for opt, value in (
        ("--config", args.config),
        ("--max-steps", args.max_steps),
        ("--time-budget", args.time_budget),
        ("--init-from", args.init_from),
    ):
        if value is not None:
            words += [opt, str(value)]
    if args.seed:
        words += ["--seed", str(args.seed)]
    if args.device != "auto":
        words += ["--device", args.device]
    words += [
        flag
        for flag, on in (
            ("--resume", args.resume),
            ("--overwrite", args.overwrite),
            ("--quiet", args.quiet),
        )
        if on
    ]
    return " ".join(shlex.quote(str(w)) for w in words)


def run(args: argparse.Namespace) -> int:
    """Infer or load the config, write RUN/config.toml and split.json, train; returns 0."""
    config = import_train_side("config")
    train = import_train_side("train")
    progress = import_train_side("progress")
    log_level(args.quiet)
    if args.max_steps is not None and args.max_steps < 1:
        raise InputError(f"--max-steps must be >= 1, got {args.max_steps}")
    budget = None
    if args.time_budget is not None:
        try:
            budget = progress.parse_duration(args.time_budget)
        except ValueError as e:
            raise InputError(f"--time-budget: {e}") from None
        if not budget > 0:  # 0 would read as "no limit"
            raise InputError(f"--time-budget must be longer than 0, got {args.time_budget!r}")
    if args.resume and args.overwrite:
        raise InputError("--resume continues a run and --overwrite starts it again: give one")
    checks = import_train_side("run_checks")
    out = Path(args.out)
    over = config.read_toml(args.config) if args.config else {}
    if args.init_from:  # a garbage .pt is refused before the run folder is touched
        init_source = import_train_side("init_source")
        checkpoint = import_train_side("checkpoint")
        checkpoint.load_checkpoint(init_source.resolve_init_source(args.init_from))
    use = checks.claim_run_folder(out, args.resume, args.overwrite)
    opt = dict(over.get("optim", {}))
    if args.init_from:
        opt["init_from"] = args.init_from
    if budget is not None:
        opt["time_budget_s"] = budget
    if opt:
        over["optim"] = opt
    split, notes, data, stages = None, (), None, None
    labels = Path(args.labels)
    if use == "resume" and (out / "checkpoint.pt").is_file():
        cfg = checks.check_resume(out, args.labels, over)
        logging.getLogger(__name__).info("resuming with %s", out / "config.toml")
    elif labels.suffix.lower() == ".toml":
        stages = config.load_stages(labels, over or None)  # [[stage]] tables run in order
    else:
        autoconfig = import_train_side("autoconfig")
        inferred = autoconfig.infer_config(labels, over or None, seed=args.seed)
        cfg, split, notes = inferred.config, inferred.split, inferred.summary
        data = inferred.data
        for line in notes:
            logging.getLogger(__name__).info("%s", line)
    kw = {
        "max_steps": args.max_steps,
        "resume": args.resume,
        "seed": args.seed,
        "device": args.device,
        "quiet": args.quiet,
        "command": command_line(args),
    }
    if stages is not None:
        train.train_stages(stages, out, **kw)
    else:
        train.train(cfg, out, split=split, summary_notes=notes, data=data, **kw)
    return 0
