"""Training samples for STEP: two memory crops and one test crop with their label maps.

Pure NumPy + OpenCV. Frames come from a :class:`FrameStore` (videos decoded once into a
uint8 ``.npy`` memmap cache, images kept in an LRU dict). :class:`SequenceSampler` draws
either natural samples (video frames of one track) or synthetic ones (one image moved by a
smooth random affine trajectory), with pytracking-style centre/scale jitter of the crops.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..encoding import box_ltrb_map, gaussian_map, keypoint_offset_map
from ..errors import ConfigError, InputError
from ..geometry import box_from_keypoints, search_crop, xyxy_center_size, xyxy_to_xywh
from ..io.labels import Instance, LabeledFrame, PoseData
from ..io.video import list_images

log = logging.getLogger(__name__)

__all__ = [
    "IMAGE_SUFFIXES",
    "FrameStore",
    "SamplerConfig",
    "SequenceSampler",
    "instance_box",
    "synthetic_trajectory",
    "write_synthetic_sequences",
]

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"})


def _is_image(path: str) -> bool:
    return Path(path).suffix.lower() in IMAGE_SUFFIXES


def _read_image(path: str) -> np.ndarray:
    """Read an image as (H, W, 3) uint8 BGR (unicode-safe)."""
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise InputError(f"cannot read image {path}: {e}") from e
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        raise InputError(f"cannot decode image {path}")
    return img


# --------------------------------------------------------------------------- frames


def _with_ext(stem: Path, ext: str) -> Path:
    """``stem`` + ``ext``. Not ``with_suffix``: a stem such as ``20190128_113421.120s-<key>-0-300``
    has a dot, and ``with_suffix`` would cut the key and frame range off (every range of a
    video would then share one cache file)."""
    return stem.with_name(stem.name + ext)


class FrameStore:
    """Frames (H, W, 3) uint8 BGR by (source, frame_index), with a memmap cache for videos.

    Args:
        cache_dir: where decoded videos are cached (default ``~/.cache/steptrack/frames``).
        frame_range: ``(start, stop)`` (or ``stop``) to decode only those video frames.
        max_images: how many decoded images (image files) to keep in memory.
    """

    def __init__(
        self,
        cache_dir: str | os.PathLike | None = None,
        frame_range: tuple[int, int] | int | None = None,
        max_images: int = 512,
    ) -> None:
        self.cache_dir = Path(cache_dir or "~/.cache/steptrack/frames").expanduser()
        if isinstance(frame_range, (int, np.integer)):
            frame_range = (0, int(frame_range))
        if frame_range is not None:
            start, stop = int(frame_range[0]), int(frame_range[1])
            if start < 0 or stop <= start:
                raise ConfigError(f"bad frame_range {frame_range}: need 0 <= start < stop")
            frame_range = (start, stop)
        self.frame_range = frame_range
        self.max_images = int(max_images)
        self._videos: dict[str, tuple[np.ndarray, int]] = {}
        self._images: OrderedDict[str, np.ndarray] = OrderedDict()
        self._folders: dict[str, list[str]] = {}
        self._means: OrderedDict[tuple[str, int], tuple[float, float, float]] = OrderedDict()

    def __getstate__(self) -> dict:
        """Pickle without the caches (memmaps reopen lazily, e.g. in DataLoader workers)."""
        state = self.__dict__.copy()
        state["_videos"], state["_images"], state["_folders"] = {}, OrderedDict(), {}
        state["_means"] = OrderedDict()
        return state

    # -- public
    def prepare(self, sources: Iterable[str]) -> None:
        """Decode (or open the caches of) these video sources now, e.g. before forking."""
        for src in dict.fromkeys(str(s) for s in sources):
            if not os.path.isdir(src) and not _is_image(src):
                self._video(src)

    def get(self, source: str, frame_index: int = 0) -> np.ndarray:
        """The frame as (H, W, 3) uint8 BGR (a read-only view for cached videos)."""
        raw = self.get_raw(source, frame_index)
        return cv2.cvtColor(raw, cv2.COLOR_GRAY2BGR) if raw.ndim == 2 else raw

    __call__ = get

    def get_raw(self, source: str, frame_index: int = 0) -> np.ndarray:
        """The frame as stored: (H, W) for grayscale videos, else (H, W, 3)."""
        source = str(source)
        if os.path.isdir(source):
            files = self._folders.get(source)
            if files is None:  # the order steptrack track reads a folder in (natural)
                files = [str(p) for p in list_images(source)]
                self._folders[source] = files
            if not 0 <= frame_index < len(files):
                raise InputError(f"frame {frame_index} not in image folder {source}")
            return self._image(files[frame_index])
        if _is_image(source):
            return self._image(source)
        arr, start = self._video(source)
        i = int(frame_index) - start
        if not 0 <= i < len(arr):
            raise InputError(
                f"frame {frame_index} of {source} is outside the decoded range "
                f"[{start}, {start + len(arr)})"
            )
        return arr[i]

    def mean_color(self, source: str, frame_index: int = 0) -> tuple[float, float, float]:
        """Mean BGR colour of a frame (the border colour of crops)."""
        key = (str(source), int(frame_index))
        hit = self._means.get(key)
        if hit is not None:
            return hit
        raw = self.get_raw(source, frame_index)
        m = cv2.mean(np.ascontiguousarray(raw))
        out = (m[0],) * 3 if raw.ndim == 2 else (m[0], m[1], m[2])
        self._means[key] = out
        if len(self._means) > 65536:
            self._means.popitem(last=False)
        return out

    # -- images
    def _image(self, path: str) -> np.ndarray:
        img = self._images.get(path)
        if img is not None:
            self._images.move_to_end(path)
            return img
        if not os.path.exists(path):
            raise InputError(f"image not found: {path}")
        img = _read_image(path)
        self._images[path] = img
        while len(self._images) > self.max_images:
            self._images.popitem(last=False)
        return img

    # -- videos
    def _cache_stem(self, path: Path, start: int, stop: int | None) -> Path:
        st = path.stat()
        key = hashlib.sha1(f"{path}|{st.st_size}|{st.st_mtime_ns}".encode()).hexdigest()[:16]
        rng = f"{start}-{'all' if stop is None else stop}"
        return self.cache_dir / f"{path.stem}-{key}-{rng}"

    def _video(self, source: str) -> tuple[np.ndarray, int]:
        hit = self._videos.get(source)
        if hit is not None:
            return hit
        path = Path(source).resolve()
        if not path.exists():
            raise InputError(f"video not found: {path}")
        start, stop = self.frame_range if self.frame_range is not None else (0, None)
        stems = [self._cache_stem(path, 0, None)]  # a full cache serves any range
        if self.frame_range is not None:
            stems.append(self._cache_stem(path, start, stop))
        for stem in stems:
            arr = self._open_cache(stem)
            if arr is not None:
                s0 = 0 if stem == stems[0] else start
                self._videos[source] = (arr, s0)
                return arr, s0
        arr = self._decode(path, stems[-1], start, stop)
        self._videos[source] = (arr, start)
        return arr, start

    @staticmethod
    def _open_cache(stem: Path) -> np.ndarray | None:
        meta = _with_ext(stem, ".json")
        data = _with_ext(stem, ".npy")
        if not (meta.exists() and data.exists()):
            return None
        try:
            n = int(json.loads(meta.read_text())["frames"])
            arr = np.load(data, mmap_mode="r")
        except (OSError, ValueError, KeyError) as e:
            log.warning("ignoring broken frame cache %s: %s", data, e)
            return None
        return arr[:n]

    def _decode(self, path: Path, stem: Path, start: int, stop: int | None) -> np.ndarray:
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise InputError(f"cannot open video {path}")
        try:
            total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            end = stop if stop is not None else total
            if total > 0:
                end = min(end, total) if stop is not None else total
            if end is None or end <= start:
                raise InputError(f"video {path} has no frames in [{start}, {stop})")
            for _ in range(start):
                if not cap.grab():
                    raise InputError(f"video {path} has fewer than {start} frames")
            ok, first = cap.read()
            if not ok or first is None:
                raise InputError(f"cannot decode frame {start} of {path}")
            gray = first.ndim == 2 or (
                np.array_equal(first[..., 0], first[..., 1])
                and np.array_equal(first[..., 1], first[..., 2])
            )
            shape = first.shape[:2] if gray else first.shape
            self.cache_dir.mkdir(parents=True, exist_ok=True)
            tmp = stem.with_name(stem.name + f".tmp{os.getpid()}.npy")
            arr = np.lib.format.open_memmap(
                tmp, mode="w+", dtype=np.uint8, shape=(end - start, *shape)
            )
            log.info("decoding %s frames [%d, %d) into %s", path.name, start, end, stem)
            n = 0
            frame = first
            while True:
                if frame.shape[:2] != tuple(shape[:2]):
                    raise InputError(f"{path}: frame {start + n} changes size")
                arr[n] = frame[..., 0] if gray and frame.ndim == 3 else frame
                n += 1
                if n >= end - start:
                    break
                ok, frame = cap.read()
                if not ok or frame is None:
                    log.warning("%s: only %d frames decoded (expected %d)", path, n, end - start)
                    break
        finally:
            cap.release()
        arr.flush()
        del arr
        os.replace(tmp, _with_ext(stem, ".npy"))
        meta_tmp = stem.with_name(stem.name + f".tmp{os.getpid()}.json")
        meta_tmp.write_text(
            json.dumps({"source": str(path), "start": start, "frames": n, "gray": bool(gray)})
        )
        os.replace(meta_tmp, _with_ext(stem, ".json"))
        out = self._open_cache(stem)
        assert out is not None
        return out


# --------------------------------------------------------------------------- config


@dataclass
class SamplerConfig:
    """Crop, label-map, jitter and synthetic-motion settings of the sampler."""

    crop_size: int = 224
    stride: int = 16
    search_area_factor: float = 2.0
    sigma_cells: float = 0.7
    gmsp_upsample: int = 2
    kp_stride: int = 0  # grid of the keypoint maps/offsets; 0: the feature stride
    flip_prob: float = 0.0  # mirror whole samples left-right, swapping paired keypoints
    rotate_deg: float = 0.0  # natural samples: rotate all three views by U(-r, r) degrees
    spike_frac: float = 0.0  # >0: drop one-frame label excursions > frac x box diagonal
    mem_center_jitter: float = 0.4
    mem_scale_jitter: float = 0.1
    test_center_jitter: float = 0.8
    test_scale_jitter: float = 0.25
    max_gap: int = 200
    recent_gap: int = 8
    pad_frac: float = 0.1
    min_pad_px: float = 8.0
    min_visible: int = 3
    synthetic_frames: int = 15
    synth_max_rotation_deg: float = 20.0
    synth_scale_range: tuple[float, float] = (0.8, 1.25)
    synth_max_translation: float = 0.5

    @property
    def feature_size(self) -> int:
        """H = W of the feature grid."""
        return self.crop_size // self.stride

    @property
    def kp_grid_stride(self) -> int:
        return self.kp_stride or self.stride

    @property
    def kp_size(self) -> int:
        """Side of the keypoint score/offset target maps."""
        return self.crop_size // self.kp_grid_stride

    @property
    def gmsp_size(self) -> int:
        """G, the side of the upsampled keypoint maps."""
        return self.feature_size * self.gmsp_upsample


def _mirror_name(name: str) -> str | None:
    m = re.match(r"^(.*?)(L|R)(\d*)$", name)
    if m and m.group(1) and not m.group(1)[-1].isupper():
        return m.group(1) + {"L": "R", "R": "L"}[m.group(2)] + m.group(3)
    for word, other in (("left", "right"), ("right", "left")):
        i = name.lower().find(word)
        if i >= 0:
            orig = name[i:i + len(word)]
            rep_ = other.capitalize() if orig[0].isupper() else other
            if orig.isupper():
                rep_ = other.upper()
            return name[:i] + rep_ + name[i + len(word):]
    return None


def infer_flip_pairs(names: Sequence[str]) -> tuple[tuple[int, int], ...]:
    """Left/right keypoint pairs from names (wingL/wingR, left_ear/right_ear, LeftPaw/RightPaw)."""
    index = {n: i for i, n in enumerate(names)}
    pairs = set()
    for i, n in enumerate(names):
        j = index.get(_mirror_name(n) or "")
        if j is not None and j != i:
            pairs.add((min(i, j), max(i, j)))
    return tuple(sorted(pairs))


def flip_permutation(k: int, pairs: Sequence[tuple[int, int]]) -> np.ndarray:
    """Index array that swaps each pair (applied to a mirrored sample's keypoint axis)."""
    perm = np.arange(k)
    for a, b in pairs:
        perm[a], perm[b] = b, a
    return perm


def label_spikes(kps: np.ndarray, diag: np.ndarray, frac: float) -> np.ndarray:
    """(T, K) bool: one-frame excursions of a track's keypoints (T, K, 2), frames in order.

    A point is a spike when it is more than ``frac`` x the box diagonal from both its
    neighbours while the neighbours agree with each other within half that: the label jumps
    away and straight back, which real legs do not do at video rates.
    """
    out = np.zeros(kps.shape[:2], dtype=bool)
    if len(kps) < 3:
        return out
    thr = frac * diag[1:-1, None]
    d_prev = np.linalg.norm(kps[1:-1] - kps[:-2], axis=-1)
    d_next = np.linalg.norm(kps[1:-1] - kps[2:], axis=-1)
    d_nb = np.linalg.norm(kps[2:] - kps[:-2], axis=-1)
    with np.errstate(invalid="ignore"):
        out[1:-1] = (d_prev > thr) & (d_next > thr) & (d_nb < 0.5 * thr)
    return out


def instance_box(inst: Instance, cfg: SamplerConfig) -> np.ndarray:
    """Target box (xyxy) of an instance: its own box, else the padded keypoint box."""
    if inst.box_xyxy is not None and np.all(np.isfinite(inst.box_xyxy)):
        return np.asarray(inst.box_xyxy, dtype=np.float64)
    return box_from_keypoints(inst.keypoints, cfg.pad_frac, cfg.min_pad_px)


# --------------------------------------------------------------------------- maths


def _affine_points(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 2x3 / 3x3 affine to (..., 2) points (NaN stays NaN)."""
    return pts @ m[:2, :2].T + m[:2, 2]


def _kp_gaussians(kps: np.ndarray, size: int, stride: int, sigma: float) -> np.ndarray:
    """(K, size, size) float32: per keypoint, max over objects (N, K, 2) of unit Gaussians."""
    k = np.asarray(kps, dtype=np.float64).reshape(-1, kps.shape[-2], 2)
    cells = (k - stride // 2) / stride  # (N, K, 2)
    g = np.arange(size, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        e = np.exp(-((g - cells[..., None]) ** 2) / (2.0 * sigma**2))  # (N, K, 2, size)
    e = np.where(np.isfinite(e), e, 0.0)
    out = (e[:, :, 1, :, None] * e[:, :, 0, None, :]).max(axis=0)
    return out.astype(np.float32)


def _translate(t: np.ndarray) -> np.ndarray:
    m = np.eye(3)
    m[:2, 2] = t
    return m


def synthetic_trajectory(
    rng: np.random.Generator,
    n_frames: int,
    center: np.ndarray,
    box_size: np.ndarray,
    cfg: SamplerConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth random similarity motion about ``center``: (T, 3, 3) affines, angles, scales.

    Rotation, log-scale and translation (a fraction of ``box_size``) move from one random
    endpoint to another along a smoothstep curve.
    """
    r = np.deg2rad(cfg.synth_max_rotation_deg)
    a = rng.uniform(-r, r, size=2)
    lo, hi = np.log(cfg.synth_scale_range[0]), np.log(cfg.synth_scale_range[1])
    ls = rng.uniform(lo, hi, size=2)
    tr = rng.uniform(-1.0, 1.0, size=(2, 2)) * cfg.synth_max_translation * np.asarray(box_size)
    u = np.linspace(0.0, 1.0, n_frames) if n_frames > 1 else np.zeros(1)
    u = u * u * (3.0 - 2.0 * u)
    ang = a[0] + (a[1] - a[0]) * u
    sc = np.exp(ls[0] + (ls[1] - ls[0]) * u)
    tt = tr[0] + (tr[1] - tr[0]) * u[:, None]
    c = np.asarray(center, dtype=np.float64)
    mats = np.zeros((n_frames, 3, 3))
    cos, sin = np.cos(ang) * sc, np.sin(ang) * sc
    mats[:, 0, 0], mats[:, 0, 1], mats[:, 1, 0], mats[:, 1, 1] = cos, -sin, sin, cos
    mats[:, 2, 2] = 1.0
    mats = _translate(c)[None] @ mats @ _translate(-c)[None]
    mats[:, :2, 2] += tt
    return mats, ang, sc


def _warp_box(box: np.ndarray, m: np.ndarray, angle: float, scale: float) -> np.ndarray:
    """The xyxy box of the ellipse inscribed in ``box`` moved by the similarity ``m``."""
    c, s = xyxy_center_size(box)
    c2 = _affine_points(m, c)
    a, b = s[0] / 2.0 * scale, s[1] / 2.0 * scale
    ca, sa = abs(np.cos(angle)), abs(np.sin(angle))
    hw = np.sqrt((a * ca) ** 2 + (b * sa) ** 2)
    hh = np.sqrt((a * sa) ** 2 + (b * ca) ** 2)
    return np.array([c2[0] - hw, c2[1] - hh, c2[0] + hw, c2[1] + hh])


# --------------------------------------------------------------------------- sampler


@dataclass
class _Frame:
    source: str
    frame_index: int
    kps: np.ndarray  # (N, K, 2)
    boxes: np.ndarray  # (N, 4)
    tracks: tuple[str | None, ...]
    has_box: tuple[bool, ...]


class SequenceSampler:
    """Draws STEP training samples (2 memory crops + 1 test crop) from labelled data.

    Args:
        data: the labels. frames: where the images come from. cfg: sampler settings.
        frame_filter: keep only frames for which this returns True (e.g. a train split).
        mode: 'natural' (video tracks), 'synthetic' (affine motion of one image) or 'auto'.
    """

    def __init__(
        self,
        data: PoseData,
        frames: FrameStore,
        cfg: SamplerConfig | None = None,
        frame_filter: Callable[[LabeledFrame], bool] | None = None,
        mode: str = "auto",
    ) -> None:
        self.data = data
        self.store = frames
        self.cfg = cfg or SamplerConfig()
        if mode == "auto":
            mode = "natural" if data.is_video and data.tracks else "synthetic"
        if mode not in ("natural", "synthetic"):
            raise ConfigError(f"unknown sampler mode {mode!r}")
        if mode == "natural" and not data.tracks:
            raise ConfigError("natural sampling needs tracked video labels")
        self.mode = mode
        k = data.num_keypoints
        self.flip_pairs = infer_flip_pairs(data.keypoint_names)
        self._flip_perm = flip_permutation(k, self.flip_pairs)
        self.spike_count = 0
        self._frames: list[_Frame] = []
        ent_f, ent_i = [], []
        for lf in data.frames:
            if frame_filter is not None and not frame_filter(lf):
                continue
            kps = (
                np.stack([np.asarray(i.keypoints, np.float64) for i in lf.instances])
                if lf.instances
                else np.zeros((0, k, 2))
            )
            boxes = (
                np.stack([instance_box(i, self.cfg) for i in lf.instances])
                if lf.instances
                else np.zeros((0, 4))
            )
            fi = len(self._frames)
            tracks = tuple(i.track for i in lf.instances)
            has_box = tuple(
                i.box_xyxy is not None and bool(np.all(np.isfinite(i.box_xyxy)))
                for i in lf.instances
            )
            self._frames.append(_Frame(lf.source, lf.frame_index, kps, boxes, tracks, has_box))
            nvis = np.all(np.isfinite(kps), axis=-1).sum(axis=-1)
            for ii, inst in enumerate(lf.instances):
                ok = nvis[ii] >= self.cfg.min_visible and np.all(np.isfinite(boxes[ii]))
                if ok and (mode == "synthetic" or inst.track is not None):
                    ent_f.append(fi)
                    ent_i.append(ii)
        if not ent_f:
            raise InputError(
                f"no instance with >= {self.cfg.min_visible} visible keypoints to sample from"
            )
        self._ent_f = np.asarray(ent_f)
        self._ent_i = np.asarray(ent_i)
        if mode == "natural":
            self._build_tracks()
            if self.cfg.spike_frac > 0:
                self._mask_spikes()
        log.info("%s sampler over %d targets in %d frames", mode, len(ent_f), len(self._frames))

    def __len__(self) -> int:
        """Number of (frame, instance) targets a test frame is drawn from."""
        return len(self._ent_f)

    def _build_tracks(self) -> None:
        """Group targets by (video, track), sorted by frame number."""
        groups: dict[tuple[str, str], list[tuple[int, int]]] = {}
        for e, (fi, ii) in enumerate(zip(self._ent_f, self._ent_i)):
            fr = self._frames[fi]
            # a video stored as image files: its frames share a folder
            seq = os.path.dirname(fr.source) if _is_image(fr.source) else fr.source
            groups.setdefault((seq, str(fr.tracks[ii])), []).append((fr.frame_index, e))
        self._group_frames: list[np.ndarray] = []
        self._group_ents: list[np.ndarray] = []
        self._ent_group = np.zeros(len(self._ent_f), dtype=np.int64)
        self._ent_pos = np.zeros(len(self._ent_f), dtype=np.int64)
        for g, members in enumerate(groups.values()):
            members.sort()
            self._group_frames.append(np.array([m[0] for m in members], dtype=np.int64))
            ents = np.array([m[1] for m in members], dtype=np.int64)
            self._group_ents.append(ents)
            self._ent_group[ents] = g
            self._ent_pos[ents] = np.arange(len(ents))

    def _mask_spikes(self) -> None:
        """Mark one-frame label excursions invisible (NaN) so no loss is taken on them."""
        for ents in self._group_ents:
            fis = self._ent_f[ents]
            iis = self._ent_i[ents]
            kps = np.stack([self._frames[f].kps[i] for f, i in zip(fis, iis)])
            box = np.stack([self._frames[f].boxes[i] for f, i in zip(fis, iis)])
            diag = np.hypot(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1])
            spikes = label_spikes(kps, diag, self.cfg.spike_frac)
            for t in np.nonzero(spikes.any(axis=1))[0]:
                fr = self._frames[int(fis[t])]
                fr.kps = fr.kps.copy()
                fr.kps[int(iis[t]), spikes[t]] = np.nan
            self.spike_count += int(spikes.sum())

    def _augment(self, views: list, rng: np.random.Generator) -> list:
        """Mirror (swapping paired keypoints) and/or rotate all views of a sample alike."""
        cfg = self.cfg
        flip = cfg.flip_prob > 0 and rng.random() < cfg.flip_prob
        rot = cfg.rotate_deg if self.mode == "natural" else 0.0
        ang = float(rng.uniform(-rot, rot)) if rot > 0 else 0.0
        if not flip and ang == 0.0:
            return views
        c, _ = xyxy_center_size(views[2][3])
        m = np.eye(3)
        if ang:
            r = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), ang, 1.0)
            m = np.vstack([r, [0.0, 0.0, 1.0]])
        if flip:
            m = np.array([[-1.0, 0.0, 2.0 * c[0]], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ m
        out = []
        for f, ii, m_img, box, kps in views:
            kps2 = _affine_points(m, kps)
            if flip:
                kps2 = kps2[:, self._flip_perm]
            if f.has_box[ii]:
                box2 = _warp_box(box, m, np.deg2rad(ang), 1.0)
            else:
                box2 = box_from_keypoints(kps2[ii], cfg.pad_frac, cfg.min_pad_px)
            out.append((f, ii, m @ m_img, box2, kps2))
        return out

    # -- jitter and rendering
    def _jittered_crop(self, box: np.ndarray, cj: float, sj: float, rng: np.random.Generator):
        c, s = xyxy_center_size(box)
        js = s * np.exp(rng.standard_normal(2) * sj)
        off = (rng.random(2) - 0.5) * cj * np.sqrt(max(js[0] * js[1], 1e-12))
        return search_crop(c + off, js, self.cfg.search_area_factor, self.cfg.crop_size)

    def _render(
        self,
        raw: np.ndarray,
        border: tuple[float, float, float],
        m_img: np.ndarray,
        box: np.ndarray,
        cj: float,
        sj: float,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Crop ``raw`` moved by ``m_img`` around jittered ``box`` (moved-image coordinates).

        Returns the crop (S, S, 3), the crop-space box and the moved-image -> crop affine.
        """
        crop = self._jittered_crop(box, cj, sj, rng)
        m = np.vstack([crop.matrix, [0.0, 0.0, 1.0]]) @ m_img
        s = self.cfg.crop_size
        img = cv2.warpAffine(
            raw,
            m[:2],
            (s, s),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=border,
        )
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        return img, crop.box_to_crop(box), crop.matrix

    def _box_maps(self, box_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.cfg
        h = c.feature_size
        bom = box_ltrb_map(box_c, h, c.stride, c.crop_size)
        center = (box_c[:2] + box_c[2:]) / 2.0
        bgm = gaussian_map(center[None], h, c.stride, c.sigma_cells)
        return bom, bgm

    def _gmsp(self, kps_c: np.ndarray) -> np.ndarray:
        c = self.cfg
        if len(kps_c) == 0:
            return np.zeros((self.data.num_keypoints, c.gmsp_size, c.gmsp_size), np.float32)
        return _kp_gaussians(
            kps_c, c.gmsp_size, c.stride // c.gmsp_upsample, c.sigma_cells * c.gmsp_upsample
        )

    # -- choosing frames
    def _pick_near(self, g: int, p: int, gap: int, rng: np.random.Generator) -> int:
        """A position in group ``g`` within ``gap`` frames of position ``p``, not ``p`` itself."""
        fr = self._group_frames[g]
        t = fr[p]
        lo = int(np.searchsorted(fr, t - gap, side="left"))
        hi = int(np.searchsorted(fr, t + gap, side="right"))
        n = hi - lo - 1
        if n <= 0:
            return p
        r = lo + int(rng.integers(n))
        return r + 1 if r >= p else r

    def _natural_views(self, rng: np.random.Generator):
        e = int(rng.integers(len(self._ent_f)))
        g, p = int(self._ent_group[e]), int(self._ent_pos[e])
        p0 = self._pick_near(g, p, self.cfg.max_gap, rng)
        p1 = self._pick_near(g, p, self.cfg.recent_gap, rng)
        if p1 == p:  # nothing recent: the nearest other frame within max_gap
            fr = self._group_frames[g]
            nb = [q for q in (p - 1, p + 1) if 0 <= q < len(fr)]
            nb = [q for q in nb if abs(fr[q] - fr[p]) <= self.cfg.max_gap]
            if nb:
                p1 = min(nb, key=lambda q: abs(fr[q] - fr[p]))
        ents = self._group_ents[g]
        views = []
        for q in (p0, p1, p):
            ee = int(ents[q])
            f = self._frames[int(self._ent_f[ee])]
            views.append((f, int(self._ent_i[ee]), np.eye(3), f.boxes[int(self._ent_i[ee])], f.kps))
        return views

    def _synthetic_views(self, rng: np.random.Generator):
        e = int(rng.integers(len(self._ent_f)))
        f = self._frames[int(self._ent_f[e])]
        ii = int(self._ent_i[e])
        box0 = f.boxes[ii]
        c, s = xyxy_center_size(box0)
        t = max(self.cfg.synthetic_frames, 3)
        mats, ang, sc = synthetic_trajectory(rng, t, c, s, self.cfg)
        idx = np.sort(rng.choice(t, size=3, replace=False))
        if rng.random() < 0.5:
            idx = idx[::-1]
        has_box = f.has_box[ii]
        views = []
        for j in idx:
            m = mats[j]
            kps = _affine_points(m, f.kps)
            if has_box:
                box = _warp_box(box0, m, ang[j], sc[j])
            else:
                box = box_from_keypoints(kps[ii], self.cfg.pad_frac, self.cfg.min_pad_px)
            views.append((f, ii, m, box, kps))
        return views

    # -- public
    def sample(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """One sample: memory crops/boxes/maps and the test crop with its targets."""
        cfg = self.cfg
        views = self._natural_views(rng) if self.mode == "natural" else self._synthetic_views(rng)
        views = self._augment(views, rng)
        out_mem = {"crops": [], "box": [], "bom": [], "bgm": [], "kgmsp": []}
        for v, (f, ii, m_img, box, kps) in enumerate(views):
            raw = self.store.get_raw(f.source, f.frame_index)
            border = self.store.mean_color(f.source, f.frame_index)
            is_test = v == 2
            cj = cfg.test_center_jitter if is_test else cfg.mem_center_jitter
            sj = cfg.test_scale_jitter if is_test else cfg.mem_scale_jitter
            # box and kps are in moved-image coordinates; the image is moved by m_img
            img, box_c, crop_m = self._render(raw, border, m_img, box, cj, sj, rng)
            kps_c = _affine_points(crop_m, kps)
            bom, bgm = self._box_maps(box_c)
            gmsp = self._gmsp(kps_c)
            if not is_test:
                out_mem["crops"].append(img)
                out_mem["box"].append(box_c)
                out_mem["bom"].append(bom)
                out_mem["bgm"].append(bgm)
                out_mem["kgmsp"].append(gmsp)
                continue
            tk = kps_c[ii]
            s = cfg.crop_size
            vis = np.all(np.isfinite(tk), axis=1) & np.all((tk >= 0) & (tk < s), axis=1)
            tk = np.where(vis[:, None], tk, np.nan)
            ks = cfg.kp_grid_stride
            test = {
                "test_crop": img,
                "test_box": box_c.astype(np.float32),
                "test_bom": bom,
                "test_bgm": bgm,
                "test_kgm": _kp_gaussians(tk[None], cfg.kp_size, ks,
                                          cfg.sigma_cells * cfg.stride / ks),
                "test_kom": keypoint_offset_map(tk, cfg.kp_size, ks, s),
                "test_kps": tk.astype(np.float32),
                "test_vis": vis,
                "test_kgmsp": gmsp,
            }
        out = {
            "mem_crops": np.stack(out_mem["crops"]),
            "mem_box": np.stack(out_mem["box"]).astype(np.float32),
            "mem_bom": np.stack(out_mem["bom"]),
            "mem_bgm": np.stack(out_mem["bgm"]),
            "mem_kgmsp": np.stack(out_mem["kgmsp"]),
        }
        out.update(test)
        return out

    def sample_batch(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """``n`` samples stacked along a new axis 0."""
        samples = [self.sample(rng) for _ in range(n)]
        return {k: np.stack([s[k] for s in samples]) for k in samples[0]}


# --------------------------------------------------------------------------- sequences


def _dlc_csv(path: Path, names: Sequence[str], images: list[str], kps: np.ndarray, ids: list[str]):
    """Write a DeepLabCut CollectedData CSV: kps (T, N, K, 2); one individual per N."""
    multi = kps.shape[1] > 1
    ncol = kps.shape[1] * len(names) * 2
    rows = [["scorer"] + ["synthetic"] * ncol]
    if multi:
        rows.append(["individuals"] + [i for i in ids for _ in range(2 * len(names))])
    rows.append(["bodyparts"] + [n for _ in ids for n in names for _ in range(2)])
    rows.append(["coords"] + ["x", "y"] * (ncol // 2))
    for img, k in zip(images, kps):
        flat = k.reshape(-1)
        rows.append([img] + ["" if not np.isfinite(v) else repr(float(v)) for v in flat])
    path.write_text("\n".join(",".join(r) for r in rows) + "\n", encoding="utf-8")


def write_synthetic_sequences(
    data: PoseData,
    frames: FrameStore,
    out_dir: str | os.PathLike,
    n_frames: int = 15,
    seed: int = 0,
    cfg: SamplerConfig | None = None,
) -> list[Path]:
    """Render each labelled image as a smooth synthetic sequence with DeepLabCut labels.

    Writes ``out_dir/seqNNN/img0000.png ...``, ``CollectedData_synthetic.csv`` and
    ``box.json`` (first-frame xywh box of the first instance); returns the sequence folders.
    """
    cfg = cfg or SamplerConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for i, lf in enumerate(data.frames):
        insts = [
            inst
            for inst in lf.instances
            if int(np.all(np.isfinite(inst.keypoints), axis=1).sum()) >= cfg.min_visible
        ]
        if not insts:
            log.info(
                "skipping %s: no instance with %d visible keypoints", lf.source, cfg.min_visible
            )
            continue
        raw = frames.get(lf.source, lf.frame_index)
        hgt, wid = raw.shape[:2]
        border = frames.mean_color(lf.source, lf.frame_index)
        kps = np.stack([np.asarray(inst.keypoints, np.float64) for inst in insts])  # (N, K, 2)
        boxes = np.stack([box_from_keypoints(k, cfg.pad_frac, cfg.min_pad_px) for k in kps])
        union = np.concatenate([boxes[:, :2].min(axis=0), boxes[:, 2:].max(axis=0)])
        c, s = xyxy_center_size(union)
        rng = np.random.default_rng([int(seed), i])
        mats, _, _ = synthetic_trajectory(rng, n_frames, c, s, cfg)
        seq = out / f"seq{len(written):03d}"
        seq.mkdir(parents=True, exist_ok=True)
        names, all_k = [], []
        for t, m in enumerate(mats):
            img = cv2.warpAffine(
                raw,
                m[:2],
                (wid, hgt),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=border,
            )
            name = f"img{t:04d}.png"
            if not cv2.imwrite(str(seq / name), img):
                raise InputError(f"cannot write {seq / name}")
            k = _affine_points(m, kps)
            inside = (
                (k[..., 0] >= 0)
                & (k[..., 0] <= wid - 1)
                & (k[..., 1] >= 0)
                & (k[..., 1] <= hgt - 1)
            )
            all_k.append(np.where(inside[..., None], k, np.nan))
            names.append(name)
        ids = [inst.track or f"animal{j}" for j, inst in enumerate(insts)]
        if len(set(ids)) != len(ids):
            ids = [f"animal{j}" for j in range(len(insts))]
        _dlc_csv(
            seq / "CollectedData_synthetic.csv", data.keypoint_names, names, np.stack(all_k), ids
        )
        b0 = box_from_keypoints(all_k[0][0], cfg.pad_frac, cfg.min_pad_px)
        meta = {"box": [float(v) for v in xyxy_to_xywh(b0)], "source": lf.source}
        (seq / "box.json").write_text(json.dumps(meta), encoding="utf-8")
        written.append(seq)
    log.info("wrote %d synthetic sequences to %s", len(written), out)
    return written
