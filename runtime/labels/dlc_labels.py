"""DeepLabCut labels: CollectedData CSV/H5 files, project folders and their ``config.yaml``.

:func:`read_dlc` returns the :class:`~steptrack.labels.readers.PoseData` of a CollectedData
file, its folder, or a whole project (every ``labeled-data/*/CollectedData_*``).
:func:`read_dlc_project` reads what training needs from a project's ``config.yaml``
(bodyparts, skeleton, ``TrainingFraction``, ``pcutoff``, multi-animal settings) without a
YAML library: the file's top-level keys are plain scalars and lists.
"""

from __future__ import annotations

import csv
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, MissingDependencyError
from .pose import Instance, LabeledFrame, PoseData, check_file, edges_from_names

log = logging.getLogger(__name__)

__all__ = ["DlcProject", "find_dlc_config", "read_dlc", "read_dlc_project"]


def _parse_dlc_skeleton(config: Path) -> list[list[str]]:
    """The ``skeleton:`` list of a DeepLabCut config.yaml, parsed without a YAML library."""
    try:
        lines = config.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return []
    start = None
    for i, line in enumerate(lines):
        if re.match(r"^skeleton\s*:", line):
            start = i
            break
    if start is None:
        return []

    def clean(tok: str) -> str:
        return tok.strip().strip("'\"").strip()

    rest = lines[start].split(":", 1)[1].split("#", 1)[0].strip()
    if rest:
        # inline flow style: [] or [[a, b], [c, d]]
        return [
            [clean(t) for t in m.split(",")]
            for m in re.findall(r"\[([^\[\]]*)\]", rest)
            if m.strip()
        ]
    pairs: list[list[str]] = []
    for line in lines[start + 1 :]:
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if not line[0].isspace() and not line.startswith("-"):
            break  # next top-level key
        s = line.strip()
        m = re.match(r"^-\s*\[(.*)\]\s*$", s)
        if m:
            pairs.append([clean(t) for t in m.group(1).split(",")])
        elif s.startswith("- -") or s.startswith("-  -"):
            pairs.append([clean(s.lstrip("-").strip().lstrip("-"))])
        elif s.startswith("-") and pairs:
            pairs[-1].append(clean(s[1:]))
        else:
            break
    return pairs


def _dlc_project_root(csv_dir: Path) -> Path:
    for d in (csv_dir, *csv_dir.parents):
        if d.name == "labeled-data":
            return d.parent
    return csv_dir


def _dlc_csv_table(p: Path) -> tuple[list[tuple[str, str, str]], list[str], np.ndarray]:
    """Columns (individual, bodypart, coord), image paths and values of a DLC CSV."""
    with open(p, newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.reader(fh) if r]
    header: dict[str, list[str]] = {}
    n_head = 0
    for r in rows:
        key = r[0].strip()
        if key in ("scorer", "individuals", "bodyparts", "coords"):
            header[key] = r
            n_head += 1
            if key == "coords":
                break
        else:
            break
    if "coords" not in header or "bodyparts" not in header:
        raise InputError(f"{p} is not a DeepLabCut CollectedData CSV (no bodyparts/coords rows)")
    coords = header["coords"]
    n_idx = 1
    while n_idx < len(coords) and coords[n_idx].strip() == "":
        n_idx += 1
    ncol = len(coords) - n_idx
    bps = header["bodyparts"][n_idx:]
    inds = header["individuals"][n_idx:] if "individuals" in header else [""] * ncol
    if len(bps) != ncol or len(inds) != ncol:
        raise InputError(f"{p}: inconsistent DeepLabCut header rows")
    cols = [(inds[i].strip(), bps[i].strip(), coords[n_idx + i].strip()) for i in range(ncol)]
    images: list[str] = []
    vals = np.full((len(rows) - n_head, ncol), np.nan)
    for j, r in enumerate(rows[n_head:]):
        images.append("/".join(c.strip() for c in r[:n_idx] if c.strip()))
        cells = r[n_idx : n_idx + ncol]
        for i, c in enumerate(cells):
            c = c.strip()
            if c:
                try:
                    vals[j, i] = float(c)
                except ValueError as e:
                    raise InputError(f"{p}: bad number {c!r} on data row {j + 1}") from e
    return cols, images, vals


