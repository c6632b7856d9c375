"""Export rewrites that must compute the same thing in less time (issue 22).

``graph_equivalent``: stride-1 ConvTranspose2d as Conv2d, checked against the PyTorch layer
itself. ``static_reshapes``: constant shapes for batch-only-dynamic Reshapes, checked by
running the graph before and after in onnxruntime at several batch sizes.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from steptrack.export.graph_pass import (  # noqa: E402
    _conv_for_transpose,
    graph_equivalent,
    static_reshapes,
)
from steptrack.export.network import NetConfig, StepNet  # noqa: E402
from torch import nn  # noqa: E402

from .test_network import _energize  # noqa: E402


@pytest.mark.parametrize("k, p", [(3, 1), (3, 0), (5, 2), (4, 1)])
def test_stride1_transpose_conv_equals_its_conv(k, p):
    torch.manual_seed(k * 10 + p)
    t = nn.ConvTranspose2d(6, 5, k, 1, p, bias=True)
    conv = _conv_for_transpose(t)
    assert isinstance(conv, nn.Conv2d)
    x = torch.randn(2, 6, 9, 11)
    with torch.no_grad():
        torch.testing.assert_close(conv(x), t(x), atol=1e-5, rtol=1e-5)


def test_other_transpose_convs_are_left_alone():
    assert _conv_for_transpose(nn.ConvTranspose2d(4, 4, 4, 2, 1)) is None  # stride 2
    assert _conv_for_transpose(nn.ConvTranspose2d(4, 4, 3, 1, 1, groups=2)) is None


def test_graph_equivalent_net_keeps_every_output():
    cfg = NetConfig(num_keypoints=3, crop_size=64, stride=16, kp_stride=8, d_model=32,
                    num_heads=4, num_layers=1, ffn_dim=64, tower_width=16, omra_map_width=8,
                    gmsp_width=16, gmsp_upsample=2)
    torch.manual_seed(0)
    net = _energize(StepNet(cfg, pretrained=False)).eval()
    fast = graph_equivalent(net)
    assert not any(isinstance(m, nn.ConvTranspose2d) and m.stride == (1, 1)
                   for m in fast.modules())
    assert any(isinstance(m, nn.ConvTranspose2d) for m in net.modules())  # the original kept
    crop = torch.randint(0, 255, (2, 64, 64, 3)).float()
    bom, bgm = torch.rand(2, 2, 4, 4, 4), torch.rand(2, 2, 4, 4)
    with torch.no_grad():
        x = net.features(crop)
        mem = torch.stack([x, x.flip(0)], 1)
        ref = net.frame_forward(crop, **net.memory_forward(mem, bom, bgm))
        got = fast.frame_forward(crop, **fast.memory_forward(mem, bom, bgm))
    for key in ("bgm", "kgm", "ltrb", "kom", "feat"):
        torch.testing.assert_close(got[key], ref[key], atol=1e-4, rtol=1e-4, msg=key)


class _Heads(nn.Module):
    """Reshapes of the traced kind: the batch read off the input's shape."""

    def forward(self, x):
        b, c, h, w = x.shape
        y = x.reshape(b, c, h * w).transpose(1, 2)
        return (y @ y.transpose(1, 2)).reshape(b, h, w, h * w).sum(-1)


def test_static_reshapes_keep_outputs_at_every_batch_size(tmp_path):
    path = tmp_path / "g.onnx"
    torch.onnx.export(_Heads(), (torch.randn(1, 3, 4, 5),), str(path), input_names=["x"],
                      output_names=["y"], dynamic_axes={"x": {0: "n"}, "y": {0: "n"}},
                      opset_version=17, dynamo=False)
    before = onnx.load(str(path))
    after, n = static_reshapes(before)
    onnx.checker.check_model(after)
    assert n == 2
    ops = [node.op_type for node in after.graph.node]
    assert "Shape" not in ops and len(ops) < len(before.graph.node)
    a = ort.InferenceSession(before.SerializeToString(), providers=["CPUExecutionProvider"])
    b = ort.InferenceSession(after.SerializeToString(), providers=["CPUExecutionProvider"])
    for batch in (1, 2, 5):
        x = np.random.default_rng(batch).normal(size=(batch, 3, 4, 5)).astype(np.float32)
        np.testing.assert_array_equal(b.run(None, {"x": x})[0], a.run(None, {"x": x})[0])
