"""``steptrack train``: train STEP on labelled data, resumable, with validation metrics.

Writes RUN_DIR/metrics.jsonl (a JSON object per logged step; validation rows carry
PDJ@0.05, OKS and IoU on held-out samples), RUN_DIR/checkpoint.pt (latest) and
RUN_DIR/best.pt (best validation score). Checkpoints are plain state dicts plus the config.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from steptrack.analysis.metrics import DEFAULT_OKS_SIGMA, oks, pdj
from steptrack.encoding import decode
from steptrack.errors import ConfigError, StepError
from steptrack.geometry import box_iou
from steptrack.io.labels import PoseData, read_labels
from tqdm import tqdm

from .config import TrainConfig, config_from_dict, config_to_dict
from .data import FrameStore, SequenceSampler
from .losses import LossWeights, step_loss
from .network import StepNet

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------ data
def _frame_ok(rng_: tuple[int, int] | None):
    if rng_ is None:
        return lambda lf: True
    a, b = rng_
    return lambda lf: a <= lf.frame_index < b


def split_filters(cfg: TrainConfig, data: PoseData):
    """(train filter, val filter) over LabeledFrames from the [data] section."""
    d = cfg.data
    if d.val_every:
        order = {(lf.source, lf.frame_index): i for i, lf in enumerate(data.frames)}

        def is_val(lf):
            return order[(lf.source, lf.frame_index)] % d.val_every == 0

        return (lambda lf: not is_val(lf)), is_val
    if d.train_frames is None or d.val_frames is None:
        raise ConfigError("[data] needs train_frames and val_frames, or val_every")
    return _frame_ok(d.train_frames), _frame_ok(d.val_frames)


def build_samplers(cfg: TrainConfig):
    """Train and validation samplers from the config's labels."""
    data = read_labels(cfg.data.labels)
    if len(data.keypoint_names) != cfg.model.num_keypoints:
        raise ConfigError(
            f"[model] num_keypoints = {cfg.model.num_keypoints} but {cfg.data.labels} has "
            f"{len(data.keypoint_names)} keypoints"
        )
    d = cfg.data
    span = None  # decode only the video frames the splits use
    if d.train_frames is not None and d.val_frames is not None:
        span = (min(d.train_frames[0], d.val_frames[0]), max(d.train_frames[1], d.val_frames[1]))
    frames = FrameStore(cache_dir=d.cache_dir, frame_range=span)
    tr_f, va_f = split_filters(cfg, data)
    train_s = SequenceSampler(data, frames, cfg.sampler, frame_filter=tr_f, mode=cfg.data.mode)
    val_s = SequenceSampler(data, frames, cfg.sampler, frame_filter=va_f, mode=cfg.data.mode)
    return data, train_s, val_s


def photometric(batch: dict, rng: np.random.Generator) -> None:
    """Random gain/bias per sample (same for its 3 crops), in place: lighting robustness."""
    b = batch["test_crop"].shape[0]
    gain = np.exp(rng.normal(0, 0.2, b)).astype(np.float32)
    bias = rng.normal(0, 8.0, b).astype(np.float32)
    for key, shape in (("mem_crops", (b, 1, 1, 1, 1)), ("test_crop", (b, 1, 1, 1))):
        x = batch[key].astype(np.float32) * gain.reshape(shape) + bias.reshape(shape)
        batch[key] = np.clip(x, 0, 255).astype(np.uint8)


def to_torch(batch: dict, device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in batch.items()}


def step_rng(seed: int, step: int) -> np.random.Generator:
    """The randomness of one training step: a function of (seed, step) only, so a resumed
    run draws exactly the batches an uninterrupted one would have drawn."""
    return np.random.default_rng([seed, step])


def make_batch(sampler, seed: int, step: int, batch_size: int, photo: bool) -> dict:
    """The training batch of ``step`` (1-based)."""
    rng = step_rng(seed, step)
    batch = sampler.sample_batch(rng, batch_size)
    if photo:
        photometric(batch, rng)
    return batch


