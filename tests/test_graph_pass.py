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
    cfg = NetConfig(
        num_keypoints=3,
        crop_size=64,
        stride=16,
        kp_stride=8,
        d_model=32,
        num_heads=4,
        num_layers=1,
        ffn_dim=64,
        tower_width=16,
        omra_map_width=8,
        gmsp_width=16,
        gmsp_upsample=2,
    )
    torch.manual_seed(0)
    net = _energize(StepNet(cfg, pretrained=False)).eval()
    fast = graph_equivalent(net)
    assert not any(isinstance(m, nn.ConvTranspose2d) and m.stride == (1, 1) for m in fast.modules())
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


def _legacy_heads() -> onnx.ModelProto:
    """_Heads as the legacy TorchScript exporter wrote it: each Reshape's shape computed
    by Shape -> Gather -> Unsqueeze -> Concat from the input (built by hand, so the test
    needs no deprecated exporter)."""
    from onnx import TensorProto, helper

    def const(name, values):
        return helper.make_tensor(name, TensorProto.INT64, [len(values)], values)

    nodes = [
        helper.make_node("Shape", ["x"], ["shape"]),
        helper.make_node("Gather", ["shape", "zero"], ["b"], axis=0),
        helper.make_node("Unsqueeze", ["b", "axes0"], ["b1"]),
        helper.make_node("Concat", ["b1", "c_hw"], ["shape1"], axis=0),
        helper.make_node("Reshape", ["x", "shape1"], ["flat"], name="reshape1"),
        helper.make_node("Transpose", ["flat"], ["y"], perm=[0, 2, 1]),
        helper.make_node("Transpose", ["y"], ["yt"], perm=[0, 2, 1]),
        helper.make_node("MatMul", ["y", "yt"], ["gram"]),
        helper.make_node("Concat", ["b1", "h_w_hw"], ["shape2"], axis=0),
        helper.make_node("Reshape", ["gram", "shape2"], ["maps"], name="reshape2"),
        helper.make_node("ReduceSum", ["maps", "last"], ["out"], keepdims=0),
    ]
    inits = [
        helper.make_tensor("zero", TensorProto.INT64, [], [0]),
        const("axes0", [0]),
        const("c_hw", [3, 20]),
        const("h_w_hw", [4, 5, 20]),
        const("last", [-1]),
    ]
    graph = helper.make_graph(
        nodes,
        "heads",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 3, 4, 5])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, ["n", 4, 5])],
        inits,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def test_static_reshapes_keep_outputs_at_every_batch_size():
    before = _legacy_heads()
    onnx.checker.check_model(before)
    after, n = static_reshapes(before)
    onnx.checker.check_model(after)
    assert n == 2
    ops = [node.op_type for node in after.graph.node]
    assert "Shape" not in ops and len(ops) < len(before.graph.node)
    a = ort.InferenceSession(before.SerializeToString(), providers=["CPUExecutionProvider"])
    b = ort.InferenceSession(after.SerializeToString(), providers=["CPUExecutionProvider"])
    for batch in (1, 2, 5):
        x = np.random.default_rng(batch).normal(size=(batch, 3, 4, 5)).astype(np.float32)
        got = b.run(None, {"x": x})[0]
        np.testing.assert_array_equal(got, a.run(None, {"x": x})[0])
        np.testing.assert_allclose(got, _Heads()(torch.from_numpy(x)).numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.filterwarnings("ignore:.*LeafSpec.*:FutureWarning")  # torch.export's own pytree
def test_torch_export_writes_constant_reshapes():
    """The torch.export-based exporter already gives batch-only-dynamic Reshapes constant
    shapes: static_reshapes has nothing left to rewrite in its graphs."""
    program = torch.onnx.export(
        _Heads().eval(),
        (torch.randn(2, 3, 4, 5),),
        None,
        input_names=["x"],
        output_names=["y"],
        dynamic_shapes=({0: torch.export.Dim("n")},),
        opset_version=18,
        dynamo=True,
        verbose=False,
    )
    model = program.model_proto
    assert "Shape" not in [node.op_type for node in model.graph.node]
    after, n = static_reshapes(model)
    assert n == 0 and len(after.graph.node) == len(model.graph.node)


def _small_net() -> StepNet:
    cfg = NetConfig(
        num_keypoints=3,
        crop_size=64,
        stride=16,
        kp_stride=8,
        d_model=32,
        num_heads=4,
        num_layers=1,
        ffn_dim=64,
        tower_width=16,
        omra_map_width=8,
        gmsp_width=16,
        gmsp_upsample=2,
    )
    torch.manual_seed(0)
    return _energize(StepNet(cfg, pretrained=False)).eval()


@pytest.mark.parametrize("legacy", [False, True], ids=["torch.export", "legacy"])
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # only the legacy exporter warns
def test_both_exporters_write_the_bundle_graphs(tmp_path, legacy):
    """Both graphs, from either exporter: the bundle's input and output names, the batch
    (targets) axis dynamic, outputs equal to PyTorch at 1 and 3 targets."""
    from steptrack.export.onnx_export import FRAME_OUTPUTS, MEMORY_INPUTS, _export_graphs

    net = _small_net()
    _export_graphs(net, tmp_path, legacy=legacy)
    mem = ort.InferenceSession(str(tmp_path / "memory.onnx"), providers=["CPUExecutionProvider"])
    frame = ort.InferenceSession(str(tmp_path / "frame.onnx"), providers=["CPUExecutionProvider"])
    cache_names = ["mem_k", "mem_v", "weights"]
    assert [i.name for i in mem.get_inputs()] == MEMORY_INPUTS
    assert [o.name for o in mem.get_outputs()] == cache_names
    assert [i.name for i in frame.get_inputs()] == ["crop", *cache_names]
    assert [o.name for o in frame.get_outputs()] == FRAME_OUTPUTS
    for v in [*mem.get_inputs(), *mem.get_outputs(), *frame.get_inputs(), *frame.get_outputs()]:
        assert v.shape[0] == "targets" and all(isinstance(d, int) for d in v.shape[1:]), v
    for b in (1, 3):
        g = torch.Generator().manual_seed(b)
        feat = torch.randn(b, 2, 32, 4, 4, generator=g)
        bom, bgm = torch.rand(b, 2, 4, 4, 4, generator=g), torch.rand(b, 2, 4, 4, generator=g)
        crop = torch.randint(0, 255, (b, 64, 64, 3), generator=g).float()
        with torch.no_grad():
            cache = net.memory_forward(feat, bom, bgm)
            ref = net.frame_forward(crop, **cache)
        got_c = mem.run(
            None, {"mem_feat": feat.numpy(), "mem_bom": bom.numpy(), "mem_bgm": bgm.numpy()}
        )
        for name, got in zip(cache_names, got_c):
            np.testing.assert_allclose(got, cache[name].numpy(), atol=1e-4, rtol=1e-4, err_msg=name)
        got_f = frame.run(None, {"crop": crop.numpy(), **{k: v.numpy() for k, v in cache.items()}})
        for name, got in zip(FRAME_OUTPUTS, got_f):
            r = ref[name].numpy()
            np.testing.assert_allclose(
                got, r, atol=1e-4 * max(1.0, np.abs(r).max()), rtol=0, err_msg=name
            )
