"""Whole-or-nothing output files.

- :func:`unique_temp` makes a temporary name in the output's folder that is unique to this
  run and can never be an input or another output (it is created exclusively, and names in
  ``reserved`` are skipped); :func:`atomic_output` writes there and renames into place only
  when the writer succeeded, after an fsync. A temp made for an output this process has
  locked (:class:`~steptrack.files.locks.OutputLock`) is listed in its lock file.
- Outputs are regular files: :func:`atomic_output` refuses (before writing and again before
  the rename) a path that is a symlink, FIFO or device
  (:func:`steptrack.files.outputs.check_special`).
- :mod:`steptrack.files.isolated` runs a writer in a child process;
  :mod:`steptrack.files.locks` holds one writer per output at a time.

Every failure here is an :class:`~steptrack.errors.OutputError` with one line.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import OutputError
from .locks import _CLOEXEC, _NOFOLLOW, NEW_FILE_FLAGS, key, note_temp
from .outputs import check_special

FULL_DISK_BYTES = 1 << 20  # below this much free space a failed write is called a full disk


def unique_temp(path: str | Path, reserved: Collection[Path] = ()) -> Path:
    """Create an empty temp file beside ``path``, unique to this run, keeping its suffix.

    The name is ``.<stem>.<pid>-<random>.tmp<suffix>`` (some writers pick the format from
    the suffix). It is created with ``O_EXCL`` so it is never an existing file, and a name
    in ``reserved`` (outputs not written yet) is never used.

    Raises:
        OutputError: the folder does not accept a new file.
    """
    p = Path(path)
    taken = {key(r) for r in reserved}
    for _ in range(100):
        tmp = p.with_name(f".{p.stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp{p.suffix}")
        if key(tmp) in taken:
            continue
        try:
            fd = os.open(tmp, os.O_WRONLY | NEW_FILE_FLAGS, 0o644)
        except FileExistsError:
            continue
        except OSError as e:
            raise OutputError(f"{p}: cannot write there ({e.strerror})") from None
        os.close(fd)
        note_temp(p, tmp)
        return tmp
    raise OutputError(f"{p}: no free temporary name in {p.parent}")  # pragma: no cover


def open_nofollow(path: str | Path, append: bool = False) -> int:
    """A descriptor of ``path`` for writing (truncated, or appended to) that never follows a
    symbolic link there (``O_NOFOLLOW``: the open fails instead)."""
    flags = os.O_WRONLY | os.O_CREAT | _NOFOLLOW | _CLOEXEC
    return os.open(path, flags | (os.O_APPEND if append else os.O_TRUNC), 0o644)


def disk_full(path: str | Path) -> bool:
    """Whether the filesystem of ``path``'s folder has (almost) no space left."""
    try:
        return shutil.disk_usage(Path(path).parent).free < FULL_DISK_BYTES
    except OSError:
        return False


def write_failed(path: str | Path, why: str | None = None) -> OutputError:
    """The one-line error of a failed write to ``path`` (naming a full disk when it is)."""
    if disk_full(path):
        why = os.strerror(28)  # ENOSPC: "No space left on device"
    return OutputError(f"{path}: cannot write ({why or 'the writer failed'})")


def fsync_path(path: str | Path) -> None:
    """Flush a written file to the disk (a full disk can first fail here)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_output(path: str | Path, reserved: Collection[Path] = ()) -> Iterator[Path]:
    """Yield a unique temp path to write; it replaces ``path`` on success, else is removed.

    An ``OSError`` while writing, syncing or renaming becomes a one-line OutputError.
    """
    p = Path(path)
    check_special(p)
    tmp = unique_temp(p, reserved)
    try:
        yield tmp
        fsync_path(tmp)
        check_special(p)
        os.replace(tmp, p)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise write_failed(p, e.strerror or str(e)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> Path:
    """Write a whole text file atomically (UTF-8, newlines as given).

    Raises:
        OutputError: the file cannot be written (a read-only folder, a full disk).
    """
    p = Path(path)
    with atomic_output(p) as tmp, open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)
    return p