class Prefetcher:
    """Makes the batches of steps ``first, first + 1, ...`` in a background thread (OpenCV
    releases the GIL); each batch depends only on (seed, step), never on how far ahead the
    thread ran."""

    def __init__(self, sampler, seed: int, first: int, batch_size: int, photo: bool,
                 depth: int = 3) -> None:
        self.q: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()

        def work():
            step = first
            while not self._stop.is_set():
                batch = make_batch(sampler, seed, step, batch_size, photo)
                step += 1
                while not self._stop.is_set():
                    try:
                        self.q.put(batch, timeout=0.2)
                        break
                    except queue.Full:
                        continue

        self.t = threading.Thread(target=work, daemon=True)
        self.t.start()

    def get(self) -> dict:
        return self.q.get()

    def close(self) -> None:
        self._stop.set()
        self.t.join(timeout=5)


# ------------------------------------------------------------------ validation
def validation_batches(sampler, n: int, batch_size: int, seed: int = 12345) -> list[dict]:
    """A fixed set of validation samples (same seed every time, so scores are comparable)."""
    rng = np.random.default_rng(seed)
    out, left = [], n
    while left > 0:
        k = min(batch_size, left)
        out.append(sampler.sample_batch(rng, k))
        left -= k
    return out


@torch.no_grad()
def evaluate(net: StepNet, batches: list[dict], device, sigmas: np.ndarray,
             weights: LossWeights) -> dict[str, float]:
    """PDJ@0.05, OKS and IoU of decoded test-frame predictions (crop space) on fixed samples."""
    net.eval()
    bf16, net.bf16_backbone = net.bf16_backbone, False  # validate as exported: fp32
    s, st = net.cfg.crop_size, net.cfg.stride
    pdjs, okss, ious, losses = [], [], [], []
    hits = np.zeros(net.cfg.num_keypoints)
    seen = np.zeros(net.cfg.num_keypoints)
    for b in batches:
        tb = to_torch(b, device)
        out = net(tb["mem_crops"], tb["mem_bom"], tb["mem_bgm"], tb["test_crop"])
        losses.append(float(step_loss(out, tb, s / st, weights)["loss"]))
        o = {k: v.float().cpu().numpy() for k, v in out.items()}
        for i in range(len(b["test_box"])):
            dec = decode(o["bgm"][i], o["ltrb"][i], o["kgm"][i], o["kom"][i], st, s)
            gt = b["test_kps"][i].astype(np.float64).copy()
            gt[~b["test_vis"][i]] = np.nan
            box = b["test_box"][i].astype(np.float64)
            area = float((box[2] - box[0]) * (box[3] - box[1]))
            if np.isfinite(gt).any():
                pdjs.append(pdj(dec.keypoints[None, :, :2], gt[None], box[None], 0.05))
                err = np.linalg.norm(dec.keypoints[:, :2] - gt, axis=1)
                ok = np.isfinite(err)
                diag = float(np.hypot(box[2] - box[0], box[3] - box[1]))
                seen += ok
                hits += ok & (np.where(ok, err, np.inf) <= 0.05 * diag)
                okss.append(oks(dec.keypoints[None, :, :2], gt[None], np.array([area]), sigmas))
            ious.append(float(box_iou(dec.box_xyxy, box)))
    net.train()
    net.bf16_backbone = bf16
    return {"pdj05": float(np.nanmean(pdjs)), "oks": float(np.nanmean(okss)),
            "iou": float(np.mean(ious)), "val_loss": float(np.mean(losses)),
            "pdj05_per_keypoint": [round(float(h / n), 4) if n else None
                                   for h, n in zip(hits, seen)]}


def resolve_sigmas(cfg: TrainConfig) -> np.ndarray:
    k = cfg.model.num_keypoints
    if cfg.data.oks_sigmas:
        if len(cfg.data.oks_sigmas) != k:
            raise ConfigError("[data] oks_sigmas must have one value per keypoint")
        return np.asarray(cfg.data.oks_sigmas, dtype=np.float64)
    return np.full(k, DEFAULT_OKS_SIGMA)


# ----------------------------------------------------------------------- train
def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise StepError("--device cuda was asked for but no CUDA device is available")
    return torch.device(name)


def make_optimizer(net: StepNet, cfg: TrainConfig) -> torch.optim.Optimizer:
    bb = [p for p in net.backbone.parameters() if p.requires_grad]
    ids = {id(p) for p in bb}
    head = [p for p in net.parameters() if p.requires_grad and id(p) not in ids]
    groups = [{"params": head, "lr": cfg.optim.lr}]
    if bb:
        groups.append({"params": bb, "lr": cfg.optim.lr_backbone})
    return torch.optim.AdamW(groups, weight_decay=cfg.optim.weight_decay)


