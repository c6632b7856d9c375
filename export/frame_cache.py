"""Frames for training by (source, frame index): videos decoded once into a memmap cache.

A video is decoded into a uint8 ``.npy`` memmap under the cache folder (one channel when
grayscale) and reopened from there by later runs and DataLoader workers; image files and
image folders are read with the runtime's reader in the order ``steptrack track`` uses.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np
from steptrack.errors import ConfigError, InputError
from steptrack.io.images import is_image, list_images, read_image

log = logging.getLogger(__name__)

__all__ = ["FrameStore"]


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
        if is_image(source):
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
        img = read_image(path)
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
