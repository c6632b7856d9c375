"""The figures in README.md and docs/ that come from benchmarks/results are generated from
the JSON they came from (benchmarks/render_tables.py) and current; the README stays short
and keeps the two commands that .ci/run and users run."""

from __future__ import annotations

import json
import shutil
import sys

import pytest

from .support import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import render_tables  # noqa: E402

README = ROOT / "README.md"
DEMO_COMMAND = "pip install . && steptrack demo --out demo"
TEST_COMMAND = 'pip install torch==2.13.0 && pip install -e ".[dev]" && python -m pytest -q'


def test_every_generated_figure_is_current():
    stale = [
        p.relative_to(ROOT).as_posix()
        for p in render_tables.pages()
        if render_tables.render(p.read_text(encoding="utf-8")) != p.read_text(encoding="utf-8")
    ]
    assert not stale, f"out of date (run python benchmarks/render_tables.py): {stale}"


def test_every_table_is_on_a_page():
    text = "".join(p.read_text(encoding="utf-8") for p in render_tables.pages())
    used = {m.group(2) for m in render_tables.BLOCK.finditer(text)}
    assert used == set(render_tables.tables())
    assert "<!-- table:models -->" in README.read_text(encoding="utf-8")


def test_a_changed_result_changes_the_page(tmp_path):
    results = tmp_path / "results"
    shutil.copytree(render_tables.RESULTS, results)
    summary = results / "flies_summary.json"
    d = json.loads(summary.read_text())
    d["results"]["fp32"]["step"]["pdj@0.05"] = 0.1234
    summary.write_text(json.dumps(d))
    fps = results / render_tables.SPEED_RESULT
    d = json.loads(fps.read_text())
    d["targets"]["1"]["fps_new"] = 12.34
    fps.write_text(json.dumps(d))
    readme = README.read_text(encoding="utf-8")
    models = (ROOT / "docs" / "models.md").read_text(encoding="utf-8")
    assert "| 0.123 |" in render_tables.render(readme, results)
    assert "| 0.123 |" not in readme
    assert "| 12.3 |" in render_tables.render(models, results)
    assert render_tables.main(["--check", "--results", str(results), str(README)]) == 1
    assert render_tables.main(["--check", str(README)]) == 0


def test_an_unknown_table_is_refused(tmp_path, capsys):
    page = tmp_path / "page.md"
    page.write_text("<!-- table:nope -->\n<!-- /table -->\n")
    with pytest.raises(KeyError, match="nope"):
        render_tables.render(page.read_text())
    assert render_tables.main(["--check", str(page)]) == 2
    assert "unknown table 'nope'" in capsys.readouterr().err


def test_readme_is_short_and_keeps_its_two_commands():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, len(lines)
    assert f"    {DEMO_COMMAND}" in lines and f"    {TEST_COMMAND}" in lines
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert TEST_COMMAND in ci  # verbatim, a line of its own
    assert any("mkdocs build --strict" in line for line in ci)


def _python_blocks(text: str) -> list[str]:
    import re

    return re.findall(r"```python\n(.*?)```", text, re.S)


def test_readme_frame_by_frame_example_runs(tmp_path, monkeypatch, capsys):
    blocks = [
        b for b in _python_blocks(README.read_text(encoding="utf-8")) if "steptrack.Tracker(" in b
    ]
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], "README.md", "exec"), {})  # the README's own code, verbatim
    printed = capsys.readouterr().out.splitlines()
    assert len(printed) == 20 and {line.split()[0] for line in printed} == {"fly0", "fly1"}


def test_the_accuracy_table_shows_idf1_once_a_summary_has_it(tmp_path):
    assert "| IDF1 | ID switches |" in render_tables.accuracy_table(render_tables.RESULTS)
    results = tmp_path / "results"
    shutil.copytree(render_tables.RESULTS, results)
    for name in ("flies", "openfield"):  # as written before identity metrics existed
        path = results / f"{name}_summary.json"
        d = json.loads(path.read_text())
        for res in d["results"].values():
            for r in res.values():
                r.pop("idf1", None)
                r.pop("id_switches", None)
        path.write_text(json.dumps(d))
    assert "IDF1" not in render_tables.accuracy_table(results)  # none recorded: no columns
    summary = results / "flies_summary.json"
    d = json.loads(summary.read_text())
    d["results"]["fp32"]["step"].update({"idf1": 0.987, "id_switches": 2})
    summary.write_text(json.dumps(d))
    lines = render_tables.accuracy_table(results).splitlines()
    assert "| IDF1 | ID switches |" in lines[0]
    assert "| 0.987 | 2 |" in lines[2]
    assert all("| - | - |" in line for line in lines[3:])  # the others have none: no number made up
