"""The run record of ``steptrack track``: ``<out>.partial.json``, beside the ``.partial``.

It is what ``--resume`` checks: the video's identity (path, size, modification time, frame
count; for an image folder a hash of its listing), the model (name and a hash of its
manifest and graphs), the boxes and every option that changes a row. A resumed run whose
record differs is refused with the difference in words.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..io import jsonsafe
from ..io.outputs import done_record_path, read_done_record
from ..io.tracks import partial_path

RECORD_VERSION = 2  # 2: records --static-camera


def record_path(tracks: Path) -> Path:
    """The run record of a tracks output: ``<out>.partial.json``."""
    part = partial_path(tracks)
    return part.with_name(part.name + ".json")


# record key -> how a refusal names it
RECORD_OPTIONS = {
    "precision": "--precision",
    "start": "--start-frame",
    "init": "--init",
    "pcutoff": "--pcutoff",
    "tau": "--tau",
    "min_update_interval": "--min-update-interval",
    "threads": "--threads",
    "reinit": "--reinit",
    "static_camera": "--static-camera",
}


def _sha256(chunks: Iterator[bytes]) -> str:
    h = hashlib.sha256()
    for c in chunks:
        h.update(c)
    return h.hexdigest()[:32]


def _file_chunks(paths: Sequence[Path]) -> Iterator[bytes]:
    for p in paths:
        yield str(p.name).encode() + b"\0"
        try:
            with open(p, "rb") as f:
                while chunk := f.read(1 << 20):
                    yield chunk
        except OSError:
            yield b"<missing>"


def video_identity(path: Path, frame_count: int) -> dict[str, Any]:
    """Size, modification time and frame count of a video (a folder: of its images)."""
    p = Path(os.path.abspath(path))
    if p.is_dir():
        from ..io.video import list_images

        lines = []
        for f in list_images(p):
            st = f.stat()
            lines.append(f"{f.name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
        return {"path": str(p), "images": len(lines), "listing": _sha256(iter(lines))}
    st = p.stat()
    return {"path": str(p), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
            "frames": int(frame_count)}


def make_record(
    *, video: dict[str, Any], bundle: Any, precision: str, start: int, ids: Sequence[str],
    boxes: np.ndarray, init: str, pcutoff: float | None, tau: float | None,
    min_update_interval: int | None, threads: int,
    reinit: Mapping[int, Mapping[str, np.ndarray]], static_camera: bool = False,
) -> dict[str, Any]:
    """The run record of a job: everything a resumed run must share with the first one."""
    from .. import __version__

    model_files = [bundle.graph(k, precision) for k in ("memory", "frame")]
    model_hash = _sha256(iter([bundle.spec.to_json().encode(), *_file_chunks(model_files)]))
    rec = {
        "record": RECORD_VERSION,
        "steptrack": __version__,
        "video": video,
        "model": {"name": bundle.name, "path": str(bundle.path), "sha256": model_hash},
        "precision": precision,
        "start": int(start),
        "targets": list(ids),
        "boxes": np.asarray(boxes, np.float64).tolist(),
        "init": init,
        "pcutoff": pcutoff,
        "tau": tau,
        "min_update_interval": min_update_interval,
        "threads": int(threads),
        "reinit": sorted([int(f), str(t), np.asarray(b, np.float64).tolist()]
                         for f, boxes_at in reinit.items() for t, b in boxes_at.items()),
        "static_camera": bool(static_camera),
    }
    return json.loads(json.dumps(rec))  # as it reads back


def read_record(path: Path) -> dict[str, Any] | None:
    """A run record, or None when there is none."""
    try:
        d = jsonsafe.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path}: unreadable run record ({e}); delete it and the .partial, "
                         "or drop --resume") from None
    if not isinstance(d, dict):
        raise InputError(f"{path}: not a run record; delete it and the .partial, or drop --resume")
    return d


def _show(v: Any) -> str:
    if isinstance(v, bool):  # a flag
        return "on" if v else "off"
    return "(not given)" if v is None else str(v)


def record_difference(old: Mapping[str, Any], new: Mapping[str, Any]) -> str | None:
    """What differs between a run record and this run's, in words (None: nothing)."""
    if old.get("record") != new["record"]:
        return f"a run record of another version ({old.get('record')!r})"
    ov, nv = old.get("video", {}), new["video"]
    if ov != nv:
        if ov.get("path") != nv["path"]:
            return f"another video ({ov.get('path')}; this run {nv['path']})"
        return (f"the video {nv['path']} as it was before it changed (size, modification "
                "time or frame count differ)")
    if old.get("precision") != new["precision"]:  # before the model: it picks the graphs
        return f"--precision {_show(old.get('precision'))}; this run --precision {new['precision']}"
    om, nm = old.get("model", {}), new["model"]
    if om != nm:
        if (om.get("name"), om.get("path")) != (nm["name"], nm["path"]):
            return f"model {om.get('name')!r} ({om.get('path')}); this run {nm['name']!r} ({nm['path']})"
        return f"model {nm['name']!r} as it was before its files changed"
    if old.get("targets") != new["targets"]:
        return (f"targets {', '.join(map(str, old.get('targets') or []))}; "
                f"this run {', '.join(new['targets'])}")
    if old.get("boxes") != new["boxes"]:
        return f"other boxes ({old.get('boxes')}; this run {new['boxes']})"
    for key, opt in RECORD_OPTIONS.items():
        if old.get(key) != new[key]:
            return f"{opt} {_show(old.get(key))}; this run {opt} {_show(new[key])}"
    if old.get("steptrack") != new["steptrack"]:
        return f"steptrack {old.get('steptrack')}; this is {new['steptrack']}"
    return None


