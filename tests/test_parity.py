"""The NumPy + onnxruntime tracker matches the PyTorch reference tracker on a real 100-frame
fly sequence with two targets, and the cached path equals a full recomputation.

The PyTorch side is stored: benchmarks/make_reference_outputs.py ran the TorchRunner over the
sequence and wrote tests/assets/flies_reference_outputs.npz. A short re-run of that script's
PyTorch path on the first frames keeps the stored file honest.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import steptrack
from steptrack.tracking.tracker import Tracker, TrackerConfig

from .support import FLY_VIDEO, ROOT, fly_boxes_xywh, read_frames

SCRIPT = ROOT / "benchmarks" / "make_reference_outputs.py"
FAST_FRAMES = 6  # init + 5 steps: through the first memory update (update interval 5)


def _script():
    spec = importlib.util.spec_from_file_location("make_reference_outputs", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def script():
    return _script()


@pytest.fixture(scope="module")
def reference(script):
    arrays, meta = script.load_reference()
    assert meta["checkpoint_sha256_16"] == script.sha256_16(script.CHECKPOINT), (
        "the stored outputs come from another checkpoint: rerun make_reference_outputs.py"
    )
    return arrays, meta


@pytest.fixture(scope="module")
def sequence(shared_data, fly_labels, reference):
    _, meta = reference
    assert meta["video"] == FLY_VIDEO.name
    boxes = fly_boxes_xywh(fly_labels, meta["start"])
    np.testing.assert_allclose(boxes, meta["init_boxes_xywh"])  # the reference's inputs
    return read_frames(FLY_VIDEO, meta["start"], meta["frames"]), boxes


@pytest.fixture(scope="module")
def ort_results(script, sequence):
    frames, boxes = sequence
    return script.track(Tracker(steptrack.load("flies"), threads=2), frames, boxes)


def test_onnx_matches_stored_pytorch_reference(reference, ort_results):
    ref, _ = reference
    o = ort_results
    assert o["boxes"].shape == ref["boxes"].shape
    assert np.abs(o["boxes"] - ref["boxes"]).max() < 0.5
    assert np.abs(o["keypoints"][..., :2] - ref["keypoints"][..., :2]).max() < 0.5
    assert np.abs(o["keypoints"][..., 2] - ref["keypoints"][..., 2]).max() < 1e-3
    assert np.abs(o["box_scores"] - ref["box_scores"]).max() < 1e-3
    np.testing.assert_array_equal(o["memory_updated"], ref["memory_updated"])
    np.testing.assert_array_equal(o["lost"], ref["lost"])
    assert ref["memory_updated"][1:].any(), "the sequence should exercise memory updates"


def test_reference_script_still_matches_pytorch(script, reference, sequence):
    """The stored outputs are what the script's TorchRunner path gives today (first frames)."""
    pytest.importorskip("torch")  # the [train] extra is part of the dev install
    ref, meta = reference
    frames, boxes = sequence
    runner = script.torch_runner(script.CHECKPOINT, threads=meta["threads"])
    now = script.track(Tracker(runner=runner), frames[:FAST_FRAMES], boxes)
    assert now["memory_updated"][1:].any(), "the fast check should include a memory update"
    for key in script.KEYS:
        want = ref[key][:FAST_FRAMES]
        if want.dtype == bool:
            np.testing.assert_array_equal(now[key], want, err_msg=key)
        else:
            np.testing.assert_allclose(now[key], want, rtol=0, atol=0.01, err_msg=key)
    np.testing.assert_allclose(now["box_scores"], ref["box_scores"][:FAST_FRAMES], atol=1e-4)
    np.testing.assert_allclose(
        now["keypoints"][..., 2], ref["keypoints"][:FAST_FRAMES, ..., 2], atol=1e-4
    )


def test_cached_equals_full_recompute(script, sequence, ort_results):
    frames, boxes = sequence
    bundle = steptrack.load("flies")
    cfg = TrackerConfig.from_spec(bundle.spec, full_recompute=True)
    full = script.track(Tracker(bundle, threads=2, config=cfg), frames, boxes)
    np.testing.assert_allclose(ort_results["boxes"], full["boxes"], atol=1e-3)
    np.testing.assert_allclose(ort_results["keypoints"], full["keypoints"], atol=1e-3)
    np.testing.assert_array_equal(ort_results["memory_updated"], full["memory_updated"])
