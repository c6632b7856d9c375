"""Pose label readers: SLEAP ``.slp``, DeepLabCut CSV/H5 and COCO-style keypoint JSON.

Every reader returns a :class:`PoseData`: keypoint names, skeleton edges (0-based index
pairs) and labelled frames whose ``source`` is an absolute path (a video, with
``frame_index`` the video frame, or an image). Missing keypoints are NaN. Frames of a
video stored as image files (PoseTrack) have the image path as ``source`` and the frame
number as ``frame_index``; the frames of one such video share a folder.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingDependencyError

log = logging.getLogger(__name__)

__all__ = [
    "Instance",
    "LabeledFrame",
    "PoseData",
    "read_slp",
    "read_dlc",
    "read_coco",
    "read_labels",
]


@dataclass(frozen=True)
class Instance:
    """One annotated animal: (K, 2) keypoints (NaN = missing), optional track and box."""

    keypoints: np.ndarray
    track: str | None = None
    box_xyxy: np.ndarray | None = None

    @property
    def n_visible(self) -> int:
        """Number of keypoints with finite coordinates."""
        return int(np.all(np.isfinite(self.keypoints), axis=1).sum())


@dataclass(frozen=True)
class LabeledFrame:
    """The instances annotated on one frame of ``source`` (absolute path)."""

    source: str
    frame_index: int
    instances: tuple[Instance, ...]


@dataclass
class PoseData:
    """A labelled data set: keypoint names, skeleton edges and frames."""

    keypoint_names: tuple[str, ...]
    skeleton: tuple[tuple[int, int], ...]
    frames: list[LabeledFrame]
    is_video: bool

    @property
    def num_keypoints(self) -> int:
        """K, the number of keypoints per instance."""
        return len(self.keypoint_names)

    @property
    def tracks(self) -> tuple[str, ...]:
        """Distinct track names, in order of first appearance."""
        seen: dict[str, None] = {}
        for f in self.frames:
            for inst in f.instances:
                if inst.track is not None:
                    seen.setdefault(inst.track, None)
        return tuple(seen)


# --------------------------------------------------------------------------- helpers


def _check_file(path: str | os.PathLike) -> Path:
    p = Path(path).expanduser()
    if not p.exists():
        raise InputError(f"label file not found: {p}")
    return p.resolve()


def _edges_from_names(
    pairs: Sequence[Sequence[str]], names: Sequence[str], where: Path
) -> tuple[tuple[int, int], ...]:
    """Map named skeleton edges to index pairs, skipping unknown names."""
    index = {n: i for i, n in enumerate(names)}
    out = []
    for pair in pairs:
        if len(pair) != 2 or pair[0] not in index or pair[1] not in index:
            log.warning("%s: skipping skeleton edge %s (unknown bodypart)", where, list(pair))
            continue
        out.append((index[pair[0]], index[pair[1]]))
    return tuple(out)


# --------------------------------------------------------------------------- SLEAP


def read_slp(path: str | os.PathLike) -> PoseData:
    """Read a SLEAP ``.slp`` file (user instances, else predicted ones) with ``sleap_io``."""
    p = _check_file(path)
    try:
        import sleap_io as sio
    except ModuleNotFoundError as e:
        raise MissingDependencyError("sleap-io", "sleap", "reading SLEAP .slp labels") from e
    try:
        labels = sio.load_slp(str(p), open_videos=False)
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise InputError(f"cannot read SLEAP file {p}: {e}") from e
    if not labels.skeletons:
        raise InputError(f"SLEAP file {p} has no skeleton")
    skel = labels.skeletons[0]
    names = tuple(skel.node_names)
    edges = tuple((int(a), int(b)) for a, b in skel.edge_inds)

    def video_path(video) -> str:
        fn = video.filename
        if isinstance(fn, (list, tuple)):  # image-sequence video: keep the folder
            fn = os.path.dirname(fn[0]) if fn else ""
        fn = str(fn).replace("\\", "/")
        cand = Path(fn)
        if cand.is_absolute() and cand.exists():
            return str(cand)
        for c in (p.parent / fn, p.parent / cand.name):
            if c.exists():
                return str(c.resolve())
        log.warning("%s: video %s not found next to the labels", p, fn)
        return str((p.parent / cand.name).resolve())

    paths: dict[int, str] = {}
    frames: list[LabeledFrame] = []
    k = len(names)
    for lf in labels.labeled_frames:
        vid = id(lf.video)
        if vid not in paths:
            paths[vid] = video_path(lf.video)
        users = list(lf.user_instances)
        replaced = {id(u.from_predicted) for u in users if u.from_predicted is not None}
        chosen = users + [q for q in lf.predicted_instances if id(q) not in replaced]
        insts = []
        for inst in chosen:
            kp = np.asarray(inst.numpy(), dtype=np.float64)[:, :2]
            if kp.shape != (k, 2):
                raise InputError(
                    f"SLEAP file {p}: instance with {kp.shape[0]} points, expected {k}"
                )
            track = inst.track.name if inst.track is not None else None
            insts.append(Instance(kp.copy(), track, None))
        frames.append(LabeledFrame(paths[vid], int(lf.frame_idx), tuple(insts)))
    frames.sort(key=lambda f: (f.source, f.frame_index))
    log.info("read %d frames from %s", len(frames), p)
    return PoseData(names, edges, frames, is_video=True)


# --------------------------------------------------------------------------- DeepLabCut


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
    p = _check_file(path)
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
            skeleton = _edges_from_names(_parse_dlc_skeleton(cfg), names, cfg)
            break
    log.info("read %d DeepLabCut frames from %s", len(frames), p)
    return PoseData(names, skeleton, frames, is_video=False)


# --------------------------------------------------------------------------- COCO


def _coco_image_root(json_path: Path, image_root: Path | None, file_name: str) -> Path:
    """The folder that ``file_name`` (relative) resolves against."""
    bases = [image_root] if image_root is not None else []
    jd = json_path.parent
    bases += [jd, jd.parent, jd.parent.parent]
    for b in list(bases):
        bases += [b / "images", b / "imgs", b / "image"]
    for b in bases:
        if (b / file_name).exists():
            return b
    return image_root if image_root is not None else jd


def read_coco(
    json_path: str | os.PathLike, image_root: str | os.PathLike | None = None
) -> PoseData:
    """Read COCO-style keypoint labels (COCO, AP-10K, CrowdPose, PoseTrack, ...)."""
    p = _check_file(json_path)
    try:
        with open(p, encoding="utf-8") as fh:
            d = json.load(fh)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"cannot read JSON {p}: {e}") from e
    if not isinstance(d, dict) or not isinstance(d.get("images"), list):
        raise InputError(f"{p} is not a COCO keypoints file (no 'images' list)")
    anns = d.get("annotations") or []
    cats = {c.get("id"): c for c in d.get("categories") or [] if isinstance(c, dict)}
    kp_cats = [c for c in cats.values() if c.get("keypoints")]
    if not kp_cats:
        raise InputError(f"{p} is not a COCO keypoints file (no category with keypoints)")
    used = [a.get("category_id") for a in anns if isinstance(a, dict) and a.get("keypoints")]
    cat = cats.get(used[0]) if used and used[0] in cats else kp_cats[0]
    if not cat.get("keypoints"):
        cat = kp_cats[0]
    names = tuple(str(n) for n in cat["keypoints"])
    k = len(names)
    edges, bad = [], []
    for e in cat.get("skeleton") or []:
        a, b = int(e[0]) - 1, int(e[1]) - 1
        if 0 <= a < k and 0 <= b < k:
            edges.append((a, b))
        else:
            bad.append(list(e))
    if bad:
        log.warning("%s: skipping skeleton edges %s (out of range for %d keypoints)", p, bad, k)

    images = [im for im in d["images"] if isinstance(im, dict) and "id" in im]
    if not images:
        raise InputError(f"{p}: no images")
    is_video = any(("frame_id" in im) or ("vid_id" in im) for im in images)
    iroot = Path(image_root).expanduser().resolve() if image_root is not None else None
    base = _coco_image_root(p, iroot, str(images[0].get("file_name", "")))

    by_image: dict[object, list[Instance]] = {im["id"]: [] for im in images}
    for a in anns:
        if not isinstance(a, dict) or a.get("iscrowd"):
            continue
        if a.get("image_id") not in by_image:
            continue
        kp = a.get("keypoints") or [0.0] * (3 * k)
        try:
            arr = np.asarray(kp, dtype=np.float64).reshape(-1, 3)
        except ValueError as e:
            raise InputError(f"{p}: annotation {a.get('id')} has malformed keypoints") from e
        if arr.shape[0] != k:
            raise InputError(
                f"{p}: annotation {a.get('id')} has {arr.shape[0]} keypoints, expected {k}"
            )
        xy = arr[:, :2].copy()
        xy[arr[:, 2] <= 0] = np.nan
        box = None
        bb = a.get("bbox")
        if bb is not None and len(bb) == 4:
            x, y, w, h = (float(v) for v in bb)
            if w > 0 and h > 0:
                box = np.array([x, y, x + w, y + h])
        track = str(a["track_id"]) if a.get("track_id") is not None else None
        by_image[a["image_id"]].append(Instance(xy, track, box))

    # frame numbers of video frames: numeric file stem, else order within the video
    order: dict[object, int] = {}
    if is_video:
        groups: dict[str, list[dict]] = {}
        for im in images:
            key = str(im.get("vid_id", os.path.dirname(str(im.get("file_name", "")))))
            groups.setdefault(key, []).append(im)
        for ims in groups.values():
            ims.sort(key=lambda im: (im.get("frame_id", im["id"]), str(im.get("file_name", ""))))
            for rank, im in enumerate(ims):
                stem = Path(str(im.get("file_name", ""))).stem
                order[im["id"]] = int(stem) if stem.isdigit() else rank
    frames = []
    missing = 0
    for im in images:
        fn = str(im.get("file_name", "")).replace("\\", "/")
        src = (base / fn).resolve()
        if not src.exists():
            missing += 1
        frames.append(LabeledFrame(str(src), order.get(im["id"], 0), tuple(by_image[im["id"]])))
    if missing:
        log.warning("%s: %d of %d images not found under %s", p, missing, len(images), base)
    if is_video:
        frames.sort(key=lambda f: (os.path.dirname(f.source), f.frame_index))
    log.info("read %d COCO images from %s", len(frames), p)
    return PoseData(names, tuple(edges), frames, is_video=is_video)


# --------------------------------------------------------------------------- dispatch


def read_labels(path: str | os.PathLike) -> PoseData:
    """Read labels of any supported format, chosen by suffix (or folder contents)."""
    p = _check_file(path)
    suf = p.suffix.lower()
    if p.is_dir() or suf in (".csv", ".h5", ".hdf5"):
        return read_dlc(p)
    if suf == ".slp":
        return read_slp(p)
    if suf == ".json":
        return read_coco(p)
    raise InputError(f"unknown label format: {p} (expected .slp, .csv, .h5, .json or a folder)")
