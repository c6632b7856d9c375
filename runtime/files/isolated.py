"""Run a writer in a child Python process (started afresh, never forked): HDF5-based
writers (PyTables, h5py) can crash the whole process when a write fails on a full disk.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
from collections.abc import Callable
from contextlib import suppress
from pathlib import Path
from typing import Any

from .atomic import write_failed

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
