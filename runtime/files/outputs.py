"""The one output rule: a command writes only paths it creates in this run.

A path that already exists is never deleted, emptied or replaced, unless the user passed
``--overwrite`` *and* the path holds a steptrack output of the same kind (a bundle folder
with its model.json, a train run folder with its config.toml, a tracks CSV with its run
record...). Outputs are regular files or folders: a symbolic link, FIFO, socket or device
given as an output is refused whatever the options, so a write can never follow a link or
replace a device node. :func:`claim_output` is the check every command runs on each of its
outputs before any work; :func:`check_special` is what the low-level writers
(:func:`steptrack.files.atomic.atomic_output`) check again just before a rename.

Every refusal is an :class:`~steptrack.errors.OutputError` with one line (exit status 2).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..errors import OutputError
from .records import LIVE_RECORD, LIVE_STATE, done_record_path, run_record_path

TRACKS_HEADER_START = "frame,target,x1,y1,x2,y2,"


def _special(mode: int) -> str | None:
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return None


def check_special(path: str | Path, what: str = "output") -> None:
    """Refuse an output path that is a symlink, FIFO, socket or device (one line).

    Raises:
        OutputError: ``path`` exists and is not a regular file or folder.
    """
    try:
        mode = os.lstat(path).st_mode
    except OSError:
        return
    kind = _special(mode)
    if kind is not None:
        raise OutputError(
            f"{path}: the {what} is {kind}; outputs are regular files or folders: give a new path"
        )


@dataclass(frozen=True)
class OutputKind:
    """A kind of steptrack output, and how to recognise one already on disk.

    Attributes:
        name: how messages name it (e.g. "model bundle").
        folder: whether the output is a folder (else a regular file).
        proof: whether an existing path holds a steptrack output of this kind (only then
            may ``--overwrite`` replace it).
    """

    name: str
    folder: bool
    proof: Callable[[Path], bool]


def _has_file(*names: str) -> Callable[[Path], bool]:
    return lambda p: all((p / n).is_file() for n in names)


def _first_line(path: Path, limit: int = 4096) -> str:
    try:
        with open(path, "rb") as f:
            return f.read(limit).decode("utf-8", "replace").lstrip("\ufeff").split("\n")[0]
    except OSError:
        return ""


def read_done_record(tracks: str | Path) -> dict | None:
    """The run record of a finished tracks CSV (None: missing or unreadable)."""
    from ..jsonsafe import loads

    try:
        d = loads(done_record_path(tracks).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def _tracks_proof(p: Path) -> bool:
    """The tracks header, and the run record of a finished run (``<out>.run.json``) or of one
    whose DLC / SLEAP files are still to write (``<out>.partial.json``)."""
    recorded = read_done_record(p) is not None or run_record_path(p).is_file()
    return recorded and _first_line(p).startswith(TRACKS_HEADER_START)


def _is_run_record(p: Path) -> bool:
    """Whether ``p`` is a track run record (a JSON object with its ``record`` and ``video``)."""
    from ..jsonsafe import loads

    try:
        d = loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(d, dict) and "record" in d and "video" in d


def _train_run_proof(p: Path) -> bool:
    return "Written by steptrack train" in _first_line(p / "config.toml")


def _json_with(*keys: str) -> Callable[[Path], bool]:
    def proof(p: Path) -> bool:
        from ..jsonsafe import loads

        try:
            d = loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        return isinstance(d, dict) and any(k in d for k in keys)

    return proof


def _boxes_proof(p: Path) -> bool:
    from ..jsonsafe import loads

    try:
        d = loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(d, list) and all(isinstance(b, dict) and "box" in b for b in d)


def _torch_file(p: Path) -> bool:
    import zipfile

    try:
        with zipfile.ZipFile(p) as z:
            return any(n.endswith("data.pkl") for n in z.namelist())
    except (OSError, zipfile.BadZipFile):
        return False


BUNDLE = OutputKind("model bundle (a folder with model.json)", True, _has_file("model.json"))
TRAIN_RUN = OutputKind("train run folder (with its config.toml)", True, _train_run_proof)
TRACKS = OutputKind("tracks CSV (with its run record)", False, _tracks_proof)
EVAL_JSON = OutputKind("eval JSON", False, _json_with("overall", "ground_truth"))
BOXES_JSON = OutputKind("boxes JSON", False, _boxes_proof)
CHECKPOINT = OutputKind("PyTorch checkpoint", False, _torch_file)
SUMMARY = OutputKind(
    "batch summary.csv", False, lambda p: _first_line(p).startswith("video,output,status,")
)


def of_run(record_outputs: Callable[[], list[str]], name: str) -> OutputKind:
    """A file kind proven by a run record that lists it (a track run's DLC / SLEAP / overlay)."""

    def proof(p: Path) -> bool:
        return os.path.abspath(p) in record_outputs()

    return OutputKind(name, False, proof)


def claim_output(
    path: str | Path, kind: OutputKind, overwrite: bool = False, what: str | None = None
) -> bool:
    """Check that this run may write ``path``; whether it exists (and will be replaced).

    A missing path (in an existing folder or not) may always be written; an empty folder may
    become a folder output. An existing path may be replaced only with ``overwrite`` and
    only when ``kind.proof`` recognises it as a steptrack output of that kind.

    Raises:
        OutputError: a symlink / FIFO / device; a file where a folder is wanted or the other
            way round; an existing path without ``overwrite``; one that is not of ``kind``.
    """
    p = Path(path)
    label = what or kind.name.split(" (")[0]
    check_special(p, label)
    if not os.path.lexists(p):
        return False
    is_dir = p.is_dir()
    if is_dir != kind.folder:
        shape = "a folder" if is_dir else "a file"
        raise OutputError(f"{p}: the {label} path is {shape}, not a {kind.name}: give a new path")
    if is_dir and not any(os.scandir(p)):
        return False  # nothing to destroy
    if not kind.proof(p):
        raise OutputError(
            f"{p} already exists and is not a steptrack {kind.name}: steptrack never "
            "replaces what it did not make; give a new path"
        )
    if not overwrite:
        raise OutputError(
            f"{p} already exists (a steptrack {label}): pass --overwrite to "
            "replace it, or give a new path"
        )
    return True


def claim_container(path: str | Path, what: str = "output folder") -> Path:
    """A folder that will hold outputs (created when missing): not a link, file or device.

    Raises:
        OutputError: it is a symlink, device or file, or cannot be made.
    """
    p = Path(path)
    check_special(p, what)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{p}: the {what} is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{p}: cannot make the {what} ({e.strerror})") from None
    return p


def claim_tracks_outputs(
    tracks: Path,
    extras: list[tuple[str, Path]],
    partial: Path,
    partial_record: Path,
    overwrite: bool,
    resume: bool,
) -> None:
    """Claim a track run's outputs: the tracks CSV, the files made with it (``extras``:
    DLC, SLEAP, overlay, frame record) and its ``.partial``.

    An existing tracks CSV is replaceable when it has its run record; an existing extra
    when that record lists it; an existing ``.partial`` when its own run record is beside
    it. ``resume`` lets existing ones through to the resume checks, which compare records.

    Raises:
        OutputError: see :func:`claim_output`.
    """
    ok = overwrite or resume
    rec = read_done_record(tracks) if os.path.lexists(tracks) else None
    listed = [os.path.abspath(p) for p in (rec or {}).get("outputs", []) if isinstance(p, str)]
    claim_output(tracks, TRACKS, ok, "tracks CSV")
    # A finished CSV whose extras failed (a full disk): --resume writes them, under the same
    # record (checked next), as the run that claimed these paths.
    pending = resume and os.path.lexists(tracks) and partial_record.is_file()
    for what, p in extras:
        if pending:
            check_special(p, what)
        else:
            claim_output(p, of_run(lambda: listed, what), ok, what)
    check_special(partial, "tracks CSV's .partial")
    for rp, what in ((partial_record, "run record"), (done_record_path(tracks),
                                                     "finished run record")):  # fmt: skip
        check_special(rp, f"tracks CSV's {what}")
        if os.path.lexists(rp) and not _is_run_record(rp):
            raise OutputError(
                f"{rp} already exists and is not a steptrack run record: "
                "steptrack never replaces what it did not make; give another "
                "--out"
            )
    if resume or not os.path.lexists(partial):
        return
    if not partial_record.is_file():
        raise OutputError(
            f"{partial} already exists and has no run record "
            f"({partial_record.name}), so it is not a steptrack .partial: give "
            "another --out"
        )
    if not overwrite:
        raise OutputError(
            f"{partial} holds the rows of an unfinished run: pass --resume to "
            "continue it or --overwrite to start again"
        )


def _analysis_proof(folder: Path) -> bool:
    return _first_line(folder / "speed.csv") == "frame,time_s,target,x,y,speed,moving"


def _drawings_proof(folder: Path) -> bool:
    return all(e.is_file() and e.name.endswith(".png") for e in os.scandir(folder))


ANALYSIS = OutputKind("analysis folder (with its speed.csv)", True, _analysis_proof)
DRAWINGS = OutputKind("folder of drawn images (.png files only)", True, _drawings_proof)


def claim_in_folder(
    folder: str | Path, names: list[str], kind: OutputKind, overwrite: bool = False
) -> Path:
    """Claim the files ``names`` a command writes into ``folder`` (made later by
    :func:`claim_container`, once the inputs have been checked).

    Other files in the folder are never touched; one of ``names`` that exists may be
    replaced only with ``overwrite`` and when ``kind.proof(folder)`` holds.

    Raises:
        OutputError: see :func:`claim_output` and :func:`claim_container`.
    """
    f = Path(folder)
    check_special(f, "output folder")
    if f.exists() and not f.is_dir():
        raise OutputError(f"{f}: the output folder is a file, not a folder")
    for name in names:
        claim_output(
            f / name, OutputKind(kind.name, False, lambda _p: kind.proof(f)), overwrite, name
        )
    return f


def read_live_record(folder: str | Path) -> dict | None:
    """A live folder's run record ``live.json``, when it is one (a JSON object with the
    record's ``record``, ``ids`` and ``segments``); None otherwise."""
    from ..jsonsafe import loads

    p = Path(folder) / LIVE_RECORD
    try:
        if not stat.S_ISREG(os.lstat(p).st_mode):
            return None
        d = loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = isinstance(d, dict) and all(k in d for k in ("record", "ids", "segments"))
    return d if ok and isinstance(d["segments"], list) else None


def claim_live_folder(folder: str | Path) -> list[Path]:
    """Claim ``live --out``: make it when missing; the folders this made (parents first).

    The folder must be a real folder (not a symbolic link, even to a folder; not a file,
    FIFO or device). A ``live.json`` or ``state.npz`` in it must be a live run's (its
    record proven by :func:`read_live_record`, ``state.npz`` only beside one): a user's
    own file of that name is refused, never replaced. Other files are never touched.

    Raises:
        OutputError: one line naming the path.
    """
    f = Path(folder)
    check_special(f, "live output folder")
    if os.path.lexists(f):
        if not f.is_dir():
            raise OutputError(
                f"{f}: the live output folder is a file, not a folder: give a new path"
            )
        check_live_files(f)
        return []
    made: list[Path] = []
    todo = [f, *f.parents]
    todo = [p for p in todo if not os.path.lexists(p)][::-1]
    try:
        for p in todo:
            p.mkdir()
            made.append(p)
    except OSError as e:
        remove_made(made)
        raise OutputError(f"{f}: cannot make the live output folder ({e.strerror or e})") from None
    return made


def check_live_files(folder: Path) -> None:
    """The run files of a live folder are a live run's, or absent (see claim_live_folder)."""
    rec, state = folder / LIVE_RECORD, folder / LIVE_STATE
    for name in (LIVE_RECORD, LIVE_STATE):
        check_special(folder / name, f"live run's {name}")
        if os.path.lexists(folder / name) and not os.path.isfile(folder / name):
            raise OutputError(
                f"{folder / name}: a folder where the live run keeps a file: give another --out"
            )
    if os.path.lexists(rec) and read_live_record(folder) is None:
        raise OutputError(
            f"{rec} already exists and is not a steptrack live run record: "
            "steptrack never replaces what it did not make; give another --out"
        )
    if os.path.lexists(state) and not os.path.lexists(rec):
        raise OutputError(
            f"{state} already exists without a live run record ({rec.name}) "
            "beside it, so it is not a steptrack snapshot: steptrack never "
            "replaces what it did not make; give another --out"
        )


def remove_made(made: list[Path]) -> None:
    """Remove the folders a failed start made (deepest first), each only while empty."""
    for p in reversed(made):
        try:
            p.rmdir()
        except OSError:
            break
