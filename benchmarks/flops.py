"""FLOPs per call of an ONNX graph (Conv, ConvTranspose, MatMul, Gemm; 2 FLOPs per MAC).

    python benchmarks/flops.py models/flies/frame.onnx [--targets 1]

Shapes come from onnx shape inference with the batch (targets) dimension fixed; other ops
(norms, softmax, elementwise) are not counted, so this is a floor on the work done.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from _common import parser


def graph_flops(path: str | Path, targets: int = 1) -> dict[str, float]:
    """FLOPs by op type for one call with ``targets`` rows.

    Shapes are read off a real onnxruntime run (zeros in, every counted node's tensors
    exposed as outputs): static shape inference loses them behind the trunk's dynamic Pads.
    """
    import onnx
    import onnxruntime as ort

    model = onnx.load(str(path))
    counted = [
        n for n in model.graph.node if n.op_type in ("Conv", "ConvTranspose", "MatMul", "Gemm")
    ]
    inits = {i.name: list(i.dims) for i in model.graph.initializer}
    wanted = {t for n in counted for t in list(n.input[:2]) + [n.output[0]] if t not in inits}
    existing = {o.name for o in model.graph.output}
    for t in sorted(wanted - existing):
        model.graph.output.append(onnx.ValueInfoProto(name=t))
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    feeds = {}
    for i in sess.get_inputs():
        shape = [targets if not isinstance(d, int) else d for d in i.shape]
        dtype = np.uint8 if "uint8" in i.type else np.float32
        feeds[i.name] = np.zeros(shape, dtype)
    names = [o.name for o in sess.get_outputs()]
    shapes = {n: list(v.shape) for n, v in zip(names, sess.run(names, feeds))}
    shapes.update(inits)
    out: dict[str, float] = defaultdict(float)
    for node in counted:
        op = node.op_type
        x, w, y = (shapes.get(node.input[0]), shapes.get(node.input[1]), shapes.get(node.output[0]))
        if op == "Conv":  # each output element: Cin/groups * kh * kw MACs
            macs = np.prod(y) * np.prod(w[1:])
        elif op == "ConvTranspose":  # each input element scatters Cout/groups * kh * kw
            macs = np.prod(x) * np.prod(w[1:])
        else:
            k = x[-2] if (op == "Gemm" and _attr(node, "transA")) else x[-1]
            macs = np.prod(y) * k
        out[op] += 2.0 * float(macs)
    out["total"] = float(sum(out.values()))
    return dict(out)


def _attr(node, name: str) -> int:
    for a in node.attribute:
        if a.name == name:
            return int(a.i)
    return 0


def main(argv=None) -> int:
    p = parser(__doc__, json_out=False)
    p.add_argument("graph")
    p.add_argument("--targets", type=int, default=1)
    a = p.parse_args(argv)
    f = graph_flops(a.graph, a.targets)
    for k, v in sorted(f.items(), key=lambda kv: -kv[1]):
        print(f"{k:14s} {v / 1e9:8.3f} GFLOP")
    return 0


if __name__ == "__main__":
    sys.exit(main())