def lr_factor(step: int, cfg: TrainConfig, max_steps: int) -> float:
    o = cfg.optim
    warm = min(1.0, (step + 1) / max(1, o.warmup_steps))
    return warm * (0.1 if step >= o.decay_at * max_steps else 1.0)


def save_checkpoint(path: Path, net, opt, step: int, cfg: TrainConfig, best: float,
                    rng: np.random.Generator, extra: dict | None = None, seed: int = 0) -> None:
    """Plain state dicts + the config as a dict; written to a temp file then renamed."""
    state = {
        "model": net.state_dict(),
        "optimizer": opt.state_dict(),
        "step": step,
        "config": config_to_dict(cfg),
        "best": best,
        "rng": json.dumps(rng.bit_generator.state),
        "seed": seed,
        "torch_rng": torch.get_rng_state(),
        "extra": extra or {},
    }
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint without unpickling classes."""
    try:
        return torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise StepError(f"checkpoint not found: {path}") from None


def upgrade_state_dict(state: dict) -> dict:
    """Drop parameters older checkpoints had that never affected the outputs.

    Attention key biases (softmax-invariant) and the decoder's single-query self-attention
    q/k projections; removing them leaves every output unchanged.
    """
    return {k: v for k, v in state.items()
            if not (k.endswith(".k.bias") or ".self_attn.q." in k or ".self_attn.k." in k)}


def init_weights(net: StepNet, path: str | Path) -> dict[str, int]:
    """Start ``net`` from a checkpoint's weights: tensors of the same name and shape are
    copied, the rest (new layers, heads whose shape depends on the keypoint count) stay as
    initialised. Returns counts of copied and skipped tensors."""
    state = upgrade_state_dict(load_checkpoint(path)["model"])
    own = net.state_dict()
    take = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    net.load_state_dict(take, strict=False)
    counts = {"copied": len(take), "new": len(own) - len(take)}
    log.info("initialised from %s: %d tensors copied, %d new", path, *counts.values())
    return counts


def net_from_checkpoint(ckpt: dict) -> tuple[StepNet, TrainConfig]:
    """Rebuild the network from a checkpoint (full, or compact without the frozen trunk)."""
    cfg = config_from_dict(ckpt["config"])
    state = upgrade_state_dict(ckpt["model"])
    compact = not any(k.startswith("backbone.stem.") for k in state)
    net = StepNet(cfg.model, pretrained=compact)  # a compact one takes the PyPI trunk weights
    missing, unexpected = net.load_state_dict(state, strict=False)
    bad = [k for k in missing if not (compact and k.startswith("backbone."))] + list(unexpected)
    if bad:
        raise StepError(f"checkpoint does not match its config: {bad[:3]} ...")
    net.eval()
    return net, cfg


def compact_checkpoint(ckpt: dict) -> dict:
    """Config + weights without the frozen, pretrained trunk stages (they come from PyPI).

    Trunk stages from ``backbone_train_from`` on were trained and are kept. Small enough to
    keep as a test reference for the shipped bundle.
    """
    cfg = config_from_dict(ckpt["config"])
    if cfg.model.backbone != "lite0":
        raise StepError("only a pretrained Lite0 trunk can be left out of a checkpoint")
    first = cfg.model.backbone_train_from  # stage i: 0 = stem, i >= 1 = block i - 1
    kept = tuple(f"backbone.blocks.{b}." for b in range(max(first - 1, 0), 11))
    if first <= 0:
        kept += ("backbone.stem.",)
    model = {k: v for k, v in ckpt["model"].items()
             if not k.startswith("backbone.") or k.startswith(kept)}
    return {"config": ckpt["config"], "model": model, "step": ckpt["step"],
            "extra": ckpt.get("extra", {})}


def _append_jsonl(path: Path, row: dict) -> None:
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")


def _truncate_jsonl(path: Path, step: int) -> None:
    if not path.exists():
        return
    rows = [r for r in path.read_text().splitlines() if r.strip()]
    keep = [r for r in rows if json.loads(r).get("step", 0) <= step]
    path.write_text("".join(r + "\n" for r in keep))


def train(cfg: TrainConfig, out: Path, max_steps: int | None = None, resume: bool = False,
          seed: int = 0, device: str = "auto", quiet: bool = False) -> dict[str, Any]:
    """Run (or continue) training; returns the last validation row."""
    out.mkdir(parents=True, exist_ok=True)
    if cfg.optim.threads:
        torch.set_num_threads(cfg.optim.threads)
    dev = pick_device(device)
    max_steps = max_steps if max_steps is not None else cfg.optim.max_steps
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    data, train_s, val_s = build_samplers(cfg)
    sigmas = resolve_sigmas(cfg)
    net = StepNet(cfg.model).to(dev)
    if cfg.optim.init_from and not (resume and (out / "checkpoint.pt").exists()):
        init_weights(net, cfg.optim.init_from)
    net.bf16_backbone = cfg.optim.bf16_backbone
    opt = make_optimizer(net, cfg)
    step, best = 0, -1.0
    ck = out / "checkpoint.pt"
    metrics = out / "metrics.jsonl"
    if resume and ck.exists():
        state = load_checkpoint(ck)
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step, best = int(state["step"]), float(state["best"])
        seed = int(state.get("seed", seed))  # the batches of a step depend on the run's seed
        rng.bit_generator.state = json.loads(state["rng"])
        torch.set_rng_state(state["torch_rng"])
        _truncate_jsonl(metrics, step)
        log.info("resumed from %s at step %d", ck, step)
    elif not resume and metrics.exists():
        metrics.unlink()
    (out / "config.json").write_text(json.dumps(config_to_dict(cfg), indent=2))
    val = validation_batches(val_s, cfg.optim.val_samples, cfg.optim.batch_size)
    scale = cfg.model.crop_size / cfg.model.stride
    net.train()
    pre = Prefetcher(train_s, seed, step + 1, cfg.optim.batch_size, cfg.optim.photometric)
    bar = tqdm(total=max_steps, initial=step, disable=quiet, desc="train", unit="step",
               dynamic_ncols=True)
    last_val: dict[str, Any] = {}
    t_log, n_log = time.perf_counter(), 0
    try:
        while step < max_steps:
            for g, base in zip(opt.param_groups, (cfg.optim.lr, cfg.optim.lr_backbone)):
                g["lr"] = base * lr_factor(step, cfg, max_steps)
            batch = to_torch(pre.get(), dev)
            out_ = net(batch["mem_crops"], batch["mem_bom"], batch["mem_bgm"], batch["test_crop"])
            parts = step_loss(out_, batch, scale, cfg.loss)
            opt.zero_grad(set_to_none=True)
            parts["loss"].backward()
            if cfg.optim.grad_clip:
                torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.optim.grad_clip)
            opt.step()
            step += 1
            n_log += 1
            bar.update(1)
            if step % cfg.optim.log_every == 0 or step == max_steps:
                dt = time.perf_counter() - t_log
                row = {"step": step, **{k: float(v.detach()) for k, v in parts.items()},
                       "samples_per_s": n_log * cfg.optim.batch_size / dt,
                       "lr": opt.param_groups[0]["lr"]}
                _append_jsonl(metrics, row)
                bar.set_postfix(loss=f"{row['loss']:.3f}", sps=f"{row['samples_per_s']:.1f}")
                t_log, n_log = time.perf_counter(), 0
            if step % cfg.optim.val_every == 0 or step == max_steps:
                last_val = {"step": step, "split": "val", **evaluate(net, val, dev, sigmas, cfg.loss)}
                _append_jsonl(metrics, last_val)
                score = (last_val["pdj05"] + last_val["oks"] + last_val["iou"]) / 3
                if score > best:
                    best = score
                    save_checkpoint(out / "best.pt", net, opt, step, cfg, best, rng, last_val,
                                    seed=seed)
                log.info("step %d val %s", step, last_val)
                t_log = time.perf_counter()
            if step % cfg.optim.checkpoint_every == 0 or step == max_steps:
                save_checkpoint(ck, net, opt, step, cfg, best, rng, seed=seed)
    finally:
        bar.close()
        pre.close()
    return last_val
