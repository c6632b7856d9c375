"""Which file each frame of a tracks CSV came from: ``<tracks>.frames.json`` beside it.

A tracks CSV numbers frames 0, 1, ... of whatever was tracked. For an image folder those
numbers mean nothing without the folder's listing, so ``steptrack track`` records it beside
the CSV of an image-folder run (written atomically just before the CSV is renamed)::

    {"video": "/abs/folder", "kind": "images",
     "files": ["img0000.png", "img0001.png", ...]}

(``files[i]`` is frame ``i``; for a video file ``kind`` is ``"video"`` and ``files`` is
empty). ``steptrack eval TRACKS LABELS`` matches labelled images to rows by these names,
and refuses when the tracked files and the labelled ones have nothing in common.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .. import jsonsafe
from ..errors import InputError
from ..files.atomic import write_text
from ..files.records import (
    frame_record_path as record_path,  # out.tracks.csv -> out.tracks.frames.json
)

__all__ = ["FrameRecord", "read_frame_record", "record_path", "write_frame_record"]


@dataclass(frozen=True)
class FrameRecord:
    """The tracked source of a tracks CSV and, for an image folder, each frame's file."""

    video: str
    kind: str  # "images" or "video"
    files: tuple[str, ...] = ()

    def frame_of(self) -> dict[str, int]:
        """File name -> frame number (image folders)."""
        return {name: i for i, name in enumerate(self.files)}


def write_frame_record(
    tracks_csv: str | os.PathLike, video: str | os.PathLike, files: Sequence[str | os.PathLike] = ()
) -> Path:
    """Record what a tracks CSV was made from (``files``: an image folder's listing)."""
    v = Path(video).resolve()
    names = [Path(f).name for f in files]
    d = {"video": str(v), "kind": "images" if v.is_dir() else "video", "files": names}
    return write_text(record_path(tracks_csv), json.dumps(d, indent=1) + "\n")


def read_frame_record(tracks_csv: str | os.PathLike) -> FrameRecord | None:
    """The record beside a tracks CSV, or None when there is none."""
    p = record_path(tracks_csv)
    if not p.is_file():
        return None
    try:
        d = jsonsafe.loads(p.read_text(encoding="utf-8"))
        return FrameRecord(
            str(d["video"]),
            str(d.get("kind", "video")),
            tuple(str(f) for f in d.get("files") or ()),
        )
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{p}: not a frame record ({e})") from None
