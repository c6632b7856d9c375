"""A four-fly clip from the shared two-fly recording: each frame blended with a rotated copy.

Clip frame ``k`` of a split ``[a, b)`` (validation: 2400-3000, training: 0-2400) is source
frame ``t = a + k`` blended with source frame ``a + b - 1 - t`` (the same split played
backwards) rotated by 180 degrees, by the per-pixel maximum: the flies are bright on a dark
background, so all four stay whole. Time runs backwards in the copy, so it never jumps
(a copy shifted by T frames would jump where it wraps) and it takes no frame from the other
split. A rotation keeps handedness: the copy's left legs stay left. Ground truth: the
source labels on the same two frames, the copy's keypoints rotated the same way
(``x -> W - 1 - x``, ``y -> H - 1 - y``, OpenCV's integer pixel centres); tracks
``track_0``/``track_1`` are the originals, ``track_2``/``track_3`` their rotated copies.

Frames are rendered from the source video on demand (the tracker sees the decoded source
pixels exactly); ``write`` also stores the clip as H.264 (CRF 12, for live sources) and
its labels as SLEAP ``.slp`` (for ``steptrack eval``) in a cache folder, never in the
repository:

    python benchmarks/groups_clip.py [--split val|train] [--cache .cache/groups] [--png N ...]
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from _common import FLY_SLP, FLY_VIDEO, ROOT, parser
from rigs_render import FPS, _encode_h264, source_frames
from stress_clips import load_keypoints

DEFAULT_CACHE = ROOT / ".cache" / "groups"
SPLITS = {"train": range(0, 2400), "val": range(2400, 3000)}
TRACKS = ("track_0", "track_1", "track_2", "track_3")
CHUNK = 60  # source frames held per pass (each pass seeks the copy's video once)
CRF = 12


def partner(split: range, t: int) -> int:
    """The source frame whose rotated copy is blended onto source frame ``t``."""
    return split.start + split.stop - 1 - t


def rotate_points(kp: np.ndarray, width: int, height: int) -> np.ndarray:
    """Points (..., 2) under a 180-degree rotation of a ``width`` x ``height`` image."""
    return np.array([width - 1, height - 1], dtype=np.float64) - kp


def blend(frame: np.ndarray, copy: np.ndarray) -> np.ndarray:
    """``frame`` with ``copy`` rotated by 180 degrees, the lighter pixel of the two."""
    return np.maximum(frame, cv2.rotate(copy, cv2.ROTATE_180))


def frames(split: range, video: Path = FLY_VIDEO) -> Iterator[np.ndarray]:
    """The clip's frames in order, rendered from ``video`` (``CHUNK`` frames at a time)."""
    for c0 in range(split.start, split.stop, CHUNK):
        part = range(c0, min(c0 + CHUNK, split.stop))
        back = range(partner(split, part.stop - 1), partner(split, part.start) + 1)
        copies = list(source_frames(video, back))[::-1]
        for img, cp in zip(source_frames(video, part), copies):
            yield blend(img, cp)


def keypoints(
    split: range, slp: Path = FLY_SLP, size: tuple[int, int] = (1024, 1024)
) -> np.ndarray:
    """(F, 4, K, 2) ground truth of the clip's frames, in :data:`TRACKS` order (NaN: missing)."""
    kp = load_keypoints(slp)
    t = np.arange(split.start, split.stop)
    back = np.array([partner(split, int(i)) for i in t])
    return np.concatenate([kp[t], rotate_points(kp[back], *size)], axis=1)


def boxes(kp: np.ndarray, pad_frac: float = 0.1, min_pad: float = 8.0) -> np.ndarray:
    """(F, N, 4) keypoint-extent boxes (xyxy) of (F, N, K, 2) keypoints (NaN where unlabelled)."""
    with np.errstate(invalid="ignore"):
        lo, hi = np.nanmin(kp, axis=2), np.nanmax(kp, axis=2)
    pad = np.maximum(pad_frac * (hi - lo), min_pad)
    return np.concatenate([lo - pad, hi + pad], axis=-1)


