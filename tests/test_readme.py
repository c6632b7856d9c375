"""The README's Python examples run as written (issue 31): each ```python block, in a fresh
interpreter in an empty folder, on the sample clip that ships with the package."""

from __future__ import annotations

import re
import subprocess
import sys

from .support import ROOT

BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)


def test_the_readme_has_python_examples():
    assert len(BLOCKS) >= 2


def test_every_python_example_runs_as_written(tmp_path):
    for i, code in enumerate(BLOCKS):
        work = tmp_path / f"example{i}"
        work.mkdir()
        r = subprocess.run(
            [sys.executable, "-c", code], cwd=work, capture_output=True, text=True, timeout=300
        )
        assert r.returncode == 0, (i, r.stderr[-2000:])
        assert r.stdout.strip(), (i, "an example prints what it did")
    assert (tmp_path / "example0" / "demo.tracks.csv").is_file()
    assert (tmp_path / "example0" / "demo.overlay.mp4").is_file()


def test_the_docs_home_page_links_every_page():
    docs = ROOT / "docs"
    index = (docs / "index.md").read_text()
    linked = set(re.findall(r"\]\(([a-z-]+\.md)", index))
    pages = {p.name for p in docs.glob("*.md")} - {"index.md"}
    assert pages <= linked, sorted(pages - linked)


def test_every_results_file_is_listed_in_its_readme():
    import fnmatch

    results = ROOT / "benchmarks" / "results"
    listed = re.findall(r"`([^`/ ]+/?)`", (results / "README.md").read_text())
    names = [p.name + ("/" if p.is_dir() else "") for p in results.iterdir()
             if p.name != "README.md"]  # fmt: skip
    unlisted = [n for n in names if not any(fnmatch.fnmatch(n, pat) for pat in listed)]
    assert not unlisted, unlisted
