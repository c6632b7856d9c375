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
  never touched). Lock and temp files are created with ``O_CREAT | O_EXCL | O_NOFOLLOW``
  and never follow a link; an existing lock file is taken over only when it is a stale
  steptrack lock (:func:`parse_lock`'s format, its ``flock`` free), and a symbolic link or
  a user's file at that name is refused, never removed or replaced.
- Outputs are regular files: :func:`atomic_output` refuses (before writing and again before
  the rename) a path that is a symlink, FIFO or device
  (:func:`steptrack.files.outputs.check_special`).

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
_HELD: dict[Path, int] = {}  # lock file -> this process's open, flocked descriptor of it
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_NONBLOCK = getattr(os, "O_NONBLOCK", 0)
NEW_FILE_FLAGS = os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC  # never an existing path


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
            fd = os.open(tmp, os.O_WRONLY | NEW_FILE_FLAGS, 0o644)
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
    later run may remove it should this one die); written through the lock's own open
    descriptor, never by opening the name again."""
    fd = _HELD.get(_key(lock_path(path)))
    if fd is None:
        return
    try:
        os.lseek(fd, 0, os.SEEK_END)
        os.write(fd, (tmp.name + "\n").encode())
    except OSError:
        pass


def open_nofollow(path: str | Path, append: bool = False) -> int:
    """A descriptor of ``path`` for writing (truncated, or appended to) that never follows a
    symbolic link there (``O_NOFOLLOW``: the open fails instead)."""
    flags = os.O_WRONLY | os.O_CREAT | _NOFOLLOW | _CLOEXEC
    return os.open(path, flags | (os.O_APPEND if append else os.O_TRUNC), 0o644)


def remove_stale_temps(
    path: str | Path, listed: Collection[str] = (), pid: int | None = None
) -> list[Path]:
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


def isolated(
    write: Callable[..., None],
    path: str | Path,
    args: tuple[Any, ...] = (),
    timeout: float = 1800.0,
) -> None:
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


def _lock_text(fd: int) -> str | None:
    """The text of an open lock file (None: unreadable or not text)."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return os.read(fd, 1 << 16).decode("utf-8")
    except (OSError, UnicodeDecodeError):
        return None


def parse_lock(text: str | None, path: str | Path) -> tuple[int, list[str]] | None:
    """(PID, temp names listed) of a steptrack lock of ``path``; None: not one of ours.

    A steptrack lock file is a first line holding a PID (decimal), then only names of
    ``path``'s temp files (``.<stem>.<pid>-<8 hex>.tmp<suffix>``), each on its own line.
    Anything else (empty, other text, other names) is a user's file and is never replaced.
    """
    if not text or not text.endswith("\n"):
        return None
    lines = text[:-1].split("\n")
    if not re.fullmatch(r"[1-9][0-9]{0,9}", lines[0]):
        return None
    temp = re.compile(re.escape(f".{Path(path).stem}.") + r"\d+-[0-9a-f]{8}\.tmp(\.[^./]*)?")
    if not all(temp.fullmatch(n) for n in lines[1:]):
        return None
    return int(lines[0]), lines[1:]


def _read_lock(fd: int, path: Path) -> tuple[int | None, list[str]]:
    """(PID, temp names listed) of an open lock file; (None, []) when it is not ours."""
    got = parse_lock(_lock_text(fd), path)
    return (None, []) if got is None else got