def _dlc_h5_table(p: Path) -> tuple[list[tuple[str, str, str]], list[str], np.ndarray]:
    """Columns (individual, bodypart, coord), image paths and values of a DLC H5 file."""
    try:
        import pandas as pd
    except ModuleNotFoundError as e:
        raise MissingDependencyError("pandas", "dlc", "reading DeepLabCut .h5 labels") from e
    try:
        with pd.HDFStore(str(p), mode="r") as store:
            keys = list(store.keys())
            if not keys:
                raise InputError(f"{p}: no table in the DeepLabCut H5 file")
            key = "/df_with_missing" if "/df_with_missing" in keys else keys[0]
            df = store[key]
    except ImportError as e:
        raise MissingDependencyError("tables", "dlc", "reading DeepLabCut .h5 labels") from e
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise InputError(f"cannot read DeepLabCut H5 file {p}: {e}") from e
    if not isinstance(df, pd.DataFrame) or df.columns.nlevels < 3:
        raise InputError(f"{p}: not a DeepLabCut table (expected scorer/bodyparts/coords columns)")
    level_names = list(df.columns.names)

    def level(name: str, fallback: int) -> list[str]:
        i = level_names.index(name) if name in level_names else fallback
        return [str(v) for v in df.columns.get_level_values(i)]

    nlev = df.columns.nlevels
    bps = level("bodyparts", nlev - 2)
    crd = level("coords", nlev - 1)
    inds = level("individuals", 1) if nlev >= 4 else [""] * len(bps)
    cols = list(zip(inds, bps, crd))
    images = []
    for ix in df.index:
        if isinstance(ix, tuple):
            images.append("/".join(str(v) for v in ix if str(v)))
        else:
            images.append(str(ix))
    vals = df.to_numpy(dtype=np.float64, na_value=np.nan)
    return cols, images, vals


def _dlc_assemble(
    cols: list[tuple[str, str, str]], images: list[str], vals: np.ndarray, p: Path
) -> tuple[tuple[str, ...], list[LabeledFrame]]:
    """Build keypoint names and frames from a flattened DLC table."""
    individuals: list[str] = []
    for ind, _, _ in cols:
        if ind not in individuals:
            individuals.append(ind)
    animals = [i for i in individuals if i != "single"]
    names: list[str] = []
    for ind, bp, _ in cols:  # multi-animal bodyparts (first individual's order), then unique
        if ind == (animals[0] if animals else "single") and bp not in names:
            names.append(bp)
    for _, bp, _ in cols:
        if bp not in names:
            names.append(bp)
    kidx = {n: i for i, n in enumerate(names)}
    iidx = {n: i for i, n in enumerate(individuals)}
    # (individual, keypoint, xy) column map
    xi = np.full((len(individuals), len(names), 2), -1, dtype=np.int64)
    for c, (ind, bp, crd) in enumerate(cols):
        if crd in ("x", "y"):
            xi[iidx[ind], kidx[bp], 0 if crd == "x" else 1] = c
    if np.any(xi.max(axis=(1, 2)) < 0):
        raise InputError(f"{p}: DeepLabCut table without x/y coordinates")
    root = _dlc_project_root(p.parent)
    padded = np.concatenate([vals, np.full((len(vals), 1), np.nan)], axis=1)
    kps_all = padded[:, xi]  # (F, I, K, 2); missing columns index -1 -> NaN
    frames = []
    for f, img in enumerate(images):
        rel = img.replace("\\", "/")
        cands = (root / rel, p.parent / rel, p.parent / Path(rel).name)
        cand = next((c for c in cands if c.exists()), cands[0])
        insts = []
        for i, ind in enumerate(individuals):
            kp = kps_all[f, i]
            if not np.any(np.isfinite(kp)):
                continue
            track = ind if ind else None
            insts.append(Instance(np.ascontiguousarray(kp), track, None))
        frames.append(LabeledFrame(str(cand.resolve()), 0, tuple(insts)))
    return tuple(names), frames


def _dlc_files(p: Path) -> list[Path]:
    """The CollectedData files a DeepLabCut path stands for (CSV preferred over H5)."""
    if p.is_file():
        return [p]

    def pick(folder: Path) -> Path | None:
        csvs = sorted(folder.glob("CollectedData_*.csv"))
        if csvs:
            return csvs[0]
        h5s = sorted(folder.glob("CollectedData_*.h5"))
        return h5s[0] if h5s else None

    own = pick(p)
    if own is not None:
        return [own]
    out = []
    ld = p / "labeled-data"
    if ld.is_dir():
        for sub in sorted(d for d in ld.iterdir() if d.is_dir()):
            f = pick(sub)
            if f is not None:
                out.append(f)
    if not out:
        raise InputError(f"no DeepLabCut CollectedData_*.csv/.h5 in {p}")
    return out


