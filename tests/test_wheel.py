"""The built wheel is complete and works on its own: no repository, no torch.

Builds the wheel with ``pip wheel . --no-deps`` (from a clean copy of the source tree, so a
stale ``build/`` in a working checkout can neither leak into the wheel nor be left behind),
checks its file list, installs it into a fresh venv without system site packages (pip pulls
numpy, onnxruntime, opencv-python-headless and tqdm; never torch) and runs that venv's
``steptrack track`` on 300 frames of the real fly video and its ``steptrack demo`` on the
sample clip inside the wheel.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from .support import FLY_VIDEO, ROOT, fly_boxes_xywh

pytestmark = pytest.mark.slow

FRAMES = 300
IDS = ("fly0", "fly1")
DEMO_CLIP = "steptrack/data/demo_flies.mp4"  # the one data file the wheel ships
# notes/CONTRACTS.md: base columns (decode_failed, reacquired always present), then <kp>_x,_y,_score
BASE_COLUMNS = [
    "frame",
    "target",
    "x1",
    "y1",
    "x2",
    "y2",
    "box_score",
    "lost",
    "memory_update",
    "decode_failed",
    "reacquired",
    "contested",
    "reused",
]
DATA_SUFFIXES = {
    ".mp4", ".avi", ".mov", ".slp", ".h5", ".hdf5", ".csv", ".pt", ".pth", ".ckpt",
    ".npy", ".npz", ".png", ".jpg", ".jpeg", ".jsonl", ".log", ".pkg",
}  # fmt: skip
# what a fresh checkout holds that is not source: never copied into the build tree
NOT_SOURCE = shutil.ignore_patterns(
    ".git", "build", "dist", "runs", "*.egg-info", "__pycache__", "*.pyc",
    ".pytest_cache", ".ruff_cache", ".benchmarks", ".venv", ".cache",
)  # fmt: skip


def _clean_env() -> dict[str, str]:
    """This environment minus anything that would let the venv see other packages."""
    env = dict(os.environ)
    for k in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV", "PYTHONUSERBASE"):
        env.pop(k, None)
    env["PYTHONNOUSERSITE"] = "1"
    return env


def _run(cmd: list, timeout: float, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, **kw
    )


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """``pip wheel . --no-deps -w DIR``: exactly one steptrack wheel."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=NOT_SOURCE, symlinks=True)
    out = tmp / "dist"
    t0 = time.perf_counter()
    r = _run(
        [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--quiet", "-w", out],
        timeout=600,
        cwd=src,
        env=_clean_env(),
    )
    print(f"pip wheel: {time.perf_counter() - t0:.1f} s")
    assert r.returncode == 0, r.stdout + r.stderr
    wheels = sorted(out.glob("*.whl"))
    assert len(wheels) == 1, wheels
    assert wheels[0].name.startswith("steptrack-"), wheels[0].name
    return wheels[0]


def test_wheel_contents(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    for need in (
        "steptrack/__init__.py",
        "steptrack/tracking/pipeline.py",
        "steptrack/cli/__init__.py",
        "steptrack/cli/__main__.py",
        "steptrack/cli/track.py",
        "steptrack/cli/demo.py",
        "steptrack/analysis/__init__.py",
        "steptrack/analysis/evaluation.py",
        "steptrack/analysis/metrics.py",
        "steptrack/io/__init__.py",
        "steptrack/io/overlay.py",
        DEMO_CLIP,
        "steptrack/data/demo_flies_boxes.json",
        "steptrack/data/README.md",
        "steptrack/models/__init__.py",
        "steptrack/models/flies/memory.onnx",
        "steptrack/models/flies/frame.onnx",
        "steptrack/models/flies/model.json",
        "steptrack/export/__init__.py",
        "steptrack/export/network.py",
        "steptrack/export/configs/flies.toml",
    ):
        assert need in names, f"{need} missing from {wheel.name}"
    assert any(n.endswith(".dist-info/entry_points.txt") for n in names)
    # only the package and its metadata: no tests, data, runs, benchmarks or examples
    tops = {n.split("/")[0] for n in names}
    assert tops == {"steptrack", f"{wheel.name.split('-py')[0]}.dist-info"}, tops
    assert not [n for n in names if n.startswith("tests/") or "/tests/" in n]
    data = [n for n in names if Path(n).suffix.lower() in DATA_SUFFIXES and n != DEMO_CLIP]
    assert not data, data
    clip = zipfile.ZipFile(wheel).getinfo(DEMO_CLIP)
    assert clip.file_size <= 3_000_000, clip.file_size
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    requires = [
        line for line in zipfile.ZipFile(wheel).read(meta).decode().splitlines()
        if line.startswith("Requires-Dist:") and "extra ==" not in line
    ]  # fmt: skip
    assert not [r for r in requires if "torch" in r], requires


def test_wheel_installs_and_tracks_without_torch(wheel, fly_labels, tmp_path):
    t_start = time.perf_counter()
    env = _clean_env()
    venv = tmp_path / "venv"
    r = _run([sys.executable, "-m", "venv", venv], timeout=300, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    bindir = venv / ("Scripts" if os.name == "nt" else "bin")
    py = bindir / ("python.exe" if os.name == "nt" else "python")

    t0 = time.perf_counter()
    r = _run([py, "-m", "pip", "install", "--quiet", wheel], timeout=1200, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    t_install = time.perf_counter() - t0

    # torch is neither installed nor importable in the venv
    r = _run([py, "-m", "pip", "show", "--quiet", "torch"], timeout=120, env=env)
    assert r.returncode != 0, "torch is installed in the wheel's venv:\n" + r.stdout
    r = _run([py, "-c", "import torch"], timeout=120, env=env, cwd=tmp_path)
    assert r.returncode != 0 and "ModuleNotFoundError" in r.stderr, r.stdout + r.stderr
    # steptrack comes from the venv, not from the checkout
    r = _run(
        [py, "-c", "import steptrack, sys; print(steptrack.__file__); print(sys.prefix)"],
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    where = Path(r.stdout.splitlines()[0]).resolve()
    assert venv.resolve() in where.parents, where

    boxes = fly_boxes_xywh(fly_labels, 0)
    boxes_file = tmp_path / "boxes.json"
    boxes_file.write_text(
        json.dumps(
            [{"id": i, "box": [float(v) for v in b], "frame": 0} for i, b in zip(IDS, boxes)]
        )
    )
    out = tmp_path / "tracks.csv"
    video = FLY_VIDEO.resolve()
    assert video.is_file(), video
    t0 = time.perf_counter()
    r = _run(
        [
            bindir / "steptrack", "track", video, "--boxes", boxes_file,
            "--max-frames", FRAMES, "--out", out, "--quiet",
        ],
        timeout=1200,
        env=env,
        cwd=tmp_path,
    )  # fmt: skip
    t_track = time.perf_counter() - t0
    assert r.returncode == 0, r.stdout + r.stderr
    print(
        f"venv + install {t_install:.1f} s, track {FRAMES} frames {t_track:.1f} s, "
        f"total {time.perf_counter() - t_start:.1f} s"
    )

    keypoints = json.loads((ROOT / "models" / "flies" / "model.json").read_text())["keypoints"]
    expected = BASE_COLUMNS + [f"{k}_{c}" for k in keypoints for c in ("x", "y", "score")]
    with open(out, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    assert rows[0] == expected
    data = rows[1:]
    assert len(data) == FRAMES * len(IDS)
    assert all(len(row) == len(expected) for row in data)
    assert [int(row[0]) for row in data] == [f for f in range(FRAMES) for _ in IDS]
    assert [row[1] for row in data] == list(IDS) * FRAMES
    assert not (tmp_path / "tracks.csv.partial").exists()

    # the sample clip comes from the installed package, not from the checkout
    demo = tmp_path / "demo"
    r = _run([bindir / "steptrack", "demo", "--out", demo, "--quiet"], timeout=600, env=env,
             cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    with open(demo / "demo.tracks.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    assert rows[0] == expected and len(rows) == 1 + 150 * len(IDS)
    assert (demo / "demo.overlay.mp4").stat().st_size > 0
