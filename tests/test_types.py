"""``mypy runtime`` is clean with the project's config ([tool.mypy] in pyproject.toml).

mypy is a dev dependency, so a missing mypy fails this test (it is never skipped). The
first run on a cold cache takes minutes; later runs reuse ``.mypy_cache``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_mypy_runtime_is_clean() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"), "runtime"],
        cwd=ROOT, capture_output=True, text=True, timeout=1800,
    )  # fmt: skip
    output = (proc.stdout + proc.stderr).strip()
    if "No module named mypy" in output:
        pytest.fail("mypy is not installed: pip install -e '.[dev]' (it is a dev dependency)")
    assert proc.returncode == 0, f"mypy runtime failed (exit {proc.returncode}):\n{output}"
