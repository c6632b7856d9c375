"""Whole-or-nothing output files: write to a sibling temp file, rename when complete."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temp_path(path: str | Path) -> Path:
    """A sibling temp name with the same suffix (``out.h5`` -> ``out.partial.h5``).

    Keeping the suffix matters: some writers (pandas, sleap-io) pick the format from it.
    """
    p = Path(path)
    return p.with_name(f"{p.stem}.partial{p.suffix}")


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temp path to write; it replaces ``path`` on success and is removed on failure."""
    tmp = temp_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> Path:
    """Write a whole text file atomically (UTF-8, newlines as given)."""
    p = Path(path)
    with atomic_output(p) as tmp, open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)
    return p
