"""``steptrack train LABELS``: configs inferred from labels, recorded splits, time budget,
shipped configs from any folder, ``--init-from`` sources and ``export RUN``."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from .support import DATA, FLY_SLP, OPENFIELD, ROOT, TINY

torch = pytest.importorskip("torch")


def _tiny(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "tiny.toml"
    text = TINY + f'\n[data]\ncache_dir = "{(tmp_path / "cache").as_posix()}"\n' + extra
    p.write_text(text)
    return p


def _train(*argv: str) -> int:
    from steptrack.cli import main

    torch.set_num_threads(1)
    return main(["train", *map(str, argv), "--quiet"])


def _split(run: Path) -> dict:
    return json.loads((run / "split.json").read_text())


def test_dlc_project_end_to_end_without_toml(shared_data, tmp_path, monkeypatch):
    """Train from the DLC project folder, split recorded and disjoint, config.toml loads
    back and trains again from another folder on the same split; export RUN records it."""
    from steptrack.export.config import load_config

    run = tmp_path / "run"
    assert _train(OPENFIELD, "--out", run, "--config", _tiny(tmp_path), "--max-steps", 5) == 0
    sp = _split(run)
    train = {(e["source"], e["frame"]) for e in sp["train"]}
    test = {(e["source"], e["frame"]) for e in sp["test"]}
    assert sp["rule"] == "dlc_training_fraction" and sp["fraction"] == 0.95
    assert (len(train), len(test)) == (110, 6) and not train & test
    cfg = load_config(run / "config.toml")
    assert cfg.model.num_keypoints == 4 and cfg.data.mode == "synthetic"
    assert cfg.data.pcutoff == 0.4 and cfg.sampler.flip_prob == 0.5
    assert Path(cfg.data.split) == (run / "split.json").resolve()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 5 and summary["best"]["step"] == 5
    assert summary["probe"]["train frames"] == 110
    monkeypatch.chdir(tmp_path)  # the run's config.toml from elsewhere
    assert _train(run / "config.toml", "--out", "again", "--max-steps", 2) == 0
    assert _split(tmp_path / "again")["test"] == sp["test"]

    from steptrack.export.onnx_export import export_bundle

    spec = export_bundle(run, tmp_path / "bundle", quiet=True, verify_samples=1, with_weights=True)
    prov = spec.provenance
    assert prov["pcutoff"] == 0.4 and "steptrack train" in prov["command"]
    assert prov["split"]["sizes"] == {"train": 110, "test": 6}
    from steptrack.export.init_source import resolve_init_source

    assert resolve_init_source(str(tmp_path / "bundle")) == tmp_path / "bundle" / "reference.pt"


COCO = [
    "formats/ap10k/test_ap10k.json",
    "formats/animalpose/test_animalpose.json",
    "formats/crowdpose/test_crowdpose.json",
    "formats/macaque/test_macaque.json",
    "formats/posetrack18/annotations/val/009473_mpii_test.json",
]


@pytest.mark.parametrize("labels", ["flies"] + COCO)
def test_labels_train_five_steps(shared_data, tmp_path, labels):
    extra = ""
    if labels == "flies":  # a short stretch of the video: the tests train, not the bundle
        path = FLY_SLP
        extra = "train_frames = [0, 40]\nval_frames = [40, 50]\n"
    else:
        path = DATA / labels
    run = tmp_path / "run"
    assert _train(path, "--out", run, "--config", _tiny(tmp_path, extra), "--max-steps", 5) == 0
    rows = [json.loads(r) for r in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "loss" in r] == [1, 2, 3, 4, 5]
    sp = _split(run)
    assert sp["train"] and (run / "best.pt").is_file()
    if labels == "flies":
        assert {e["frame"] for e in sp["test"]} == set(range(40, 50))


def test_time_budget_stops_training(shared_data, tmp_path):
    run = tmp_path / "run"
    assert (
        _train(
            OPENFIELD,
            "--out",
            run,
            "--config",
            _tiny(tmp_path),
            "--max-steps",
            100000,
            "--time-budget",
            "6s",
        )
        == 0
    )
    s = json.loads((run / "summary.json").read_text())
    assert s["stopped_by_budget"] and 0 < s["steps"] < 100000
    assert s["wall_s"] < 60 and (run / "best.pt").is_file()
    assert s["best"]["step"] <= s["steps"]


def test_shipped_configs_find_their_files_from_any_folder(shared_data, tmp_path, monkeypatch):
    from steptrack.export.config import load_stages

    monkeypatch.chdir(tmp_path)
    configs = sorted((ROOT / "export" / "configs").glob("*.toml"))
    assert {c.stem for c in configs} >= {"flies", "flies_v2", "flies_v3", "openfield"}
    for path in configs:
        stages = load_stages(path)
        for i, stage in enumerate(stages):
            cfg = stage.config
            assert Path(cfg.data.labels).is_file(), cfg.data.labels
            if i:  # a later stage starts from the previous one's output, set by train_stages
                assert cfg.optim.init_from == ""
            elif cfg.optim.init_from:
                assert Path(cfg.optim.init_from).is_file(), cfg.optim.init_from


def test_init_from_sources(tmp_path):
    from steptrack.errors import BundleError, ConfigError
    from steptrack.export.init_source import resolve_init_source

    assert resolve_init_source("flies") == ROOT / "tests" / "assets" / "flies_reference.pt"
    with pytest.raises(BundleError, match="ONNX graphs only"):
        resolve_init_source("openfield")
    with pytest.raises(ConfigError):
        resolve_init_source(os.fspath(tmp_path / "nothing"))


def test_duration_parsing():
    from steptrack.export.progress import parse_duration

    assert parse_duration("45m") == 2700 and parse_duration("1h30m") == 5400
    assert parse_duration("90s") == 90 and parse_duration("2") == 120
    with pytest.raises(ValueError):
        parse_duration("soon")