def check_record(tracks: Path, record: Mapping[str, Any], subject: Path) -> None:
    """The run record of ``tracks`` matches this run's, else a one-line refusal.

    ``subject`` (the ``.partial``, or the finished CSV whose extras are still to write) is
    what the message names.
    """
    rec = record_path(tracks)
    old = read_record(rec)
    if old is None:
        raise InputError(f"{subject}: has no run record ({rec.name}), so it cannot be checked "
                         "against this run; delete it or drop --resume")
    diff = record_difference(old, record)
    if diff is not None:
        raise InputError(f"{subject}: was made with {diff}; use the same inputs and options "
                         "or drop --resume")


def finish_record(tracks: Path, outputs: Sequence[Path], record: Mapping[str, Any],
                  max_frames: int | None) -> None:
    """Keep the run record of a finished CSV as ``<out>.run.json`` (with the outputs it
    made and ``--max-frames``): what ``--resume`` and ``--overwrite`` check later. Then
    the ``.partial`` record goes."""
    from ..io.atomic import write_text

    done = {**record, "max_frames": max_frames,
            "outputs": [os.path.abspath(p) for p in outputs if os.path.lexists(p)]}
    write_text(done_record_path(tracks), json.dumps(done, indent=1) + "\n")
    record_path(tracks).unlink(missing_ok=True)


def check_done_record(tracks: Path, record: Mapping[str, Any], max_frames: int | None) -> None:
    """``--resume`` on a finished CSV: its kept run record matches this run, else one line."""
    old = read_done_record(tracks)
    if old is None:
        raise InputError(f"{tracks}: a finished CSV without its run record "
                         f"({done_record_path(tracks).name}), so it cannot be checked against "
                         "this run; drop --resume (and pass --overwrite) to track again")
    diff = record_difference(old, record)
    if diff is None and old.get("max_frames") != max_frames:
        diff = f"--max-frames {_show(old.get('max_frames'))}; this run --max-frames {_show(max_frames)}"
    if diff is not None:
        raise InputError(f"{tracks}: is complete but was made with {diff}; use the same inputs "
                         "and options, or drop --resume and pass --overwrite to track again")