class OutputLock:
    """An exclusive lock on one output path for one run (a context manager).

    The lock file is made under a temp name (``O_CREAT | O_EXCL | O_NOFOLLOW``) with this
    PID in it and ``flock``-ed, then hard-linked to its name, which fails when anything is
    there: it never follows or replaces a link. An existing lock file is taken over only
    when it is a regular file in :func:`parse_lock`'s format whose ``flock`` is free (the
    kernel frees it when its process dies: a stale lock); a symbolic link, a FIFO or a file
    of other content at that name is refused with one line naming it.

    Args:
        path: the output (the lock file is :func:`lock_path` of it).
        subject: what the busy message says is being written (default: ``path``).

    Raises:
        OutputError: on entry, when another live run holds the lock (its PID is named), or
            the lock file's name holds something that is not a steptrack lock, or it cannot
            be made.
    """

    def __init__(self, path: str | Path, subject: str | None = None) -> None:
        self.path = Path(path)
        self.lock = lock_path(self.path)
        self.subject = subject or str(self.path)
        self._fd: int | None = None

    def _busy(self, pid: int | None) -> OutputError:
        who = f"PID {pid}" if pid else "a PID it did not record"
        return OutputError(
            f"{self.subject} is being written by another steptrack run ({who}); "
            f"wait for it to finish or stop it (lock file {self.lock})"
        )

    def _foreign(self, what: str) -> OutputError:
        return OutputError(
            f"{self.lock}: the lock file's name holds {what}, not a steptrack lock; steptrack "
            "never replaces what it did not make: move it away or give another output"
        )

    def _create(self) -> int | None:
        """A new lock file, ours and flocked, linked in place; None when the name is taken."""
        tmp = self.lock.with_name(f".{self.lock.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(tmp, os.O_RDWR | NEW_FILE_FLAGS, 0o644)
        except OSError as e:
            raise OutputError(f"{self.lock}: cannot make the lock file ({e.strerror})") from None
        try:
            os.write(fd, f"{os.getpid()}\n".encode())
            if fcntl is not None:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # nobody else can see it yet
            try:
                os.link(tmp, self.lock, follow_symlinks=False)
            except FileExistsError:
                os.close(fd)
                return None
            except OSError:  # no hard links here (some network or FAT file systems)
                os.close(fd)
                fd = os.open(self.lock, os.O_RDWR | NEW_FILE_FLAGS, 0o644)
                if fcntl is not None:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                os.write(fd, f"{os.getpid()}\n".encode())
            return fd
        except FileExistsError:
            return None
        except OSError as e:
            raise OutputError(f"{self.lock}: cannot make the lock file ({e.strerror})") from None
        finally:
            tmp.unlink(missing_ok=True)

    def _take_over(self) -> int | None:
        """The existing lock file when it is a stale steptrack lock (flocked, rewritten as
        ours, its dead run's listed temps removed); None when it vanished meanwhile."""
        try:
            st = os.lstat(self.lock)
        except FileNotFoundError:
            return None
        except OSError as e:
            raise OutputError(f"{self.lock}: cannot read the lock file ({e.strerror})") from None
        if stat.S_ISLNK(st.st_mode):
            raise self._foreign("a symbolic link")
        if not stat.S_ISREG(st.st_mode):
            raise self._foreign("a FIFO, socket, device or folder")
        try:
            fd = os.open(self.lock, os.O_RDWR | _NOFOLLOW | _CLOEXEC | _NONBLOCK)
        except FileNotFoundError:
            return None
        except OSError as e:
            raise OutputError(f"{self.lock}: cannot open the lock file ({e.strerror})") from None
        try:
            if os.fstat(fd).st_ino != st.st_ino:  # replaced between lstat and open
                os.close(fd)
                return None
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    pid = _read_lock(fd, self.path)[0]
                    raise self._busy(pid) from None
                try:  # removed or replaced while we waited
                    same = os.lstat(self.lock).st_ino == st.st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    return None
            got = parse_lock(_lock_text(fd), self.path)
            if got is None:
                raise self._foreign("a file of other content")
            dead_pid, dead_temps = got
            if fcntl is None and _pid_alive(dead_pid):  # pragma: no cover - not POSIX
                raise self._busy(dead_pid)
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, f"{os.getpid()}\n".encode())
        except BaseException as e:
            os.close(fd)
            if isinstance(e, OSError):
                raise OutputError(
                    f"{self.lock}: cannot write the lock file ({e.strerror})"
                ) from None
            raise
        remove_stale_temps(self.path, dead_temps, dead_pid)  # only what it listed
        return fd

    def acquire(self) -> None:
        for _ in range(100):
            fd = self._create()
            if fd is None:
                fd = self._take_over()
            if fd is not None:
                self._fd = fd
                _HELD[_key(self.lock)] = fd
                return
        raise self._busy(None)  # pragma: no cover - replaced 100 times in a row

    def release(self) -> None:
        if self._fd is None:
            return
        _HELD.pop(_key(self.lock), None)
        try:
            st = os.lstat(self.lock)
            if stat.S_ISREG(st.st_mode) and os.fstat(self._fd).st_ino == st.st_ino:
                self.lock.unlink()  # ours: the very file we made or took over
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> OutputLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
