"""Whole-or-nothing output files, and one writer per output at a time.

- :func:`unique_temp` makes a temporary name in the output's folder that is unique to this
  run and can never be an input or another output (it is created exclusively, and names in
  ``reserved`` are skipped); :func:`atomic_output` writes there and renames into place only
  when the writer succeeded, after an fsync.
- :func:`isolated` runs a writer in a child Python process (started afresh, never forked):
  HDF5-based writers (PyTables, h5py) can crash the whole process when a write fails on a
  full disk.
- :class:`OutputLock` is an exclusive lock per output: a ``<output>.lock`` file holding the
  PID of the run that writes it, locked with ``flock`` (so a lock left by a dead process is
  free again and is taken over; the PID is what the refusal names). Every temp name made for
  a locked output is listed in its lock file: a run that takes over a dead run's lock
  removes only the temps that lock lists (a file that merely looks like a temp name is
  never touched).
- Outputs are regular files: :func:`atomic_output` refuses (before writing and again before
  the rename) a path that is a symlink, FIFO or device
  (:func:`steptrack.io.outputs.check_special`).

Every failure here is an :class:`~steptrack.errors.OutputError` with one line.
"""

from __future__ import annotations

import os
import pickle
import re
import secrets
import shutil
import stat
import subprocess
import sys
import threading
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

from ..errors import OutputError
from .outputs import check_special

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

LOCK_SUFFIX = ".lock"
FULL_DISK_BYTES = 1 << 20  # below this much free space a failed write is called a full disk


def _key(p: Path) -> Path:
    return Path(os.path.abspath(p))


def unique_temp(path: str | Path, reserved: Collection[Path] = ()) -> Path:
    """Create an empty temp file beside ``path``, unique to this run, keeping its suffix.

    The name is ``.<stem>.<pid>-<random>.tmp<suffix>`` (some writers pick the format from
    the suffix). It is created with ``O_EXCL`` so it is never an existing file, and a name
    in ``reserved`` (outputs not written yet) is never used.

    Raises:
        OutputError: the folder does not accept a new file.
    """
    p = Path(path)
    taken = {_key(r) for r in reserved}
    for _ in range(100):
        tmp = p.with_name(f".{p.stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp{p.suffix}")
        if _key(tmp) in taken:
            continue
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            continue
        except OSError as e:
            raise OutputError(f"{p}: cannot write there ({e.strerror})") from None
        os.close(fd)
        _note_temp(p, tmp)
        return tmp
    raise OutputError(f"{p}: no free temporary name in {p.parent}")  # pragma: no cover


def _note_temp(path: Path, tmp: Path) -> None:
    """List ``tmp`` in ``path``'s lock file when this process holds it (the proof that a
    later run may remove it should this one die)."""
    lock = lock_path(path)
    try:
        if _read_pid(lock) != os.getpid():
            return
        with open(lock, "a", encoding="utf-8") as f:
            f.write(tmp.name + "\n")
    except OSError:
        pass


def remove_stale_temps(path: str | Path, listed: Collection[str] = (),
                       pid: int | None = None) -> list[Path]:
    """Delete the temp files of ``path`` that a dead run's lock file listed (``listed``,
    made by process ``pid``, which is no longer alive). A name not listed there, or not of
    ``path``'s temp pattern with that PID, is never removed. Returns what was removed."""
    p = Path(path)
    if pid is None or pid == os.getpid() or _pid_alive(pid):
        return []
    pattern = re.compile(re.escape(f".{p.stem}.") + r"(\d+)-[0-9a-f]{8}\.tmp(\.[^.]*)?$")
    removed: list[Path] = []
    for name in listed:
        m = pattern.match(name)
        if m is None or int(m.group(1)) != pid or os.path.basename(name) != name:
            continue
        q = p.parent / name
        try:
            if not stat.S_ISREG(os.lstat(q).st_mode):
                continue
            q.unlink()
            removed.append(q)
        except OSError:
            pass
    return removed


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


_children: set[subprocess.Popen[bytes]] = set()
_children_lock = threading.Lock()


def _child() -> None:
    """The child of :func:`isolated`: read (sys.path, function, args) from stdin, run it,
    exit 0, or 1 with the reason on stdout; exit at once when the parent is gone."""
    src = sys.stdin.buffer
    size = int.from_bytes(src.read(8), "big")
    sys.path[:], write, args = pickle.loads(src.read(size))

    def orphaned() -> None:  # the parent keeps stdin open while it waits
        while src.read(4096):
            pass
        os._exit(3)

    threading.Thread(target=orphaned, daemon=True).start()
    try:
        write(*args)
    except BaseException as e:  # noqa: BLE001 - everything goes back to the parent
        text = str(e).strip()
        why = getattr(e, "strerror", None) or (text.splitlines()[0] if text else type(e).__name__)
        sys.stdout.buffer.write(str(why).encode("utf-8", "replace")[:500])
        sys.stdout.flush()
        os._exit(1)
    os._exit(0)


def stop_children() -> None:
    """Kill and reap every :func:`isolated` child still running (a run that is stopped)."""
    with _children_lock:
        children = list(_children)
    for proc in children:
        with suppress(OSError):
            proc.kill()
        with suppress(OSError, subprocess.SubprocessError):
            proc.wait(10)


