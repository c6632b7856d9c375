"""The same computation in fewer or faster nodes, before and after tracing (issue 22).

Before: :func:`graph_equivalent` swaps layers for ones onnxruntime runs faster. After: the
tracer writes every ``reshape(b, ...)`` as a chain Shape -> Gather -> Unsqueeze -> Concat ->
Reshape, computed on every call although only the batch (targets) dimension is dynamic;
:func:`static_reshapes` gives a Reshape whose output shape inference shows as (targets,
static dims...) the constant shape (-1, static dims...) and drops the chain that fed it.
The torch.export-based exporter (the default since issue 31) already writes those constant
shapes; the pass then finds nothing to do and is kept for graphs of the legacy exporter.
"""

from __future__ import annotations

import copy
from typing import TypeVar

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn

ModuleT = TypeVar("ModuleT", bound=nn.Module)


def graph_equivalent(net: ModuleT) -> ModuleT:
    """A copy of ``net`` to trace, each stride-1 ConvTranspose2d replaced by the Conv2d that
    computes the same thing: onnxruntime ran GMSP's 3x3 one in about half the time as Conv."""
    net = copy.deepcopy(net).eval()
    for parent in list(net.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, nn.ConvTranspose2d):
                conv = _conv_for_transpose(child)
                if conv is not None:
                    setattr(parent, name, conv)
    return net


def _conv_for_transpose(t: nn.ConvTranspose2d) -> nn.Conv2d | None:
    """The Conv2d equal to a stride-1 ConvTranspose2d: kernel transposed and flipped,
    padding k - 1 - p. None for any other kind (strided, grouped, dilated)."""
    if isinstance(t.padding, str) or len(t.kernel_size) != 2:  # typed so; never for 2-D
        return None
    (kh, kw), (ph, pw) = t.kernel_size, t.padding
    if not (
        t.stride == (1, 1)
        and t.groups == 1
        and t.dilation == (1, 1)
        and t.output_padding == (0, 0)
        and ph <= kh - 1
        and pw <= kw - 1
    ):
        return None
    conv = nn.Conv2d(
        t.in_channels,
        t.out_channels,
        (kh, kw),
        padding=(kh - 1 - ph, kw - 1 - pw),
        bias=t.bias is not None,
    )
    with torch.no_grad():
        conv.weight.copy_(t.weight.transpose(0, 1).flip(2, 3))
        if t.bias is not None and conv.bias is not None:
            conv.bias.copy_(t.bias)
    return conv.eval()


def _dims(value_info: onnx.ValueInfoProto) -> list[int | str]:
    return [
        d.dim_param if d.dim_param else d.dim_value for d in value_info.type.tensor_type.shape.dim
    ]


def static_reshapes(model: onnx.ModelProto) -> tuple[onnx.ModelProto, int]:
    """``model`` with constant shapes for batch-only-dynamic Reshapes and dead nodes pruned.

    Returns the new model and how many Reshapes were rewritten.
    """
    from onnxruntime.tools.symbolic_shape_infer import SymbolicShapeInference

    inferred = SymbolicShapeInference.infer_shapes(model, auto_merge=True)
    shapes = {v.name: _dims(v) for v in [*inferred.graph.value_info, *inferred.graph.output]}
    out = onnx.ModelProto()
    out.CopyFrom(model)
    graph = out.graph
    consts = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    rewritten = 0
    for node in graph.node:
        if node.op_type != "Reshape" or node.output[0] not in shapes:
            continue
        dims = shapes[node.output[0]]
        if (
            not dims
            or not isinstance(dims[0], str)
            or not all(isinstance(d, int) and d > 0 for d in dims[1:])
        ):
            continue
        shape = np.array([-1, *dims[1:]], dtype=np.int64)
        old = consts.get(node.input[1])
        if old is not None and np.array_equal(old, shape):
            continue  # already the constant shape (the torch.export-based exporter's)
        name = f"{node.name or node.output[0]}_static_shape"
        graph.initializer.append(numpy_helper.from_array(shape, name))
        node.input[1] = name
        rewritten += 1
    _prune(graph)
    return out, rewritten


def _prune(graph: onnx.GraphProto) -> None:
    """Drop nodes whose outputs nothing reads, then initializers nothing reads."""
    needed = {o.name for o in graph.output}
    keep = []
    for node in reversed(list(graph.node)):
        if any(o in needed for o in node.output):
            keep.append(node)
            needed.update(node.input)
    keep.reverse()
    del graph.node[:]
    graph.node.extend(keep)
    inits = [i for i in graph.initializer if i.name in needed]
    del graph.initializer[:]
    graph.initializer.extend(inits)
