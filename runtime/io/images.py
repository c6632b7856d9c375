"""Image files as frames: which suffixes count, natural order, listing and decoding a folder.

The one image reader of the package: :class:`steptrack.io.video.VideoReader` reads a folder
through it, and anything that numbers the images of a folder (labels, ground truth, the
frame record) uses :func:`list_images`, so frame ``i`` is the same file everywhere.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["IMAGE_SUFFIXES", "is_image", "list_images", "natural_key", "open_folder", "read_image"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def natural_key(name: str) -> list:
    """Sort key putting ``img2`` before ``img10`` (digit runs compare as numbers)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def is_image(path: str | os.PathLike) -> bool:
    """Whether ``path`` names an image file (by its suffix, one of ``IMAGE_SUFFIXES``)."""
    return Path(path).suffix.lower() in IMAGE_SUFFIXES


def list_images(folder: str | Path) -> list[Path]:
    """Image files in ``folder`` in natural order (img2 before img10)."""
    folder = Path(folder)
    files = [p for p in folder.iterdir() if p.is_file() and is_image(p)]
    return sorted(files, key=lambda p: natural_key(p.name))


def open_folder(folder: str | Path, start: int = 0) -> tuple[list[Path], np.ndarray]:
    """The images of a folder read as frames (:func:`list_images`) and image ``start`` decoded.

    Raises:
        InputError: the folder cannot be listed, has no images, has ``start`` or fewer, or
            image ``start`` does not decode.
    """
    try:
        files = list_images(folder)
    except OSError as e:
        raise InputError(f"{folder}: cannot list folder ({e.strerror})") from None
    if not files:
        raise InputError(f"{folder}: folder has no images ({', '.join(IMAGE_SUFFIXES)})")
    if start >= len(files):
        raise InputError(f"{folder}: start frame {start} is past the end ({len(files)} images)")
    try:
        return files, read_image(files[start])
    except InputError:
        raise InputError(f"{files[start]}: cannot decode image") from None


def read_image(path: str | os.PathLike) -> np.ndarray:
    """One image file as (H, W, 3) uint8 BGR (unicode-safe: no ``cv2.imread``).

    Raises:
        InputError: the file cannot be read or does not decode.
    """
    import cv2  # here: listing and suffix checks need no OpenCV (see io.video on its logs)

    try:
        buf = np.fromfile(str(path), dtype=np.uint8)
    except OSError as e:
        raise InputError(f"cannot read image {path}: {e}") from e
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        raise InputError(f"cannot decode image {path}")
    return img
