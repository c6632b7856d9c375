"""int8 static quantisation of a bundle's frame graph with onnxruntime's tools.

Calibration inputs are real: the fp32 tracker runs over labelled training frames and every
frame-graph call (crops + cache) is recorded. Weights are quantised per channel (int8),
activations to uint8 (the U8S8 form that AVX-512 VNNI runs fastest). The memory graph runs
only on memory updates and stays fp32. The result is added to model.json as precision
"int8"; the default precision is not changed here.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
from pathlib import Path

import numpy as np
from steptrack.files.atomic import write_text
from steptrack.geometry import xyxy_to_xywh
from steptrack.labels.readers import read_labels
from steptrack.model.bundle import load
from steptrack.model.spec import ModelSpec
from steptrack.tracking.tracker import Tracker
from tqdm import tqdm

from .frame_cache import FrameStore
from .sampler import SamplerConfig as _SC
from .sampler import instance_box

log = logging.getLogger(__name__)


def calibration_feeds(
    bundle_dir: Path,
    labels: str,
    frames: tuple[int, int] | None,
    max_calls: int = 64,
    seq_len: int = 16,
    quiet: bool = False,
    skip_every: int = 0,
) -> list[dict]:
    """Frame-graph inputs recorded while the fp32 tracker follows labelled targets."""
    bundle = load(bundle_dir)
    data = read_labels(labels)
    store = FrameStore()
    lfs = [
        lf
        for i, lf in enumerate(data.frames)
        if lf.instances
        and (frames is None or frames[0] <= lf.frame_index < frames[1])
        and not (skip_every and i % skip_every == 0)
    ]  # keep validation images out
    rng = np.random.default_rng(0)
    feeds: list[dict] = []
    tr = Tracker(bundle, threads=2)
    record = tr.runner.frame

    def frame_and_record(crops, cache):
        if any(np.any(v) for v in cache.values()):  # not the init pass with an empty cache
            feeds.append({"crop": crops.copy(), **{k: v.copy() for k, v in cache.items()}})
        return record(crops, cache)

    tr.runner.frame = frame_and_record  # type: ignore[method-assign]
    bar = tqdm(total=max_calls, desc="calibrate", disable=quiet)
    cfg = _SC()
    while len(feeds) < max_calls:
        start = lfs[int(rng.integers(len(lfs)))]
        found = [xyxy_to_xywh(instance_box(i, cfg)) for i in start.instances]
        boxes = np.array([b for b in found if np.all(np.isfinite(b))])
        if not len(boxes):
            continue
        tr.init(store.get(start.source, start.frame_index), boxes)
        for k in range(1, seq_len if data.is_video else 3):
            if len(feeds) >= max_calls:
                break
            idx = start.frame_index + k if data.is_video else start.frame_index
            tr.step(store.get(start.source, idx))
        bar.n = min(len(feeds), max_calls)
        bar.refresh()
    bar.close()
    return feeds[:max_calls]


class _Reader:
    """onnxruntime CalibrationDataReader over recorded feeds (one target row at a time)."""

    def __init__(self, feeds: list[dict]) -> None:
        rows = []
        for f in feeds:
            for i in range(len(f["crop"])):
                rows.append({k: v[i : i + 1] for k, v in f.items()})
        self.it = iter(rows)

    def get_next(self):
        return next(self.it, None)


def quantize_bundle(
    bundle_dir: Path,
    labels: str,
    frames: tuple[int, int] | None = None,
    calls: int = 64,
    quiet: bool = False,
    skip_every: int = 0,
    scope: str = "all",
) -> ModelSpec:
    """Write frame_int8.onnx beside frame.onnx and list precision 'int8' in model.json."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    bundle_dir = Path(bundle_dir)
    spec = ModelSpec.load(bundle_dir / "model.json")
    fp32 = bundle_dir / spec.files["fp32"]["frame"]
    feeds = calibration_feeds(bundle_dir, labels, frames, calls, quiet=quiet, skip_every=skip_every)
    with tempfile.TemporaryDirectory() as td:
        pre = Path(td) / "pre.onnx"
        quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=True)
        out = Path(td) / "frame_int8.onnx"
        nodes = None
        if scope == "backbone":  # the trunk only; heads and attention stay fp32
            import onnx

            nodes = [
                n.name
                for n in onnx.load(str(pre)).graph.node
                if n.name.startswith("/backbone/") and n.op_type == "Conv"
            ]
        quantize_static(
            str(pre),
            str(out),
            _Reader(feeds),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            op_types_to_quantize=["Conv", "MatMul", "Gemm"],
            nodes_to_quantize=nodes,
            calibrate_method=CalibrationMethod.MinMax,
            extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
        )
        out.replace(bundle_dir / "frame_int8.onnx")
    d = json.loads((bundle_dir / "model.json").read_text())
    d["files"]["int8"] = {"memory": spec.files["fp32"]["memory"], "frame": "frame_int8.onnx"}
    d.setdefault("provenance", {})["int8"] = {
        "calibration": {
            "labels": labels,
            "frames": frames,
            "skip_every": skip_every,
            "frame_graph_calls": len(feeds),
        },
        "scheme": "static QDQ, per-channel int8 weights, uint8 activations, MinMax; "
        + ("backbone convolutions only" if scope == "backbone" else "Conv/MatMul/Gemm")
        + "; memory graph fp32",
    }
    write_text(bundle_dir / "model.json", json.dumps(d, indent=2))
    return ModelSpec.from_dict(d)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="add an int8 frame graph to a bundle")
    p.add_argument("bundle_dir")
    p.add_argument("--labels", required=True, help="labels whose frames calibrate (training split)")
    p.add_argument("--frames", default=None, help="A:B video frame range for calibration")
    p.add_argument("--calls", type=int, default=64)
    p.add_argument(
        "--skip-every",
        type=int,
        default=0,
        help="image labels: leave out every n-th image (the validation split)",
    )
    p.add_argument(
        "--scope",
        choices=["all", "backbone"],
        default="all",
        help="quantise every Conv/MatMul/Gemm, or the backbone convolutions only",
    )
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    fr = None
    if a.frames:
        first, last = (int(v) for v in a.frames.split(":"))
        fr = (first, last)
    quantize_bundle(Path(a.bundle_dir), a.labels, fr, a.calls, a.quiet, a.skip_every, a.scope)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
