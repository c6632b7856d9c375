"""The run record of a tracking job: ``<out>.partial.json``, beside the ``.partial``.

It is what ``resume`` checks: the video's identity (path, size, modification time, frame
count; for an image folder a hash of its listing), the model (name and a hash of its
manifest and graphs), then the plan's recorded fields (:func:`recorded`: the boxes, the
start, the reinit boxes, ...) and every tracker setting (:class:`~steptrack.TrackerConfig`),
so an option added to either is recorded and compared without a change here. A resumed
run whose record differs is refused with the difference in words.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from .. import jsonsafe
from ..errors import InputError, ParameterError
from ..files.outputs import read_done_record
from ..files.records import done_record_path, run_record_path

RECORD_VERSION = 4  # 2: records --static-camera; 3: every tracker setting under "tracker";
# 4: threads beside precision (the runner's options), no longer under "tracker"


record_path = run_record_path  # the run record of a tracks output: <out>.partial.json


def recorded(plan: Any) -> dict[str, str]:
    """Record key -> the job parameter it comes from, for the plan's recorded fields.

    A field is recorded when its metadata names its parameter (``record``).
    """
    return {f.name: f.metadata["record"] for f in fields(plan) if "record" in f.metadata}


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
    return {
        "path": str(p),
        "size": st.st_size,
        "mtime_ns": st.st_mtime_ns,
        "frames": int(frame_count),
    }


def model_identity(bundle: Any, precision: str) -> dict[str, Any]:
    """The model a run tracks with: its name, folder and a hash of its manifest and of the
    two graphs at ``precision`` (so a changed ``.onnx`` is another model). The run record's
    ``model``, and what ``steptrack batch --resume`` compares (its fingerprint)."""
    model_files = [bundle.graph(k, precision) for k in ("memory", "frame")]
    model_hash = _sha256(iter([bundle.spec.to_json().encode(), *_file_chunks(model_files)]))
    return {"name": bundle.name, "path": str(bundle.path), "sha256": model_hash}


def make_record(plan: Any) -> dict[str, Any]:
    """The run record of a plan: everything a resumed run must share with the first one."""
    from ..release import __version__

    rec = {
        "record": RECORD_VERSION,
        "steptrack": __version__,
        "video": video_identity(plan.video, plan.frame_count),
        "model": model_identity(plan.bundle, plan.precision),
        **{key: _plain(getattr(plan, key)) for key in recorded(plan)},
        "tracker": plan.config.values(),
    }
    return json.loads(json.dumps(rec))  # as it reads back


def _plain(v: Any) -> Any:
    """A recorded value as JSON data (arrays to lists, reinit boxes to sorted triples)."""
    if hasattr(v, "tolist"):
        return v.tolist()
    if isinstance(v, Mapping):  # reinit: {frame: {id: box}}
        return sorted([int(f), str(t), _plain(b)] for f, at in v.items() for t, b in at.items())
    return list(v) if isinstance(v, tuple) else v


def read_record(path: Path) -> dict[str, Any] | None:
    """A run record, or None when there is none."""
    try:
        d = jsonsafe.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(
            f"{path}: unreadable run record ({e}); delete it and the .partial, or drop --resume"
        ) from None
    if not isinstance(d, dict):
        raise InputError(f"{path}: not a run record; delete it and the .partial, or drop --resume")
    return d


def _show(v: Any) -> str:
    if isinstance(v, bool):  # a flag
        return "on" if v else "off"
    return "(not given)" if v is None else str(v)


def record_difference(
    old: Mapping[str, Any], new: Mapping[str, Any], params: Mapping[str, str]
) -> str | None:
    """What differs between a run record and this run's, in words (None: nothing).

    ``params`` (:func:`recorded`) names each recorded field's job parameter; a difference
    in one is raised as a ParameterError naming it, so each front end says its option.
    """
    if old.get("record") != new["record"]:
        return f"a run record of another version ({old.get('record')!r})"
    ov, nv = old.get("video", {}), new["video"]
    if ov != nv:
        if ov.get("path") != nv["path"]:
            return f"another video ({ov.get('path')}; this run {nv['path']})"
        return (
            f"the video {nv['path']} as it was before it changed (size, modification "
            "time or frame count differ)"
        )
    om, nm = old.get("model", {}), new["model"]
    if old.get("precision") != new["precision"]:  # before the model: it picks the graphs
        _differ("precision", old.get("precision"), new["precision"])
    if om != nm:
        if (om.get("name"), om.get("path")) != (nm["name"], nm["path"]):
            return f"model {om.get('name')!r} ({om.get('path')}); this run {nm['name']!r} ({nm['path']})"
        return f"model {nm['name']!r} as it was before its files changed"
    if old.get("targets") != new["targets"]:
        return (
            f"targets {', '.join(map(str, old.get('targets') or []))}; "
            f"this run {', '.join(new['targets'])}"
        )
    if old.get("boxes") != new["boxes"]:
        return f"other boxes ({old.get('boxes')}; this run {new['boxes']})"
    for key, param in params.items():
        if old.get(key) != new[key]:
            _differ(param, old.get(key), new[key])
    ot = old.get("tracker") or {}
    for key, value in new["tracker"].items():
        if ot.get(key) != value:
            _differ(key, ot.get(key), value)
    if old.get("steptrack") != new["steptrack"]:
        return f"steptrack {old.get('steptrack')}; this is {new['steptrack']}"
    return None


def _differ(param: str, old: Any, new: Any) -> None:
    raise ParameterError(
        param, f"was made with {{name}} {_show(old)}; this run {{name}} {_show(new)}"
    )


def check_record(
    tracks: Path, record: Mapping[str, Any], subject: Path, params: Mapping[str, str]
) -> None:
    """The run record of ``tracks`` matches this run's, else a one-line refusal.

    ``subject`` (the ``.partial``, or the finished CSV whose extras are still to write) is
    what the message names.
    """
    rec = record_path(tracks)
    old = read_record(rec)
    if old is None:
        raise InputError(
            f"{subject}: has no run record ({rec.name}), so it cannot be checked "
            "against this run; delete it or drop --resume"
        )
    try:
        diff = record_difference(old, record, params)
    except ParameterError as e:
        raise ParameterError(
            e.parameter,
            f"{subject}: {e.template}; use the same inputs and options or drop --resume",
        ) from None
    if diff is not None:
        raise InputError(
            f"{subject}: was made with {diff}; use the same inputs and options or drop --resume"
        )


def finished_record(record: Mapping[str, Any], csv: Path) -> dict[str, Any]:
    """The run record once its CSV is complete: with the finished CSV's size (``finished``),
    the proof a later ``--resume`` checks before it writes the rest of the outputs."""
    return {**record, "finished": {"size": os.path.getsize(csv)}}


def check_finished_csv(tracks: Path) -> None:
    """A CSV found beside an unfinished run record is the one that run finished, else one line.

    Raises:
        InputError: the record names no finished CSV, or one of another size (another
            command wrote or renamed the file there).
    """
    old = read_record(record_path(tracks)) or {}
    done = old.get("finished")
    size = os.path.getsize(tracks)
    if not isinstance(done, dict) or done.get("size") != size:
        raise InputError(
            f"{tracks}: not the CSV its run record ({record_path(tracks).name}) "
            "finished (the record is of a run that was still tracking); "
            "steptrack resumes only what its own record lists: drop --resume "
            "and give another --out"
        )


def finish_record(
    tracks: Path, outputs: Sequence[Path], record: Mapping[str, Any], max_frames: int | None
) -> None:
    """Keep the run record of a finished CSV as ``<out>.run.json`` (with the outputs it
    made and ``--max-frames``): what ``--resume`` and ``--overwrite`` check later. Then
    the ``.partial`` record goes."""
    from ..files.atomic import write_text

    done = {
        **record,
        "max_frames": max_frames,
        "outputs": [os.path.abspath(p) for p in outputs if os.path.lexists(p)],
    }
    write_text(done_record_path(tracks), json.dumps(done, indent=1) + "\n")
    record_path(tracks).unlink(missing_ok=True)


def check_done_record(
    tracks: Path, record: Mapping[str, Any], max_frames: int | None, params: Mapping[str, str]
) -> None:
    """``--resume`` on a finished CSV: its kept run record matches this run, else one line."""
    old = read_done_record(tracks)
    if old is None:
        raise InputError(
            f"{tracks}: a finished CSV without its run record "
            f"({done_record_path(tracks).name}), so it cannot be checked against "
            "this run; drop --resume (and pass --overwrite) to track again"
        )
    hint = "use the same inputs and options, or drop --resume and pass --overwrite to track again"
    try:
        diff = record_difference(old, record, params)
    except ParameterError as e:
        raise ParameterError(
            e.parameter, f"{tracks}: is complete but {e.template}; {hint}"
        ) from None
    if diff is None and old.get("max_frames") != max_frames:
        diff = f"--max-frames {_show(old.get('max_frames'))}; this run --max-frames {_show(max_frames)}"
    if diff is not None:
        raise InputError(f"{tracks}: is complete but was made with {diff}; {hint}")
