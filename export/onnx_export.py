"""``steptrack export``: a checkpoint -> a model bundle (memory.onnx, frame.onnx, model.json).

Export verifies itself: onnx.checker on both graphs, then onnxruntime vs PyTorch on real
crops from the checkpoint's validation data (or given crops); the maximum differences go
into model.json, and export fails when one exceeds the tolerance.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import logging
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from steptrack.errors import StepError
from steptrack.files.outputs import BUNDLE, check_special, claim_output
from steptrack.model.spec import CropGeometry, ModelSpec
from torch import nn
from tqdm import tqdm

from .augment import infer_flip_pairs
from .checkpoint import (
    compact_checkpoint,
    load_checkpoint,
    net_from_checkpoint,
    resolve_checkpoint,
)
from .config import TrainConfig
from .graph_pass import graph_equivalent, static_reshapes
from .network import StepNet
from .train import build_samplers, resolve_sigmas, run_provenance

log = logging.getLogger(__name__)

#: Largest |onnxruntime - PyTorch| accepted on any output map (maps are O(1) in size).
EXPORT_TOLERANCE = 1e-3
FRAME_OUTPUTS = ["bgm", "kgm", "ltrb", "kom", "feat"]
MEMORY_INPUTS = ["mem_feat", "mem_bom", "mem_bgm"]
#: ONNX opsets: the torch.export-based exporter's own (it writes 18 and converts no lower
#: without failing on Pad), and the legacy exporter's (what v6.1's graphs were written at).
OPSET = 18
LEGACY_OPSET = 17


class MemoryGraph(nn.Module):
    def __init__(self, net: StepNet) -> None:
        super().__init__()
        self.net = net
        self.names = ["mem_tok"] if net.cfg.encoder == "joint" else ["mem_k", "mem_v", "weights"]

    def forward(self, mem_feat, mem_bom, mem_bgm):
        out = self.net.memory_forward(mem_feat, mem_bom, mem_bgm)
        return tuple(out[n] for n in self.names)


class FrameGraph(nn.Module):
    def __init__(self, net: StepNet, cache_names: list[str]) -> None:
        super().__init__()
        self.net = net
        self.cache_names = cache_names

    def forward(self, crop, *cache):
        out = self.net.frame_forward(crop, **dict(zip(self.cache_names, cache)))
        return tuple(out[n] for n in FRAME_OUTPUTS)


def _export_graphs(net: StepNet, out: Path, opset: int | None = None, legacy: bool = False) -> None:
    """Write memory.onnx and frame.onnx for ``net`` (its graph-equivalent copy) into ``out``.

    ``legacy``: torch's TorchScript-based exporter (deprecated since torch 2.9, kept only to
    re-create bundles exported before the torch.export-based one, such as v6.1's graphs).
    """
    fast = graph_equivalent(net)
    if legacy:
        _export_both_legacy(fast, out, opset or LEGACY_OPSET)
    else:
        _export_both(fast, out, opset or OPSET)


def _examples(
    net: StepNet, n: int = 2
) -> tuple[MemoryGraph, tuple[torch.Tensor, ...], FrameGraph, tuple[torch.Tensor, ...]]:
    """Both graph modules and example inputs for ``n`` targets (torch.export needs 2 or
    more: it takes a size-1 dimension for a constant; the legacy tracer used 1)."""
    c = net.cfg
    hw, m, d = c.feature_size, c.num_memory, c.d_model
    mg = MemoryGraph(net).eval()
    mem_args = (torch.randn(n, m, d, hw, hw), torch.rand(n, m, 4, hw, hw), torch.rand(n, m, hw, hw))
    with torch.no_grad():
        cache = mg(*mem_args)
    fg = FrameGraph(net, mg.names).eval()
    # Crops arrive as float32 BGR pixel values (resampled in float, see geometry.warp_crop).
    crop = torch.randint(0, 255, (n, c.crop_size, c.crop_size, 3)).float()
    return mg, mem_args, fg, (crop, *cache)


def _export_both(net: StepNet, out: Path, opset: int) -> None:
    """torch.export-based export (``dynamo=True``): the batch axis of every input and
    output is the one dynamic dimension, named ``targets``."""
    mg, mem_args, fg, frame_args = _examples(net)
    targets = torch.export.Dim("targets")
    batch = {0: targets}
    graphs = [
        ("memory.onnx", mg, mem_args, MEMORY_INPUTS, mg.names, (batch,) * len(mem_args)),
        # FrameGraph.forward(crop, *cache): the cache tensors are one tuple argument
        (
            "frame.onnx",
            fg,
            frame_args,
            ["crop", *mg.names],
            FRAME_OUTPUTS,
            (batch, (batch,) * (len(frame_args) - 1)),
        ),
    ]
    registry_log = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registry_log.level
    for file, module, args, inputs, outputs, dynamic in graphs:
        with warnings.catch_warnings():
            # torch's own notes, nothing to act on: every input's batch axis is one Dim,
            # and torch.export's pytree uses a deprecated isinstance check of its own
            warnings.filterwarnings(
                "ignore", message=".*shares the same shape constraints", category=UserWarning
            )
            warnings.filterwarnings("ignore", message=".*LeafSpec", category=FutureWarning)
            registry_log.setLevel(logging.ERROR)  # "torchvision is not installed" x4
            try:
                program = torch.onnx.export(
                    module,
                    args,
                    None,
                    input_names=inputs,
                    output_names=outputs,
                    dynamic_shapes=dynamic,
                    opset_version=opset,
                    dynamo=True,
                    optimize=True,
                    verbose=False,
                )
            finally:
                registry_log.setLevel(level)
        assert program is not None  # f=None: the program is returned, nothing written
        _static_shapes(program.model_proto, out / file)


def _export_both_legacy(net: StepNet, out: Path, opset: int) -> None:
    """The TorchScript-based exporter (``dynamo=False``) with ``dynamic_axes``."""
    mg, mem_args, fg, frame_args = _examples(net, 1)
    graphs = [
        ("memory.onnx", mg, mem_args, MEMORY_INPUTS, mg.names),
        ("frame.onnx", fg, frame_args, ["crop", *mg.names], FRAME_OUTPUTS),
    ]
    for file, module, args, inputs, outputs in graphs:
        dyn = {n: {0: "targets"} for n in [*inputs, *outputs]}
        with warnings.catch_warnings():
            # torch notes at every strided Slice that it does not fold it; nothing to act on.
            warnings.filterwarnings(
                "ignore", message="Constant folding - Only steps=1", category=UserWarning
            )
            torch.onnx.export(
                module,
                args,
                str(out / file),
                opset_version=opset,
                input_names=inputs,
                output_names=outputs,
                dynamic_axes=dyn,
                dynamo=False,
                do_constant_folding=True,
            )
        _static_shapes(onnx.load(str(out / file)), out / file)


def _static_shapes(model: onnx.ModelProto, path: Path) -> None:
    """Write an exported graph to ``path`` after :func:`graph_pass.static_reshapes`."""
    model, n = static_reshapes(model)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    log.info("%s: %d reshapes made static", path.name, n)


def verify(bundle_dir: Path, net: StepNet, spec: ModelSpec, samples: list[dict]) -> dict[str, Any]:
    """onnx.checker + onnxruntime vs PyTorch on the given samples' crops (2 targets batched)."""
    from steptrack.model.bundle import Bundle
    from steptrack.model.session import OrtRunner

    from .reference import TorchRunner

    for g in ("memory.onnx", "frame.onnx"):
        onnx.checker.check_model(onnx.load(str(bundle_dir / g)))
    ort_r = OrtRunner(Bundle(bundle_dir, spec), threads=2)
    ref = TorchRunner(net, spec)
    worst: dict[str, float] = {}
    for s in samples:
        crops = np.ascontiguousarray(s["mem_crops"][:, 0], dtype=np.float32)  # one per target
        feats_t = ref.frame(crops, ref.zero_cache(len(crops)))["feat"]
        mem_feat = np.repeat(feats_t[:, None], spec.num_memory, axis=1).astype(np.float32)
        bom = np.ascontiguousarray(s["mem_bom"]).astype(np.float32)
        bgm = np.ascontiguousarray(s["mem_bgm"]).astype(np.float32)
        c_t, c_o = ref.memory(mem_feat, bom, bgm), ort_r.memory(mem_feat, bom, bgm)
        test = np.ascontiguousarray(s["test_crop"], dtype=np.float32)
        f_t, f_o = ref.frame(test, c_t), ort_r.frame(test, c_t)
        for k in c_t:
            worst[f"memory.{k}"] = max(
                worst.get(f"memory.{k}", 0.0), float(np.abs(c_t[k] - c_o[k]).max())
            )
        for k in f_t:
            worst[f"frame.{k}"] = max(
                worst.get(f"frame.{k}", 0.0), float(np.abs(f_t[k] - f_o[k]).max())
            )
    return {
        "max_abs_diff": max(worst.values()),
        "per_output": worst,
        "tolerance": EXPORT_TOLERANCE,
        "samples": int(sum(len(s["test_crop"]) for s in samples)),
    }


