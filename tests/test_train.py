"""Training on the real fly data: the CLI runs, the loss goes down, resume continues."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from .support import ROOT

torch = pytest.importorskip("torch")

# the v3 recipe trains the whole network from its first steps; the shipped v5 recipe
# (flies.toml) only refines the keypoint branch of an already trained one
FLIES_TOML = ROOT / "export" / "configs" / "flies_v3.toml"


def _small_config(tmp_path: Path, steps: int) -> Path:
    """The flies config on a short frame span, validating on a few samples."""
    text = FLIES_TOML.read_text()
    text = text.replace("train_frames = [0, 2400]", "train_frames = [0, 240]")
    text = text.replace("val_frames = [2400, 3000]", "val_frames = [240, 300]")
    text = text.replace(
        "[optim]", "[optim]\nwarmup_steps = 1\nlog_every = 1\ncheckpoint_every = 2\n"
    )
    text = text.replace("val_samples = 64", "val_samples = 8")
    text = "\n".join(
        x for x in text.splitlines() if not x.startswith(("init_from", "warmup_steps"))
    )
    # a tiny network: the tests exercise training, not the shipped size
    text = text.replace("d_model = 128", "d_model = 32").replace("ffn_dim = 256", "ffn_dim = 64")
    text = text.replace("lr = 2e-4", "lr = 2e-3")  # a tiny net from scratch learns fast
    text = text.replace("tower_width = 64", "tower_width = 16\nomra_map_width = 8\ngmsp_width = 16")
    text = text.replace(f"max_steps = {_steps(text)}", f"max_steps = {steps}")
    labels = (ROOT.parent / "shared/data/flies/20190128_113421.120s.predictions.slp").as_posix()
    text = text.replace(
        'labels = "../../../shared/data/flies/20190128_113421.120s.predictions.slp"',
        f'labels = "{labels}"\ncache_dir = "{(tmp_path / "cache").as_posix()}"',
    )
    p = tmp_path / "flies_small.toml"
    p.write_text(text)
    return p


def _steps(text: str) -> int:
    for line in text.splitlines():
        if line.startswith("max_steps"):
            return int(line.split("=")[1].split("#")[0])
    raise AssertionError("no max_steps")


def _rows(run: Path) -> list[dict]:
    return [json.loads(r) for r in (run / "metrics.jsonl").read_text().splitlines() if r]


def test_cli_train_five_steps(shared_data, tmp_path):
    cfg = _small_config(tmp_path, 5)
    run = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "steptrack.cli",
            "train",
            str(cfg),
            "--out",
            str(run),
            "--max-steps",
            "5",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    rows = _rows(run)
    assert [x["step"] for x in rows if "loss" in x] == [1, 2, 3, 4, 5]
    val = [x for x in rows if x.get("split") == "val"]
    assert val and {"pdj05", "oks", "iou"} <= set(val[-1])
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    assert state["step"] == 5 and (run / "best.pt").is_file()


def test_loss_goes_down_and_resume(shared_data, tmp_path):
    from steptrack.export.config import load_config
    from steptrack.export.train import train

    torch.set_num_threads(1)
    cfg = load_config(_small_config(tmp_path, 20))
    run = tmp_path / "run"
    train(cfg, run, max_steps=12, quiet=True)
    train(cfg, run, max_steps=20, resume=True, quiet=True)
    rows = [x for x in _rows(run) if "loss" in x]
    assert [x["step"] for x in rows] == list(range(1, 21))
    loss = np.array([x["loss"] for x in rows])
    assert loss[-5:].mean() < 0.7 * loss[:5].mean(), loss


def test_resume_is_deterministic(shared_data, tmp_path):
    """6 straight steps and 3 steps + resume to 6 give the same losses, step by step."""
    from steptrack.export.config import load_config
    from steptrack.export.train import train

    torch.set_num_threads(1)
    text = _small_config(tmp_path, 6).read_text().replace("[optim]", "[optim]\ndecay_at = 1.0")
    (tmp_path / "det.toml").write_text(text)
    cfg = load_config(tmp_path / "det.toml")
    train(cfg, tmp_path / "straight", max_steps=6, seed=3, quiet=True)
    train(cfg, tmp_path / "resumed", max_steps=3, seed=3, quiet=True)
    train(cfg, tmp_path / "resumed", max_steps=6, seed=99, resume=True, quiet=True)  # seed kept
    a = [x["loss"] for x in _rows(tmp_path / "straight") if "loss" in x]
    b = [x["loss"] for x in _rows(tmp_path / "resumed") if "loss" in x]
    assert len(a) == len(b) == 6
    np.testing.assert_allclose(b, a, rtol=1e-6)
    assert len(set(np.round(a, 6))) == 6  # the steps really differ


def test_init_from_copies_matching_weights(tmp_path):
    from steptrack.export.checkpoint import init_weights
    from steptrack.export.network import NetConfig, StepNet

    torch.manual_seed(0)
    small = dict(
        d_model=32,
        num_heads=4,
        ffn_dim=64,
        tower_width=16,
        omra_map_width=8,
        gmsp_width=16,
        crop_size=64,
    )
    src = StepNet(NetConfig(num_keypoints=3, **small), pretrained=False)
    torch.save({"model": src.state_dict()}, tmp_path / "src.pt")
    dst = StepNet(NetConfig(num_keypoints=5, kp_stride=8, **small), pretrained=False)
    counts = init_weights(dst, tmp_path / "src.pt")
    assert counts["copied"] > 0 and counts["new"] > 0
    torch.testing.assert_close(dst.proj[0].weight, src.proj[0].weight)
    torch.testing.assert_close(dst.encoder[0].attn.q.weight, src.encoder[0].attn.q.weight)
    assert dst.phi_kp.shape[0] == 5  # keypoint-count heads stay new
    assert hasattr(dst, "lateral")


def test_bad_config_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[model]\nnot_a_field = 3\n")
    r = subprocess.run(
        [sys.executable, "-m", "steptrack.cli", "train", str(bad), "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "not_a_field" in lines[0] and "Traceback" not in r.stderr
