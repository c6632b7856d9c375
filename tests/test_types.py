"""mypy is clean over runtime/ and export/ with the project's config ([tool.mypy] in
pyproject.toml), both checked as the installed package: steptrack (runtime/) with
steptrack.export (export/), so export's imports of the runtime are type-checked too.

mypy finds packages by folder name and cannot follow the package-dir mapping, so the test
lays out that package as links (.mypy_cache/tree/steptrack: runtime/'s entries, plus
export -> export/) and runs ``mypy -p steptrack`` there. By hand: ``python tests/test_types.py``.

mypy is a dev dependency, so a missing mypy fails this test (it is never skipped). The
first run on a cold cache takes minutes; later runs reuse ``.mypy_cache``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / ".mypy_cache"


def package_tree() -> Path:
    """(Re)build the link tree of the installed package layout; returns its root folder."""
    tree = CACHE / "tree"
    shutil.rmtree(tree, ignore_errors=True)
    pkg = tree / "steptrack"
    pkg.mkdir(parents=True)
    for entry in sorted((ROOT / "runtime").iterdir()):
        if entry.name != "__pycache__":
            (pkg / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    (pkg / "export").symlink_to(ROOT / "export", target_is_directory=True)
    return tree


def run_mypy() -> subprocess.CompletedProcess[str]:
    """``mypy -p steptrack`` over the link tree with the project's config and cache."""
    return subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
         "--cache-dir", str(CACHE), "-p", "steptrack"],
        cwd=package_tree(), capture_output=True, text=True, timeout=1800,
    )  # fmt: skip


@pytest.mark.slow
def test_mypy_runtime_and_export_are_clean() -> None:
    proc = run_mypy()
    output = (proc.stdout + proc.stderr).strip()
    if "No module named mypy" in output:
        pytest.fail("mypy is not installed: pip install -e '.[dev]' (it is a dev dependency)")
    assert proc.returncode == 0, f"mypy runtime + export failed (exit {proc.returncode}):\n{output}"
    sources = [
        f
        for d in ("runtime", "export")
        for f in (ROOT / d).rglob("*.py")
        if "__pycache__" not in f.parts
    ]
    assert f"in {len(sources)} source files" in output, output  # export/ was checked too


if __name__ == "__main__":
    done = run_mypy()
    print((done.stdout + done.stderr).strip())
    sys.exit(done.returncode)
