"""The checks ``steptrack train`` runs on ``--out``, ``--resume`` and ``--init-from`` before
it writes anything (the output rule of :mod:`steptrack.files.outputs`).

- ``--out`` is a new or empty folder; an existing run folder (its config.toml says it was
  written by steptrack train) is continued only with ``--resume`` and started again only
  with ``--overwrite`` (then only the files a run writes are removed); anything else -- a
  file, a user's folder, a symlink, a device -- is refused.
- ``--resume`` continues the run as recorded: other labels, or a ``--config`` that changes
  any value besides how long to train (``max_steps``, ``time_budget_s``), are refused.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from steptrack.errors import ConfigError, OutputError
from steptrack.files.outputs import TRAIN_RUN, check_special, claim_output

from .config import TrainConfig, config_to_dict, load_config

#: What a train run writes in its folder (removed by --overwrite, and nothing else).
RUN_FILES = (
    "config.toml",
    "split.json",
    "config.json",
    "metrics.jsonl",
    "checkpoint.pt",
    "best.pt",
    "summary.json",
)
#: Values a resumed run may change: how long it trains, and the (unused) init source.
RESUME_MAY_CHANGE = {("optim", "max_steps"), ("optim", "time_budget_s"), ("optim", "init_from")}


def claim_run_folder(out: Path, resume: bool, overwrite: bool) -> str:
    """How this run may use ``out``: "new" (missing or empty), "resume" or "restart".

    Raises:
        OutputError: a file, link or device; a folder that is not a steptrack run; a run
            folder without ``--resume`` or ``--overwrite``.
    """
    check_special(out, "run folder")
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        return "new"
    if resume and out.is_dir() and TRAIN_RUN.proof(out):
        return "resume"
    try:
        claim_output(out, TRAIN_RUN, overwrite, "run folder")
    except OutputError as e:
        if "pass --overwrite" in str(e):
            raise OutputError(
                f"{out} is already a steptrack train run: pass --resume to "
                "continue it or --overwrite to start it again, or give a new "
                "--out"
            ) from None
        raise
    for name in RUN_FILES:  # a claimed run: its own files only
        p = out / name
        if p.is_file() and not p.is_symlink():
            p.unlink()
    return "restart"


def _flat(d: dict[str, Any], prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], Any]:
    out: dict[tuple[str, ...], Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, (*prefix, k)))
        else:
            out[(*prefix, k)] = v
    return out


def _same_labels(a: str | Path, b: str | Path) -> bool:
    """One labels source: the same path, or a DLC project folder and a file in it."""
    pa, pb = Path(os.path.realpath(a)), Path(os.path.realpath(b))
    return pa == pb or pa in pb.parents or pb in pa.parents


def check_resume(out: Path, labels: str, overrides: dict[str, Any]) -> TrainConfig:
    """The recorded config of run ``out`` with the allowed ``overrides``; refuses others.

    Raises:
        ConfigError: LABELS is not the run's labels, or ``overrides`` change a value other
            than max_steps / time_budget_s.
    """
    recorded = load_config(out / "config.toml")
    lab = Path(labels)
    if lab.suffix.lower() == ".toml":
        if os.path.realpath(lab) != os.path.realpath(out / "config.toml"):
            given = load_config(lab).data.labels
            if not _same_labels(given, recorded.data.labels):
                raise ConfigError(
                    f"--resume: {labels} trains on {given}, the run {out} on "
                    f"{recorded.data.labels}; give a new --out to train on them"
                )
    elif not _same_labels(lab, recorded.data.labels):
        raise ConfigError(
            f"--resume: the run {out} trains on {recorded.data.labels}, not "
            f"{labels}; give a new --out to train on other labels"
        )
    merged = load_config(out / "config.toml", overrides or None)
    old, new = _flat(config_to_dict(recorded)), _flat(config_to_dict(merged))
    for key in sorted(set(old) | set(new)):
        if key in RESUME_MAY_CHANGE or old.get(key) == new.get(key):
            continue
        name = ".".join(key)
        raise ConfigError(
            f"--resume: --config changes {name} ({old.get(key)!r} -> "
            f"{new.get(key)!r}) of the run {out}; a resumed run keeps its config "
            "(only max_steps and time_budget_s may change): give a new --out"
        )
    return merged
