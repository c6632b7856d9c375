"""Read a tidy tracks CSV (the format of :mod:`steptrack.io.tracks`) into arrays.

Missing values may be ``nan`` (as written), empty fields or ``NaN``; files of older versions
without the ``decode_failed`` / ``reacquired`` / ``contested`` / ``reused`` columns read with
those flags all false.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .tracks import BASE_COLUMNS, OPTIONAL_COLUMNS

_NAN_TOKENS = {"", "nan", "NaN", "NAN", "-nan"}
# columns `steptrack live` adds after the keypoints (steptrack.live.segments); skipped here
LIVE_COLUMNS = ("utc", "capture_s", "pts_s", "dropped", "gap", "pose_ms", "publish_ms", "trigger")
#: The last live columns, absent from the segments of older versions.
LIVE_OPTIONAL = ("trigger",)
_CHUNK_ROWS = 10_000  # rows parsed as text before they are packed into arrays


@dataclass
class Tracks:
    """A tracks CSV as arrays: F frames, T targets, K keypoints."""

    frames: np.ndarray  # (F,) int64
    target_ids: list[str]  # (T,)
    boxes: np.ndarray  # (F, T, 4) xyxy, NaN where missing
    box_score: np.ndarray  # (F, T)
    lost: np.ndarray  # (F, T) bool
    memory_update: np.ndarray  # (F, T) bool
    decode_failed: np.ndarray  # (F, T) bool
    reacquired: np.ndarray  # (F, T) bool: left the lost state by the wide search
    contested: np.ndarray  # (F, T) bool: a decoding refused for sliding onto a held animal
    reused: np.ndarray  # (F, T) bool: the outputs of its last computed frame (still)
    keypoints: np.ndarray  # (F, T, K, 3) x, y, score
    keypoint_names: tuple[str, ...]

    @property
    def targets(self) -> list[str]:
        """Alias of ``target_ids``."""
        return self.target_ids


def _live_tail(head: list[str]) -> int:
    """How many of the last columns are live columns (0: not a live segment)."""
    for n in (len(LIVE_COLUMNS), len(LIVE_COLUMNS) - len(LIVE_OPTIONAL)):
        if tuple(head[-n:]) == LIVE_COLUMNS[:n]:
            return n
    return 0


def _num(text: str) -> float:
    if text in _NAN_TOKENS:
        return math.nan
    return float(text)


def _no_duplicate_rows(p: Path, keys: np.ndarray, frames: list[int], tids: list[str]) -> None:
    """One row per (frame, target): a second one would silently replace the first."""
    order = np.argsort(keys, kind="stable")
    again = np.flatnonzero(keys[order][1:] == keys[order][:-1])
    if len(again):
        r = int(order[1:][again[0]])
        raise InputError(f"{p}: frame {frames[r]}, target {tids[r]!r} has more than one row")


def read_tracks(path: str | os.PathLike[str]) -> Tracks:
    """Read a tidy tracks CSV into arrays (frames sorted, targets in first-seen order).

    Raises:
        InputError: missing file or not a tracks CSV.
    """
    p = Path(path)
    try:
        return _read_tracks(p)
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a steptrack tracks CSV (not UTF-8 text)") from None
    except csv.Error as e:
        raise InputError(f"{p}: not a steptrack tracks CSV ({e})") from None


def _read_tracks(p: Path) -> Tracks:
    if p.is_dir():
        raise InputError(f"{p}: is a folder, not a tracks CSV")
    try:
        f = open(p, encoding="utf-8-sig", newline="")
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e.strerror})") from None
    with f:
        reader = csv.reader(f)
        try:
            head = next(reader)
        except StopIteration:
            raise InputError(f"{p}: empty file, not a tracks CSV") from None
        base = [c for c in BASE_COLUMNS if c in head or c not in OPTIONAL_COLUMNS]
        if head[: len(base)] != base:
            raise InputError(f"{p}: not a steptrack tracks CSV (columns {head[:4]}...)")
        tail = _live_tail(head)
        kp_cols = head[len(base) : len(head) - tail]
        if len(kp_cols) % 3:
            raise InputError(f"{p}: keypoint columns do not come in x, y, score triples")
        names: list[str] = []
        for i in range(0, len(kp_cols), 3):
            name = kp_cols[i][:-2]
            if kp_cols[i : i + 3] != [f"{name}_x", f"{name}_y", f"{name}_score"]:
                raise InputError(f"{p}: unexpected keypoint columns {kp_cols[i : i + 3]}")
            names.append(name)
        nb = len(base)
        k = len(names)
        frame_list: list[int] = []
        tid_list: list[str] = []
        chunks_v: list[np.ndarray] = []
        chunks_f: list[np.ndarray] = []
        buf_v: list[list[float]] = []
        buf_f: list[list[int]] = []
        for lineno, fields in enumerate(reader, start=2):
            if not fields:
                continue
            if len(fields) != len(head):
                raise InputError(f"{p}:{lineno}: expected {len(head)} fields, got {len(fields)}")
            try:
                frame_list.append(int(fields[0]))
                if frame_list[-1] < 0:
                    raise InputError(f"{p}:{lineno}: frame {frame_list[-1]} is negative")
                buf_v.append(
                    [_num(v) for v in fields[2:7]] + [_num(v) for v in fields[nb : nb + 3 * k]]
                )
                buf_f.append([int(v or 0) for v in fields[7:nb]])
            except ValueError as e:
                raise InputError(f"{p}:{lineno}: bad value ({e})") from None
            tid_list.append(fields[1])
            if len(buf_v) >= _CHUNK_ROWS:  # keep memory at numbers, not strings
                chunks_v.append(np.array(buf_v, dtype=np.float64))
                chunks_f.append(np.array(buf_f, dtype=np.int8))
                buf_v, buf_f = [], []
    chunks_v.append(np.array(buf_v, dtype=np.float64).reshape(-1, 5 + 3 * k))
    chunks_f.append(np.array(buf_f, dtype=np.int8).reshape(-1, nb - 7))
    values = np.concatenate(chunks_v)
    flags = np.concatenate(chunks_f)
    n_rows = len(frame_list)
    frames = np.array(sorted(set(frame_list)), dtype=np.int64)
    target_ids = list(dict.fromkeys(tid_list))
    fpos = {int(fr): i for i, fr in enumerate(frames)}
    tpos = {t: j for j, t in enumerate(target_ids)}
    nf, nt = len(frames), len(target_ids)
    boxes = np.full((nf, nt, 4), np.nan)
    box_score = np.full((nf, nt), np.nan)
    lost = np.zeros((nf, nt), dtype=bool)
    mem = np.zeros((nf, nt), dtype=bool)
    dfail = np.zeros((nf, nt), dtype=bool)
    reacq = np.zeros((nf, nt), dtype=bool)
    cont = np.zeros((nf, nt), dtype=bool)
    reuse = np.zeros((nf, nt), dtype=bool)
    kps = np.full((nf, nt, k, 3), np.nan)
    if n_rows:
        fi = np.array([fpos[fr] for fr in frame_list])
        ti = np.array([tpos[t] for t in tid_list])
        _no_duplicate_rows(p, fi * nt + ti, frame_list, tid_list)
        boxes[fi, ti] = values[:, 0:4]
        box_score[fi, ti] = values[:, 4]
        flag_cols = base[7:]
        lost[fi, ti] = flags[:, flag_cols.index("lost")] != 0
        mem[fi, ti] = flags[:, flag_cols.index("memory_update")] != 0
        optional = (
            ("decode_failed", dfail),
            ("reacquired", reacq),
            ("contested", cont),
            ("reused", reuse),
        )
        for name, arr in optional:
            if name in flag_cols:
                arr[fi, ti] = flags[:, flag_cols.index(name)] != 0
        kps[fi, ti] = values[:, 5:].reshape(n_rows, k, 3)
    return Tracks(
        frames=frames,
        target_ids=target_ids,
        boxes=boxes,
        box_score=box_score,
        lost=lost,
        memory_update=mem,
        decode_failed=dfail,
        reacquired=reacq,
        contested=cont,
        reused=reuse,
        keypoints=kps,
        keypoint_names=tuple(names),
    )