def read_dlc(path: str | os.PathLike) -> PoseData:
    """Read DeepLabCut labels: a CollectedData CSV/H5, its folder, or a project folder."""
    p = check_file(path)
    files = _dlc_files(p)
    names: tuple[str, ...] | None = None
    frames: list[LabeledFrame] = []
    for f in files:
        if f.suffix.lower() in (".h5", ".hdf5"):
            cols, images, vals = _dlc_h5_table(f)
        elif f.suffix.lower() == ".csv":
            try:
                cols, images, vals = _dlc_csv_table(f)
            except (OSError, UnicodeDecodeError, csv.Error) as e:
                raise InputError(f"cannot read DeepLabCut CSV {f}: {e}") from e
        else:
            raise InputError(f"unknown DeepLabCut label format: {f}")
        n, fr = _dlc_assemble(cols, images, vals, f)
        if names is not None and n != names:
            raise InputError(f"{f}: bodyparts {n} differ from those of {files[0]}")
        names = n
        frames.extend(fr)
    assert names is not None
    root = _dlc_project_root(files[0].parent)
    skeleton: tuple[tuple[int, int], ...] = ()
    for cfg in (root / "config.yaml", files[0].parent / "config.yaml"):
        if cfg.exists():
            skeleton = edges_from_names(_parse_dlc_skeleton(cfg), names, cfg)
            break
    log.info("read %d DeepLabCut frames from %s", len(frames), p)
    return PoseData(names, skeleton, frames, is_video=False)


# --------------------------------------------------------------------------- config.yaml


@dataclass(frozen=True)
class DlcProject:
    """What a DeepLabCut ``config.yaml`` says about training and display."""

    config: Path
    bodyparts: tuple[str, ...] = ()
    skeleton: tuple[tuple[str, str], ...] = ()
    training_fraction: float | None = None  # the first of TrainingFraction
    pcutoff: float | None = None
    multianimal: bool = False
    individuals: tuple[str, ...] = ()
    scorer: str = ""

    @property
    def root(self) -> Path:
        """The project folder."""
        return self.config.parent


def _scalar(text: str) -> Any:
    t = text.strip().strip("'\"")
    low = t.lower()
    if low in ("true", "yes"):
        return True
    if low in ("false", "no"):
        return False
    if low in ("", "null", "~"):
        return None
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        return t


def _top_level(lines: list[str]) -> dict[str, Any]:
    """Top-level ``key: value`` scalars and ``key:`` + ``- item`` lists of a YAML file."""
    out: dict[str, Any] = {}
    key = None
    for raw in lines:
        line = raw.split(" #", 1)[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if not line.strip():
            continue
        m = re.match(r"^([A-Za-z_][\w ]*?)\s*:(?:\s+(.*))?$", line)
        if m and not line[0].isspace():
            key, value = m.group(1), (m.group(2) or "").strip()
            if value.startswith("[") and value.endswith("]"):
                out[key] = [_scalar(v) for v in value[1:-1].split(",") if v.strip()]
            else:
                out[key] = _scalar(value) if value else None
            continue
        s = line.strip()
        if (
            key is not None
            and s.startswith("- ")
            and (out.get(key) is None or isinstance(out[key], list))
        ):
            if line.startswith("-") or line.startswith("  -") or line.startswith(" -"):
                if out.get(key) is None:
                    out[key] = []
                out[key].append(_scalar(s[2:]))
    return out


def read_dlc_project(config: str | os.PathLike) -> DlcProject:
    """Read a DeepLabCut ``config.yaml`` (bodyparts, skeleton, TrainingFraction, pcutoff)."""
    p = check_file(config)
    try:
        lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as e:
        raise InputError(f"cannot read {p}: {e}") from e
    top = _top_level(lines)
    multi = bool(top.get("multianimalproject"))
    bps = top.get("multianimalbodyparts") if multi else top.get("bodyparts")
    if not isinstance(bps, list):
        bps = top.get("bodyparts") if isinstance(top.get("bodyparts"), list) else []
    frac = top.get("TrainingFraction")
    if isinstance(frac, list):
        frac = frac[0] if frac else None
    if frac is not None and not (isinstance(frac, (int, float)) and 0 < float(frac) <= 1):
        log.warning("%s: ignoring TrainingFraction %r (not in (0, 1])", p, frac)
        frac = None
    pc = top.get("pcutoff")
    pc = float(pc) if isinstance(pc, (int, float)) and not isinstance(pc, bool) else None
    inds = top.get("individuals")
    skel = tuple((e[0], e[1]) for e in _parse_dlc_skeleton(p) if len(e) == 2)
    return DlcProject(
        config=p,
        bodyparts=tuple(str(b) for b in bps or ()),
        skeleton=skel,
        training_fraction=None if frac is None else float(frac),
        pcutoff=pc,
        multianimal=multi,
        individuals=tuple(str(i) for i in inds) if isinstance(inds, list) else (),
        scorer=str(top.get("scorer") or ""),
    )


def find_dlc_config(labels: str | os.PathLike) -> Path | None:
    """The ``config.yaml`` of the DeepLabCut project that ``labels`` belongs to, if any."""
    p = Path(labels).expanduser().resolve()
    start = p if p.is_dir() else p.parent
    for d in (start, *start.parents):
        if (d / "config.yaml").is_file() and (d == start or (d / "labeled-data").is_dir()):
            return d / "config.yaml"
        if d.name == "labeled-data":
            cfg = d.parent / "config.yaml"
            return cfg if cfg.is_file() else None
    return None
