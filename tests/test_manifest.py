"""Issue 13, defects 8 and 9: model.json is validated before it is trusted.

``steptrack.model.manifest`` checks values (types, ranges), keeps graph files inside the bundle
folder and checks the graphs' shapes against the manifest; bundle loading and the Tracker
use it, so a bad bundle is a one-line error before any output file exists.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from steptrack.errors import BundleError
from steptrack.model.bundle import models_dir
from steptrack.model.manifest import check_graphs, validate_manifest

from .support import FLY_VIDEO

FLIES = models_dir() / "flies"
OPENFIELD = models_dir() / "openfield"


def manifest(bundle: Path = FLIES) -> dict:
    return json.loads((bundle / "model.json").read_text())


@pytest.mark.parametrize("bundle", [FLIES, OPENFIELD], ids=["flies", "openfield"])
def test_shipped_bundles_pass(bundle):
    validate_manifest(manifest(bundle), bundle)


def _bad(d: dict, case: str, folder: Path) -> tuple[dict, str]:
    """Break ``d`` one way; the words the error must contain."""
    geo = d["geometry"] if "geometry" in d else d
    if case == "crop_size_0":
        geo["crop_size"] = 0
        return d, "crop_size must be an integer >= 1, got 0"
    if case == "crop_size_string":
        geo["crop_size"] = "224"
        return d, "crop_size must be an integer"
    if case == "crop_not_multiple_of_stride":
        geo["crop_size"] = 225
        return d, "not a multiple of stride"
    if case == "skeleton_with_a_string":
        d["skeleton"][0] = [0, "x"]
        return d, "skeleton[0] must be two keypoint indices"
    if case == "skeleton_out_of_range":
        d["skeleton"][0] = [0, 99]
        return d, "skeleton[0] must be two keypoint indices in 0..12"
    if case == "keypoints_not_a_list":
        d["keypoints"] = "head"
        return d, "keypoints must be a non-empty list"
    if case == "duplicate_keypoints":
        d["keypoints"][1] = d["keypoints"][0]
        return d, "duplicate names"
    if case == "oks_sigmas_length":
        d["oks_sigmas"] = d["oks_sigmas"][:3]
        return d, "one sigma per keypoint"
    if case == "tau_5":
        d["tau"] = 5
        return d, "tau must be between 0 and 1 (exclusive)"
    if case == "norm_std_0":
        d["norm_std"] = 0
        return d, "norm_std must be a finite number > 0"
    if case == "min_update_interval_bool":
        d["min_update_interval"] = True
        return d, "min_update_interval must be an integer"
    if case == "files_escape":  # enough ".." to reach the real /etc/passwd
        d["files"]["fp32"]["memory"] = "../" * len(folder.resolve().parts) + "etc/passwd"
        return d, "is not a file inside the bundle folder"
    if case == "files_absolute":
        d["files"]["fp32"]["memory"] = "/etc/passwd"
        return d, "is not a file inside the bundle folder"
    if case == "files_other_bundle":
        d["files"]["fp32"]["frame"] = "../openfield/frame.onnx"
        return d, "is not a file inside the bundle folder"
    if case == "files_symlink_out":
        (folder / "link.onnx").symlink_to(OPENFIELD / "frame.onnx")
        d["files"]["fp32"]["frame"] = "link.onnx"
        return d, "leads outside the bundle folder"
    if case == "files_missing":
        d["files"]["fp32"]["frame"] = "nothing.onnx"
        return d, "nothing.onnx is missing"
    if case == "default_precision_unknown":
        d["default_precision"] = "fp16"
        return d, "'fp16' is not one of files' precisions"
    raise AssertionError(case)


BAD_CASES = [
    "crop_size_0", "crop_size_string", "crop_not_multiple_of_stride", "skeleton_with_a_string",
    "skeleton_out_of_range", "keypoints_not_a_list", "duplicate_keypoints", "oks_sigmas_length",
    "tau_5", "norm_std_0", "min_update_interval_bool", "files_escape", "files_absolute",
    "files_other_bundle", "files_symlink_out", "files_missing", "default_precision_unknown",
]  # fmt: skip


@pytest.fixture(scope="module")
def bundle_copy(tmp_path_factory) -> Path:
    """A copy of the flies bundle beside a copy of openfield (for '../openfield')."""
    root = tmp_path_factory.mktemp("bundles")
    for b in (FLIES, OPENFIELD):
        shutil.copytree(b, root / b.name)
    return root / "flies"


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_values_are_one_line_bundle_errors(case, tmp_path):
    folder = tmp_path / "b"
    folder.mkdir()
    for f in ("memory.onnx", "frame.onnx", "frame_int8.onnx"):
        (folder / f).write_bytes(b"x")
    d, words = _bad(manifest(), case, folder)
    with pytest.raises(BundleError) as e:
        validate_manifest(d, folder)
    msg = str(e.value)
    assert words in msg and "\n" not in msg, msg


class _Node:
    def __init__(self, name, shape):
        self.name, self.shape = name, shape


class _Graph:
    def __init__(self, inputs, outputs):
        self.i = [_Node(*a) for a in inputs]
        self.o = [_Node(*a) for a in outputs]

    def get_inputs(self):
        return self.i

    def get_outputs(self):
        return self.o


def _sessions(bundle: Path):
    import onnxruntime as ort

    return [ort.InferenceSession(str(bundle / f), providers=["CPUExecutionProvider"])
            for f in ("memory.onnx", "frame.onnx")]  # fmt: skip


@pytest.fixture(scope="module")
def flies_sessions():
    return _sessions(FLIES)


@pytest.fixture(scope="module")
def openfield_sessions():
    return _sessions(OPENFIELD)


def test_graph_shapes_of_the_shipped_bundle_pass(flies_sessions):
    from steptrack.model.bundle import load

    check_graphs(load("flies").spec, *flies_sessions)


def test_another_bundles_graphs_are_caught(openfield_sessions):
    from steptrack.model.bundle import load

    # openfield's graphs under the flies manifest: the first dimension that differs is named
    with pytest.raises(BundleError, match=r"'(crop|kgm)' has shape .*(crop_size|13 keypoints)"):
        check_graphs(load("flies").spec, *openfield_sessions)


@pytest.mark.parametrize(
    "change, words",
    [
        ({"crop_size": 256}, "'crop' has shape (?, {c}, {c}, 3), model.json (crop_size 256)"),
        ({"num_memory": 3}, "'mem_feat' has shape"),
        ({"keypoints": 12}, "'kgm' has shape (?, 13, {k}, {k}), model.json (12 keypoints)"),
    ],
)
def test_graph_shapes_against_the_manifest(change, words, flies_sessions):
    import dataclasses

    from steptrack.model.bundle import load

    spec = load("flies").spec
    g = spec.geometry  # the shipped graphs' own sizes
    words = words.format(c=g.crop_size, k=g.crop_size // g.kp_stride)
    if "keypoints" in change:
        spec = dataclasses.replace(spec, keypoints=spec.keypoints[: change["keypoints"]],
                                   oks_sigmas=(), skeleton=())  # fmt: skip
    elif "crop_size" in change:
        spec = dataclasses.replace(spec, geometry=dataclasses.replace(spec.geometry, crop_size=256))
    else:
        spec = dataclasses.replace(spec, **change)
    with pytest.raises(BundleError) as e:
        check_graphs(spec, *flies_sessions)
    assert words in str(e.value), str(e.value)


def test_frame_cache_inputs_must_come_from_the_memory_graph():
    from steptrack.model.bundle import load

    spec = load("flies").spec
    c = spec.geometry.crop_size
    h, f = c // spec.geometry.stride, c // spec.geometry.kp_stride  # box and keypoint grids
    mem = _Graph(
        [
            ("mem_feat", ["n", 2, 128, h, h]),
            ("mem_bom", ["n", 2, 4, h, h]),
            ("mem_bgm", ["n", 2, h, h]),
        ],
        [("weights", ["n", 16, 128])],
    )
    frame = _Graph([("crop", ["n", c, c, 3]), ("weights", ["n", 7, 128])],
                   [("feat", ["n", 128, h, h]), ("bgm", ["n", h, h]),
                    ("ltrb", ["n", 4, h, h]), ("kgm", ["n", 13, f, f]),
                    ("kom", ["n", 26, f, f])])  # fmt: skip
    with pytest.raises(BundleError, match="memory graph's 'weights' has shape"):
        check_graphs(spec, mem, frame)


# -- the command line: a bad bundle is one line, before any output exists --------------------


def _track_with(bundle: Path, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "steptrack.cli", "track", str(FLY_VIDEO), "--box", "600,200,120,90",
         "--max-frames", "3", "--model", str(bundle), "--out", "t.csv", "--quiet"],
        cwd=cwd, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


@pytest.mark.parametrize(
    "case, words",
    [
        ("files_escape", "is not a file inside the bundle folder"),
        ("files_other_bundle", "is not a file inside the bundle folder"),
        ("crop_size_0", "crop_size must be an integer >= 1"),
        ("skeleton_with_a_string", "skeleton[0] must be two keypoint indices"),
        ("keypoints_12", "12 keypoints"),
    ],
)
def test_cli_bad_bundle_is_one_line_and_leaves_nothing(case, words, bundle_copy, tmp_path,
                                                       shared_data):  # fmt: skip
    d = manifest(bundle_copy)
    if case == "keypoints_12":  # valid JSON, but the graphs make 13 keypoint maps
        d["keypoints"] = d["keypoints"][:12]
        d["oks_sigmas"] = d["oks_sigmas"][:12]
        d["skeleton"] = [e for e in d["skeleton"] if max(e) < 12]
        d["flip_pairs"] = [e for e in d.get("flip_pairs", []) if max(e) < 12]
    else:
        d, _ = _bad(d, case, bundle_copy)
    (bundle_copy / "model.json").write_text(json.dumps(d))
    try:
        r = _track_with(bundle_copy, tmp_path)
    finally:
        shutil.copy(FLIES / "model.json", bundle_copy / "model.json")
    lines = r.stderr.splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("steptrack: error: ") and words in lines[0], r.stderr
    assert "--resume" not in r.stderr
    assert list(tmp_path.iterdir()) == []
