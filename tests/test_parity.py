"""Issue 3 acceptance: the NumPy + onnxruntime tracker matches the PyTorch reference tracker
on a real 100-frame fly sequence with two targets, and the cached path equals a full
recomputation."""

from __future__ import annotations

import numpy as np
import pytest
import steptrack
from steptrack.tracker import Tracker, TrackerConfig

from .support import FLY_VIDEO, ROOT, fly_boxes_xywh, read_frames

REFERENCE = ROOT / "tests" / "assets" / "flies_reference.pt"
START, N = 2400, 100


def _run(tracker: Tracker, frames, boxes):
    res = [tracker.init(frames[0], boxes, ids=["fly0", "fly1"])]
    res += [tracker.step(f) for f in frames[1:]]
    return res


def _arrays(results):
    boxes = np.array([[t.box_xyxy for t in r] for r in results])
    kps = np.array([[t.keypoints for t in r] for r in results])
    upd = np.array([[t.memory_updated for t in r] for r in results])
    return boxes, kps, upd


@pytest.fixture(scope="module")
def sequence(shared_data, fly_labels):
    return read_frames(FLY_VIDEO, START, N), fly_boxes_xywh(fly_labels, START)


@pytest.fixture(scope="module")
def ort_results(sequence):
    frames, boxes = sequence
    return _run(Tracker(steptrack.load("flies"), threads=2), frames, boxes)


def test_onnx_matches_pytorch_reference(sequence, ort_results):
    torch = pytest.importorskip("torch")  # the [train] extra is part of the dev install
    from steptrack.export.reference import TorchRunner
    from steptrack.export.train import net_from_checkpoint

    torch.set_num_threads(2)
    net, _ = net_from_checkpoint(torch.load(REFERENCE, map_location="cpu", weights_only=True))
    bundle = steptrack.load("flies")
    frames, boxes = sequence
    ref = _run(Tracker(runner=TorchRunner(net, bundle.spec)), frames, boxes)
    b_o, k_o, u_o = _arrays(ort_results)
    b_t, k_t, u_t = _arrays(ref)
    assert np.abs(b_o - b_t).max() < 0.5
    assert np.abs(k_o[..., :2] - k_t[..., :2]).max() < 0.5
    assert np.abs(k_o[..., 2] - k_t[..., 2]).max() < 1e-3
    np.testing.assert_array_equal(u_o, u_t)
    assert u_o[1:].any(), "the sequence should exercise memory updates"


def test_cached_equals_full_recompute(sequence, ort_results):
    frames, boxes = sequence
    bundle = steptrack.load("flies")
    full = _run(Tracker(bundle, threads=2, config=TrackerConfig(
        tau=bundle.spec.tau, min_update_interval=bundle.spec.min_update_interval,
        full_recompute=True)),
                frames, boxes)
    b_c, k_c, u_c = _arrays(ort_results)
    b_f, k_f, u_f = _arrays(full)
    np.testing.assert_allclose(b_c, b_f, atol=1e-3)
    np.testing.assert_allclose(k_c, k_f, atol=1e-3)
    np.testing.assert_array_equal(u_c, u_f)