def spec_from(
    cfg: TrainConfig,
    name: str,
    keypoints,
    skeleton,
    sigmas,
    provenance,
    metrics,
    kp_decoder: str = "offset",
) -> ModelSpec:
    m, s = cfg.model, cfg.sampler
    geometry = CropGeometry(
        crop_size=m.crop_size,
        stride=m.stride,
        search_area_factor=s.search_area_factor,
        sigma_cells=s.sigma_cells,
        gmsp_upsample=m.gmsp_upsample,
        pad_frac=s.pad_frac,
        min_pad_px=s.min_pad_px,
        kp_stride=m.kp_stride,
        kp_decoder=kp_decoder,
    )
    return ModelSpec(
        name=name,
        keypoints=tuple(keypoints),
        skeleton=tuple(tuple(e) for e in skeleton),
        oks_sigmas=tuple(float(v) for v in sigmas),
        geometry=geometry,
        flip_pairs=infer_flip_pairs(keypoints),
        norm_mean=m.norm_mean,
        norm_std=m.norm_std,
        num_memory=m.num_memory,
        d_model=m.d_model,
        encoder=m.encoder,
        provenance=provenance,
        metrics=metrics,
    )


def _put_in_place(tmp: Path, bundle_dir: Path, replace: bool) -> None:
    """Rename the finished bundle into place; an old bundle (``replace``: claimed as one, a
    folder with model.json) is moved aside first and deleted only once the new one is in."""
    if not replace:
        check_special(bundle_dir, "bundle")
        if bundle_dir.exists() and any(bundle_dir.iterdir()):  # appeared while we worked
            raise StepError(f"{bundle_dir} appeared while exporting; the bundle is not written")
        tmp.rename(bundle_dir)  # a missing or empty folder
        return
    aside = Path(tempfile.mkdtemp(prefix=".export-old-", dir=bundle_dir.parent))
    aside.rmdir()
    bundle_dir.rename(aside)
    try:
        tmp.rename(bundle_dir)
    except OSError:
        aside.rename(bundle_dir)
        raise
    shutil.rmtree(aside, ignore_errors=True)


