"""One writer per output at a time: :class:`OutputLock`, an exclusive lock per output.

The lock is a ``<output>.lock`` file holding the PID of the run that writes it, locked with
``flock`` (so a lock left by a dead process is free again and is taken over; the PID is what
the refusal names). Every temp name made for a locked output
(:func:`steptrack.files.atomic.unique_temp`) is listed in its lock file (:func:`note_temp`):
a run that takes over a dead run's lock removes only the temps that lock lists (a file that
merely looks like a temp name is never touched). Lock and temp files are created with
``O_CREAT | O_EXCL | O_NOFOLLOW`` (:data:`NEW_FILE_FLAGS`, here for both) and never follow a
link; an existing lock file is taken over only when it is a stale steptrack lock
(:func:`parse_lock`'s format, its ``flock`` free), and a symbolic link or a user's file at
that name is refused, never removed or replaced.

Every failure here is an :class:`~steptrack.errors.OutputError` with one line.
"""

from __future__ import annotations

import os
import re
import secrets
import stat
from collections.abc import Collection
from pathlib import Path

from ..errors import OutputError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

LOCK_SUFFIX = ".lock"
_HELD: dict[Path, int] = {}  # lock file -> this process's open, flocked descriptor of it
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_NONBLOCK = getattr(os, "O_NONBLOCK", 0)
NEW_FILE_FLAGS = os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC  # never an existing path


def key(p: Path) -> Path:
    """A path as the registries key it (absolute, links not resolved)."""
    return Path(os.path.abspath(p))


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
                _HELD[key(self.lock)] = fd
                return
        raise self._busy(None)  # pragma: no cover - replaced 100 times in a row

    def release(self) -> None:
        if self._fd is None:
            return
        _HELD.pop(key(self.lock), None)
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


def note_temp(path: Path, tmp: Path) -> None:
    """List ``tmp`` in ``path``'s lock file when this process holds it (the proof that a
    later run may remove it should this one die); written through the lock's own open
    descriptor, never by opening the name again."""
    fd = _HELD.get(key(lock_path(path)))
    if fd is None:
        return
    try:
        os.lseek(fd, 0, os.SEEK_END)
        os.write(fd, (tmp.name + "\n").encode())
    except OSError:
        pass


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
