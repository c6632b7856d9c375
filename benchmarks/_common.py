"""What the benchmark scripts share: the shared data, their parser, the machine, JSON output.

Small pure helpers; each script imports them as ``from _common import ...`` (a script's own
folder is first on ``sys.path``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np
from steptrack.files.atomic import write_text

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FLY_VIDEO = DATA / "flies" / "20190128_113421.120s.mp4"
FLY_SLP = FLY_VIDEO.with_name("20190128_113421.120s.predictions.slp")


def parser(doc: str, json_out: bool = True) -> argparse.ArgumentParser:
    """A parser described by the first line of a script's docstring (and ``--json OUT``)."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    if json_out:
        p.add_argument(
            "--json", default=None, metavar="OUT", help="write the results to this JSON file"
        )
    return p


def parse_boxes(texts: list[str]) -> np.ndarray:
    """``["x,y,w,h", ...]`` (``--box`` options) -> (N, 4) float boxes."""
    return np.array([[float(v) for v in t.split(",")] for t in texts], dtype=np.float64)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """Where a timing ran: ``cpu``, ``cpu_count`` and the ``onnxruntime`` version."""
    import onnxruntime

    return {"cpu": cpu_model(), "cpu_count": os.cpu_count(), "onnxruntime": onnxruntime.__version__}


def write_json(path: str | Path | None, obj: Any, indent: int = 2) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (one final newline); nothing when None."""
    if path:
        write_text(Path(path), json.dumps(obj, indent=indent) + "\n")


def true_runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True in a 1-D boolean array."""
    d = np.diff(np.concatenate([[0], np.asarray(flags).astype(np.int8), [0]]))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist()))