def export_bundle(
    checkpoint: str | Path,
    bundle_dir: Path,
    opset: int | None = None,
    name: str | None = None,
    quiet: bool = False,
    verify_samples: int = 4,
    min_update_interval: int = 1,
    kp_decoder: str = "offset",
    with_weights: bool = False,
    overwrite: bool = False,
    legacy_exporter: bool = False,
) -> ModelSpec:
    """Export, verify and write a bundle atomically (temp folder, then rename).

    ``checkpoint`` may be a run folder (its best.pt). ``with_weights`` also stores the
    compact PyTorch checkpoint as BUNDLE/reference.pt (``train --init-from BUNDLE``).
    ``bundle_dir`` must not exist (or be an empty folder); with ``overwrite`` it may be an
    existing bundle (a folder with model.json), replaced only once the new one is verified.
    ``opset`` None: the exporter's own (:data:`OPSET`, or :data:`LEGACY_OPSET` with
    ``legacy_exporter``, the deprecated TorchScript-based exporter; see :func:`_export_graphs`).

    Raises:
        OutputError: ``bundle_dir`` exists and may not be replaced (checked first).
        StepError: the checkpoint is unreadable or the export check fails.
    """
    bundle_dir = Path(bundle_dir)
    replace = claim_output(bundle_dir, BUNDLE, overwrite, "bundle")  # before any work
    checkpoint = resolve_checkpoint(checkpoint)
    ckpt = load_checkpoint(checkpoint, needs=("model", "config", "step"))
    net, cfg = net_from_checkpoint(ckpt)
    steps = tqdm(total=3, desc="export", disable=quiet)
    data, _, val_s = build_samplers(cfg)
    sha = hashlib.sha256(Path(checkpoint).read_bytes()).hexdigest()[:16]
    provenance = {
        "labels": cfg.data.labels,
        "train_frames": cfg.data.train_frames,
        "val_frames": cfg.data.val_frames,
        "val_every": cfg.data.val_every,
        "steps": int(ckpt["step"]),
        "checkpoint_sha256_16": sha,
        "exported": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "torch": torch.__version__,
        "onnx": onnx.__version__,
        "opset": opset or (LEGACY_OPSET if legacy_exporter else OPSET),
        "exporter": "torchscript" if legacy_exporter else "torch.export",
        "config": ckpt["config"],
        **run_provenance(ckpt, cfg, data),
    }
    if with_weights:
        provenance["reference"] = "reference.pt"
    spec = spec_from(
        cfg,
        name or cfg.name,
        data.keypoint_names,
        data.skeleton,
        resolve_sigmas(cfg),
        provenance,
        dict(ckpt.get("extra", {})),
        kp_decoder,
    )
    spec = dataclasses.replace(spec, min_update_interval=int(min_update_interval))
    bundle_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=bundle_dir.parent))
    try:
        _export_graphs(net, tmp, opset, legacy=legacy_exporter)
        if with_weights:
            torch.save(compact_checkpoint(ckpt), tmp / "reference.pt")
        steps.update(1)
        (tmp / "model.json").write_text(spec.to_json())
        rng = np.random.default_rng(7)
        samples = [val_s.sample_batch(rng, 2) for _ in range(verify_samples)]
        check = verify(tmp, net, spec, samples)
        steps.update(1)
        if check["max_abs_diff"] > EXPORT_TOLERANCE:
            raise StepError(
                f"export check failed: max |onnxruntime - torch| = "
                f"{check['max_abs_diff']:.2e} > {EXPORT_TOLERANCE:g}"
            )
        spec = dataclasses.replace(spec, export_check=check)
        (tmp / "model.json").write_text(spec.to_json())
        tmp.chmod(0o755)
        _put_in_place(tmp, bundle_dir, replace)
        steps.update(1)
    finally:
        steps.close()
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return spec
