"""DeepLabCut output (``.csv`` without pandas, ``.h5`` via pandas).

The layout is DLC's ``analyze_videos`` output: columns are a MultiIndex
``(scorer, individuals, bodyparts, coords)`` with coords ``x, y, likelihood`` (multi-animal
projects), or ``(scorer, bodyparts, coords)`` (single-animal projects: one target); the
index is the frame number, and the ``.h5`` is written with
``df.to_hdf(path, key="df_with_missing", format="table", mode="w")``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingDependencyError
from ..files.atomic import atomic_output
from ..files.isolated import isolated

log = logging.getLogger(__name__)

COORDS = ("x", "y", "likelihood")
H5_KEY = "df_with_missing"
SUFFIXES = (".h5", ".csv")


def scorer_name(bundle_name: str) -> str:
    """The DLC scorer label for a bundle, e.g. ``steptrack_flies``."""
    return f"steptrack_{bundle_name}"


def check_dlc_path(path: str | Path) -> None:
    """Fail early on a suffix we cannot write or a missing optional dependency.

    Raises:
        InputError: suffix is not ``.h5`` / ``.csv``.
        MissingDependencyError: ``.h5`` requested without pandas + PyTables.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(f"{path}: DeepLabCut output must end in .h5 or .csv")
    if suffix == ".h5":
        _require_pandas()


def _require_pandas():
    try:
        import pandas as pd
    except ImportError:
        raise MissingDependencyError("pandas", "dlc", "DeepLabCut .h5 output") from None
    try:
        import tables  # noqa: F401
    except ImportError:
        raise MissingDependencyError("tables", "dlc", "DeepLabCut .h5 output") from None
    return pd


def _columns(
    scorer: str, target_ids: Sequence[str], keypoint_names: Sequence[str], single: bool = False
) -> list[tuple[str, ...]]:
    if single:
        return [(scorer, k, c) for k in keypoint_names for c in COORDS]
    return [(scorer, t, k, c) for t in target_ids for k in keypoint_names for c in COORDS]


def _levels(single: bool) -> tuple[str, ...]:
    return (
        ("scorer", "bodyparts", "coords")
        if single
        else ("scorer", "individuals", "bodyparts", "coords")
    )


def _values(keypoints: np.ndarray) -> np.ndarray:
    """(F, T, K, 3) -> (F, T*K*3) in column order."""
    kp = np.asarray(keypoints, dtype=np.float64)
    return kp.reshape(kp.shape[0], -1)


def write_dlc(
    path: str | Path,
    frames: np.ndarray,
    keypoints: np.ndarray,
    target_ids: Sequence[str],
    keypoint_names: Sequence[str],
    scorer: str,
    single_animal: bool | None = None,
    reserved: Collection[Path] = (),
) -> Path:
    """Write DLC predictions; the format follows the suffix (.h5 / .csv).

    Args:
        path: output file, ``.h5`` or ``.csv``.
        frames: (F,) frame indices (the index column).
        keypoints: (F, T, K, 3) x, y, likelihood; NaN where missing.
        target_ids: T individual names.
        keypoint_names: K body-part names.
        scorer: the scorer label (see :func:`scorer_name`).
        single_animal: DLC's single-animal layout (no ``individuals`` level); default:
            when there is one target.
        reserved: the run's inputs and other outputs (never used as the temp name).

    Returns:
        The written path. The file is written under a temporary name and renamed only
        when it is complete; an ``.h5`` is written (and read back) in a child process,
        since HDF5 can crash the process on a full disk.

    Raises:
        OutputError: the file could not be written completely.
    """
    p = Path(path)
    check_dlc_path(p)
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.shape[1:] != (len(target_ids), len(keypoint_names), 3):
        raise ValueError(f"keypoints shape {kp.shape} does not match targets/keypoints")
    single = len(target_ids) == 1 if single_animal is None else bool(single_animal)
    if single and len(target_ids) != 1:
        raise ValueError(f"the single-animal layout needs one target, got {len(target_ids)}")
    with atomic_output(p, reserved) as tmp:
        if p.suffix.lower() == ".h5":
            isolated(_write_and_check_h5, p, (tmp, np.asarray(frames), kp, list(target_ids),
                                              list(keypoint_names), scorer, single))  # fmt: skip
        else:
            _write_csv(tmp, frames, kp, target_ids, keypoint_names, scorer, single)
    log.debug("wrote DeepLabCut predictions to %s", p)
    return p


def _write_and_check_h5(tmp, frames, kp, target_ids, keypoint_names, scorer, single) -> None:
    """Write the ``.h5`` and read it back (run in the :func:`isolated` child)."""
    _write_h5(tmp, frames, kp, target_ids, keypoint_names, scorer, single)
    _check_h5(tmp, frames, kp.shape[0], kp[0].size if len(kp) else 0)


def _write_h5(tmp, frames, kp, target_ids, keypoint_names, scorer, single=False) -> None:
    pd = _require_pandas()
    cols = pd.MultiIndex.from_tuples(
        _columns(scorer, target_ids, keypoint_names, single), names=list(_levels(single))
    )
    df = pd.DataFrame(_values(kp), columns=cols, index=np.asarray(frames, dtype=np.int64))
    df.to_hdf(tmp, key=H5_KEY, format="table", mode="w")


def _check_h5(tmp, frames, n_rows: int, n_cols: int) -> None:
    """Read the written table back: every row and column there (a full disk may cut it)."""
    pd = _require_pandas()
    df = pd.read_hdf(tmp, key=H5_KEY)
    if df.shape != (n_rows, n_cols) or df.index.tolist() != [int(f) for f in frames]:
        raise OSError(
            f"the written file reads back as {df.shape[0]} x {df.shape[1]}, not {n_rows} x {n_cols}"
        )


def _fmt(v: float, fmt: str) -> str:
    return "" if not math.isfinite(v) else fmt % v


def _csv_field(text: str) -> str:
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


def _write_csv(tmp, frames, kp, target_ids, keypoint_names, scorer, single=False) -> None:
    cols = _columns(scorer, target_ids, keypoint_names, single)
    fmts = ["%.3f", "%.3f", "%.4f"] * (len(cols) // 3)
    vals = _values(kp)
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        for level, name in enumerate(_levels(single)):
            f.write(",".join([name] + [_csv_field(c[level]) for c in cols]) + "\n")
        for fr, row in zip(frames, vals):
            f.write(",".join([str(int(fr))] + [_fmt(v, fm) for v, fm in zip(row, fmts)]) + "\n")
