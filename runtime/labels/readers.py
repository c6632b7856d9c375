"""Pose label readers: SLEAP ``.slp``, DeepLabCut CSV/H5 and COCO-style keypoint JSON.

Every reader returns a :class:`PoseData`: keypoint names, skeleton edges (0-based index
pairs) and labelled frames whose ``source`` is an absolute path (a video, with
``frame_index`` the video frame, or an image). Missing keypoints are NaN. Frames of a
video stored as image files (PoseTrack) have the image path as ``source`` and the frame
number as ``frame_index``; the frames of one such video share a folder.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np

from .. import jsonsafe
from ..errors import InputError, MissingDependencyError
from .pose import Instance, LabeledFrame, PoseData, check_file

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


# --------------------------------------------------------------------------- SLEAP


def read_slp(path: str | os.PathLike) -> PoseData:
    """Read a SLEAP ``.slp`` file (user instances, else predicted ones) with ``sleap_io``."""
    p = check_file(path)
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


def read_dlc(path: str | os.PathLike) -> PoseData:
    """Read DeepLabCut labels: a CollectedData CSV/H5, its folder, or a project folder.

    The reader lives in :mod:`steptrack.labels.dlc_labels` (with the ``config.yaml`` reader).
    """
    from .dlc_labels import read_dlc as _read_dlc

    return _read_dlc(path)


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
    p = check_file(json_path)
    try:
        with open(p, encoding="utf-8") as fh:
            d = jsonsafe.loads(fh.read())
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
    cat = cats[used[0]] if used and used[0] in cats else kp_cats[0]
    if not cat.get("keypoints"):
        cat = kp_cats[0]
    names = tuple(str(n) for n in cat["keypoints"])
    k = len(names)
    edges, bad = [], []
    for edge in cat.get("skeleton") or []:
        a, b = int(edge[0]) - 1, int(edge[1]) - 1
        if 0 <= a < k and 0 <= b < k:
            edges.append((a, b))
        else:
            bad.append(list(edge))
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
    p = check_file(path)
    suf = p.suffix.lower()
    if p.is_dir() or suf in (".csv", ".h5", ".hdf5"):
        return read_dlc(p)
    if suf == ".slp":
        return read_slp(p)
    if suf == ".json":
        return read_coco(p)
    raise InputError(f"unknown label format: {p} (expected .slp, .csv, .h5, .json or a folder)")