def isolated(write: Callable[..., None], path: str | Path, args: tuple[Any, ...] = (),
             timeout: float = 1800.0) -> None:
    """Run ``write(*args)`` in a new Python process, so a crash in it cannot take this one down.

    The child is a fresh ``sys.executable`` (never a fork: a fork of a process with other
    threads can inherit a lock one of them held, and wait on it forever), so ``write`` must
    be a module-level function and ``args`` picklable. Its stderr goes to /dev/null (HDF5
    prints its error stacks there); it is killed after ``timeout`` seconds, when this call
    is interrupted, by :func:`stop_children`, and it exits by itself when this process dies.

    Raises:
        OutputError: ``write`` raised (its message, first line) or the child died.
    """
    payload = pickle.dumps((list(sys.path), write, tuple(args)))
    code = f"import {__name__} as m; m._child()"
    try:
        proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)  # fmt: skip
    except OSError as e:
        raise write_failed(path, f"cannot start the writer ({e.strerror})") from None
    with _children_lock:
        _children.add(proc)
    assert proc.stdin is not None and proc.stdout is not None
    try:
        try:
            proc.stdin.write(len(payload).to_bytes(8, "big") + payload)
            proc.stdin.flush()
        except OSError:
            pass  # it died already: its status says how
        try:
            status = proc.wait(timeout)
        except subprocess.TimeoutExpired:
            raise write_failed(path, f"the writer did not finish in {timeout:g} s") from None
        why = proc.stdout.read().decode("utf-8", "replace").strip()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        with suppress(OSError):
            proc.stdin.close()
        proc.stdout.close()
        with _children_lock:
            _children.discard(proc)
    if status < 0:
        raise write_failed(path, f"the writer crashed (signal {-status})")
    if status != 0:
        raise write_failed(path, why or "the writer failed")


def lock_path(path: str | Path) -> Path:
    """The lock file of an output: ``<output>.lock`` beside it."""
    p = Path(path)
    return p.with_name(p.name + LOCK_SUFFIX)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def _read_lock(fd_or_path: int | Path) -> tuple[int | None, list[str]]:
    """(PID, temp names listed) of a lock file; (None, []) when unreadable."""
    try:
        if isinstance(fd_or_path, int):
            os.lseek(fd_or_path, 0, os.SEEK_SET)
            text = os.read(fd_or_path, 1 << 16).decode("utf-8", "replace")
        else:
            text = fd_or_path.read_text(encoding="utf-8", errors="replace")
        lines = text.splitlines()
        return int(lines[0].split()[0]), [n for n in lines[1:] if n]
    except (OSError, ValueError, IndexError):
        return None, []


def _read_pid(fd_or_path: int | Path) -> int | None:
    return _read_lock(fd_or_path)[0]


class OutputLock:
    """An exclusive lock on one output path for one run (a context manager).

    Args:
        path: the output (the lock file is :func:`lock_path` of it).

    Raises:
        OutputError: on entry, when another live run holds the lock (its PID is named) or
            the lock file cannot be made.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.lock = lock_path(self.path)
        self._fd: int | None = None

    def _busy(self, pid: int | None) -> OutputError:
        who = f"PID {pid}" if pid else "a PID it did not record"
        return OutputError(
            f"{self.path} is being written by another steptrack run ({who}); "
            f"wait for it to finish or stop it (lock file {self.lock})"
        )

    def acquire(self) -> None:
        for _ in range(100):
            try:
                if fcntl is None:  # pragma: no cover - not POSIX
                    fd = os.open(self.lock, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
                else:
                    fd = os.open(self.lock, os.O_RDWR | os.O_CREAT, 0o644)
            except FileExistsError:  # pragma: no cover - not POSIX
                pid = _read_pid(self.lock)
                if pid is not None and _pid_alive(pid):
                    raise self._busy(pid) from None
                self.lock.unlink(missing_ok=True)  # stale: its process is gone
                continue
            except OSError as e:
                raise OutputError(f"{self.lock}: cannot make the lock file ({e.strerror})") from None
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    pid = _read_pid(fd)
                    os.close(fd)
                    raise self._busy(pid) from None
                try:  # the file may have been removed or replaced while we waited
                    same = os.fstat(fd).st_ino == os.stat(self.lock).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
            # Ours now; a PID left in it belongs to a run that died (a stale lock).
            dead_pid, dead_temps = _read_lock(fd)
            try:
                os.ftruncate(fd, 0)
                os.lseek(fd, 0, os.SEEK_SET)
                os.write(fd, f"{os.getpid()}\n".encode())
            except OSError as e:
                os.close(fd)
                raise OutputError(f"{self.lock}: cannot write the lock file ({e.strerror})") from None
            self._fd = fd
            remove_stale_temps(self.path, dead_temps, dead_pid)  # only what it listed
            return
        raise self._busy(_read_pid(self.lock))  # pragma: no cover

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            if os.fstat(self._fd).st_ino == os.stat(self.lock).st_ino:
                self.lock.unlink()
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> OutputLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
