"""The record files steptrack keeps beside its outputs, named in one place.

A record is what a later run (``--resume``, ``--overwrite``, ``eval``) reads to know what
an output is and what it was made from; docs/reliability.md tables what each one proves.
This module only names them (suffixes, file names, path functions) and imports nothing of
steptrack, so every module that writes or reads one, low or high in the house, takes the
name from here: the ``.partial`` of an output and its run record ``<out>.partial.json``,
a finished tracks CSV's ``<out>.run.json``, an image folder's frame record
``<out stem>.frames.json``, a batch's ``DIR/.batch/<name>.json`` and ``<name>.attempts``,
a live folder's ``live.json`` and ``state.npz``.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "BATCH_DIR", "DONE_RECORD_SUFFIX", "FRAME_RECORD_SUFFIX", "LIVE_RECORD", "LIVE_STATE",
    "PARTIAL_SUFFIX", "RUN_RECORD_SUFFIX", "batch_attempts_path", "batch_record_path",
    "done_record_path", "frame_record_path", "live_record_path", "live_state_path",
    "partial_path", "run_record_path",
]  # fmt: skip

PARTIAL_SUFFIX = ".partial"  # an output while its run is in progress
RUN_RECORD_SUFFIX = PARTIAL_SUFFIX + ".json"  # the run record beside the .partial
DONE_RECORD_SUFFIX = ".run.json"  # the run record a finished tracks CSV keeps
FRAME_RECORD_SUFFIX = ".frames.json"  # replaces the CSV's suffix: out.tracks.frames.json
BATCH_DIR = ".batch"  # a batch's per-video records, inside its output folder
LIVE_RECORD = "live.json"  # a live folder's run record
LIVE_STATE = "state.npz"  # a live folder's tracker snapshot


def partial_path(path: str | os.PathLike[str]) -> Path:
    """Where a run in progress writes ``path``: ``<path>.partial``."""
    p = Path(path)
    return p.with_name(p.name + PARTIAL_SUFFIX)


def run_record_path(tracks: str | os.PathLike[str]) -> Path:
    """The run record of a tracks output in progress: ``<out>.partial.json``."""
    p = Path(tracks)
    return p.with_name(p.name + RUN_RECORD_SUFFIX)


def done_record_path(tracks: str | os.PathLike[str]) -> Path:
    """The run record a finished tracks CSV keeps beside it: ``<out>.run.json``."""
    p = Path(tracks)
    return p.with_name(p.name + DONE_RECORD_SUFFIX)


def frame_record_path(tracks: str | os.PathLike[str]) -> Path:
    """Which file each frame came from: ``out.tracks.csv`` -> ``out.tracks.frames.json``."""
    p = Path(tracks)
    return p.with_name(p.stem + FRAME_RECORD_SUFFIX)


def batch_record_path(out_dir: str | os.PathLike[str], name: str) -> Path:
    """A batch video's record of its finished run: ``DIR/.batch/<name>.json``."""
    return Path(out_dir) / BATCH_DIR / f"{name}.json"


def batch_attempts_path(out_dir: str | os.PathLike[str], name: str) -> Path:
    """A batch video's attempts log: ``DIR/.batch/<name>.attempts``."""
    return Path(out_dir) / BATCH_DIR / f"{name}.attempts"


def live_record_path(folder: str | os.PathLike[str]) -> Path:
    """A live folder's run record: ``DIR/live.json``."""
    return Path(folder) / LIVE_RECORD


def live_state_path(folder: str | os.PathLike[str]) -> Path:
    """A live folder's tracker snapshot: ``DIR/state.npz``."""
    return Path(folder) / LIVE_STATE
