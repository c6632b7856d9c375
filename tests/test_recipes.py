"""The recipes in export/configs rerun from a fresh clone: every config (each of its
``[[stage]]`` tables in order) trains for 5 steps from the files git tracks, and the
``[[stage]]`` rules of :func:`steptrack.export.config.load_stages` and
:func:`steptrack.export.train.train_stages`."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from .support import ROOT

torch = pytest.importorskip("torch")

CONFIGS = sorted((ROOT / "export" / "configs").glob("*.toml"))

#: As small as the recipe allows without changing the model: one sample per batch, one
#: validation sample, fp32 trunk (bf16 is emulated, slowly, on CPUs without AVX-512).
TINY = """
[optim]
batch_size = 1
val_samples = 1
bf16_backbone = false
"""


@pytest.fixture(scope="module")
def fresh_clone(shared_data, tmp_path_factory) -> Path:
    """What a fresh clone holds: every file git tracks (hard-linked, so a recipe's relative
    paths resolve inside the clone), with the shared data beside it as ``../shared``."""
    top = tmp_path_factory.mktemp("clone")
    clone = top / "steptrack"
    listed = (
        subprocess.run(
            ["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True, timeout=60
        )
        .stdout.decode()
        .split("\0")
    )
    for name in filter(None, listed):
        src, dst = ROOT / name, clone / name
        if not src.is_file():  # deleted in the working tree
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)
    (top / "shared").symlink_to(shared_data.parent, target_is_directory=True)
    return clone


@pytest.mark.slow
@pytest.mark.parametrize("name", [p.stem for p in CONFIGS])
def test_recipe_trains_from_a_fresh_clone(fresh_clone, tmp_path, name):
    from steptrack.cli import main
    from steptrack.export.config import load_stages
    from steptrack.export.init_source import resolve_init_source
    from steptrack.export.train import stage_dirs

    config = fresh_clone / "export" / "configs" / f"{name}.toml"
    assert config.is_file(), f"{name}.toml is not tracked by git"
    over = tmp_path / "tiny.toml"
    over.write_text(TINY)
    run = tmp_path / "run"
    threads = torch.get_num_threads()
    try:
        rc = main(
            [
                "train",
                str(config),
                "--out",
                str(run),
                "--max-steps",
                "5",
                "--config",
                str(over),
                "--quiet",
            ]
        )
    finally:
        torch.set_num_threads(threads)
    assert rc == 0
    stages = load_stages(config)
    dirs = stage_dirs([s.name for s in stages], run)
    for i, (stage, where) in enumerate(zip(stages, dirs)):
        summary = json.loads((where / "summary.json").read_text())
        assert summary["steps"] == 5, (stage.name, summary["steps"])
        assert (where / "checkpoint.pt").is_file() and (where / "best.pt").is_file()
        init = summary["split"]["init_from"]
        if i:
            assert init == str(dirs[i - 1] / "checkpoint.pt")
        elif stage.config.optim.init_from:
            source = Path(init)
            assert source == resolve_init_source(stage.config.optim.init_from)
            assert source.is_relative_to(fresh_clone), f"{name} starts from {source}"
        else:
            assert init == ""
    written = json.loads((run / "config.json").read_text())
    assert written["sampler"] == json.loads(json.dumps(stages[-1].config.sampler.__dict__))


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "recipe.toml"
    p.write_text(text)
    return p


BASE = """
name = "r"
[model]
d_model = 32
[optim]
lr = 1e-3
init_from = "weights.pt"
"""


def test_stages_merge_over_the_shared_tables(tmp_path):
    from steptrack.export.config import load_config, load_stages

    p = _write(
        tmp_path,
        BASE
        + """
[[stage]]
name = "one"
[stage.optim]
max_steps = 7
[[stage]]
[stage.sampler]
rotate_deg = 90.0
[stage.optim]
lr = 5e-4
""",
    )
    one, two = load_stages(p, {"optim": {"batch_size": 3}})
    assert (one.name, two.name) == ("one", "stage2")
    assert (one.config.optim.max_steps, one.config.optim.lr) == (7, 1e-3)
    assert one.config.optim.init_from == str(tmp_path / "weights.pt")  # relative to the file
    assert (two.config.optim.lr, two.config.sampler.rotate_deg) == (5e-4, 90.0)
    assert two.config.optim.max_steps == 3000 and two.config.optim.init_from == ""
    assert one.config.optim.batch_size == two.config.optim.batch_size == 3
    assert one.config.model.d_model == two.config.model.d_model == 32
    from steptrack.errors import ConfigError

    with pytest.raises(ConfigError, match="load_stages"):
        load_config(p)
    plain = _write(tmp_path, BASE)
    (only,) = load_stages(plain)
    assert only.name == "r" and only.config == load_config(plain)


@pytest.mark.parametrize(
    "stages, match",
    [
        ('[[stage]]\n[[stage]]\n[stage.optim]\ninit_from = "x.pt"\n', "previous stage"),
        ('[[stage]]\nname = "a"\n[[stage]]\nname = "a"\n', "share a name"),
        ('[[stage]]\nname = "a b"\n', "must be a word"),
        ("[[stage]]\n[stage.optim]\nlrr = 1.0\n", "lrr"),
        ("stage = 3\n", "one or more"),
    ],
)
def test_bad_stages_are_config_errors(tmp_path, stages, match):
    from steptrack.errors import ConfigError
    from steptrack.export.config import load_stages

    text = (stages + BASE) if stages.startswith("stage =") else (BASE + stages)
    with pytest.raises(ConfigError, match=match):
        load_stages(_write(tmp_path, text))


def test_stages_chain_and_resume_skips_finished_ones(tmp_path, monkeypatch):
    from steptrack.export import train as train_mod
    from steptrack.export.config import load_stages

    p = _write(
        tmp_path, BASE + '[[stage]]\nname = "a"\n[[stage]]\nname = "b"\n[[stage]]\nname = "c"\n'
    )
    stages = load_stages(p)
    calls = []

    def fake_train(cfg, out, resume=False, summary_notes=(), **kw):
        calls.append((out, cfg.optim.init_from, resume, summary_notes[0], kw))
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text("{}")  # a finished stage
        return {"step": 1}

    monkeypatch.setattr(train_mod, "train", fake_train)
    run = tmp_path / "run"
    train_mod.train_stages(stages, run, max_steps=5, command="steptrack train x")
    a, b = run / "stages" / "a", run / "stages" / "b"
    assert [c[0] for c in calls] == [a, b, run]
    assert [c[1] for c in calls] == [
        str(tmp_path / "weights.pt"),
        str(a / "checkpoint.pt"),
        str(b / "checkpoint.pt"),
    ]
    assert calls[1][3] == "stage 2 of 3 (b) of a [[stage]] recipe"
    assert all(c[4] == {"max_steps": 5, "command": "steptrack train x"} for c in calls)
    (b / "summary.json").unlink()  # b was interrupted
    (run / "summary.json").unlink()
    calls.clear()
    train_mod.train_stages(stages, run, resume=True)
    assert [(c[0], c[2]) for c in calls] == [(b, True), (run, True)]
