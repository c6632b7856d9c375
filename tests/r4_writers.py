"""Writers the isolated-writer tests hand to a child process (module level: picklable)."""

from __future__ import annotations

import os
import threading
from pathlib import Path


def block(pid_file: str) -> None:
    """Write this process's PID to ``pid_file``, then wait forever (a hung writer)."""
    Path(pid_file).write_text(str(os.getpid()))
    threading.Event().wait()