def overlap_frames(b: np.ndarray) -> dict[str, int]:
    """Frames on which boxes touch: an original with a copy, and the two originals."""
    x0, y0, x1, y1 = (b[..., i] for i in range(4))
    w = np.minimum(x1[:, :, None], x1[:, None]) - np.maximum(x0[:, :, None], x0[:, None])
    h = np.minimum(y1[:, :, None], y1[:, None]) - np.maximum(y0[:, :, None], y0[:, None])
    hit = (w > 0) & (h > 0)
    return {
        "original_with_copy": int(np.any(hit[:, :2, 2:], axis=(1, 2)).sum()),
        "originals": int(hit[:, 0, 1].sum()),
        "copies": int(hit[:, 2, 3].sum()),
    }


def write_labels(kp: np.ndarray, path: Path, video_name: str) -> None:
    """The clip's ground truth as a SLEAP file (the source's skeleton, four tracks)."""
    import sleap_io as sio

    src = sio.load_slp(str(FLY_SLP), open_videos=False)
    skel = src.skeletons[0]
    video = sio.Video(filename=video_name, open_backend=False)
    tracks = [sio.Track(name=n) for n in TRACKS]
    lfs = []
    for k, f in enumerate(kp):
        insts = [
            sio.Instance.from_numpy(f[i], skeleton=skel, track=tracks[i])
            for i in range(len(tracks))
            if np.isfinite(f[i]).any()
        ]
        lfs.append(sio.LabeledFrame(video=video, frame_idx=k, instances=insts))
    labels = sio.Labels(labeled_frames=lfs, videos=[video], skeletons=[skel], tracks=tracks)
    sio.save_slp(labels, str(path))


def recipe(split: range) -> dict:
    st = FLY_VIDEO.stat()
    return {
        "video": str(FLY_VIDEO),
        "size": st.st_size,
        "mtime_ns": st.st_mtime_ns,
        "split": [split.start, split.stop],
        "copy": "source frame a + b - 1 - t, rotated 180 degrees, per-pixel maximum",
        "crf": CRF,
    }


def write(split: range, cache: Path = DEFAULT_CACHE) -> Path:
    """Write ``clip.mp4``, ``labels.slp`` and ``recipe.json`` into ``cache/flies4_<a>-<b>``."""
    folder = cache / f"flies4_{split.start}-{split.stop}"
    rec = recipe(split)
    if (folder / "recipe.json").is_file() and json.loads(
        (folder / "recipe.json").read_text()
    ) == rec:
        return folder
    tmp = cache / f".{folder.name}.{os.getpid()}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    _encode_h264(frames(split), (1024, 1024), CRF, tmp / "clip.mp4")
    kp = keypoints(split)
    write_labels(kp, tmp / "labels.slp", "clip.mp4")
    rec["overlap_frames"] = overlap_frames(boxes(kp))
    (tmp / "recipe.json").write_text(json.dumps(rec, indent=2) + "\n")
    if folder.is_dir() and (folder / "recipe.json").is_file():
        shutil.rmtree(folder)  # a folder this script made, out of date
    try:
        tmp.rename(folder)
    except OSError:  # another run wrote the same clip meanwhile
        shutil.rmtree(tmp)
    return folder


def main() -> int:
    p = parser(__doc__, json_out=False)
    p.add_argument("--split", choices=sorted(SPLITS), default="val")
    p.add_argument("--cache", default=str(DEFAULT_CACHE))
    p.add_argument("--png", type=int, nargs="*", default=[], help="also write these clip frames")
    a = p.parse_args()
    split = SPLITS[a.split]
    folder = write(split, Path(a.cache))
    want = set(a.png)
    for k, img in enumerate(frames(split)):
        if k in want:
            cv2.imwrite(str(folder / f"frame_{k:04d}.png"), img)
        if k >= max(want, default=-1):
            break
    info = json.loads((folder / "recipe.json").read_text())
    print(
        f"{folder}: {len(split)} frames at {FPS:g} fps, overlapping boxes {info['overlap_frames']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
