"""``steptrack train``: train STEP on labelled data, resumable, with validation metrics.

Writes into RUN_DIR: split.json (train and test frames by source name), config.toml (the
full resolved config; ``steptrack train RUN_DIR/config.toml`` trains it again),
metrics.jsonl (a JSON object per logged step; validation rows carry PDJ@0.05, OKS and IoU
on samples of the test frames), checkpoint.pt (latest), best.pt (best validation score)
and summary.json (steps, wall time, timing probe, best and last validation). Checkpoints
are plain state dicts plus the config and the run's command and split
(:mod:`steptrack.export.checkpoint`); batches come from :mod:`steptrack.export.batches`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import re
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from steptrack.analysis.metrics import DEFAULT_OKS_SIGMA, oks, pdj
from steptrack.encoding import decode
from steptrack.errors import ConfigError, StepError
from steptrack.files.atomic import write_text
from steptrack.geometry import box_iou
from steptrack.labels.readers import PoseData, read_labels
from steptrack.labels.split import Split, SplitIndex, read_split, write_split

from .batches import Prefetcher, to_torch, validation_batches
from .checkpoint import init_weights, load_checkpoint, save_checkpoint
from .config import TrainConfig, config_to_dict, config_to_toml
from .fine_branch import freeze_box_path
from .frame_cache import FrameStore
from .losses import LossWeights, step_loss
from .network import StepNet
from .progress import Progress, summary_lines
from .sampler import SequenceSampler

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------ data
def native_bf16(device: torch.device) -> bool:
    """Whether bf16 autocast is native on ``device``: a CUDA GPU with bf16, or a CPU with
    AVX-512 BF16 / AMX. Elsewhere it is emulated, and the frozen trunk ran 8x slower under
    it than in fp32 (measured on an AVX2-only EPYC), so ``bf16_backbone`` is not applied."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    try:
        flags = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return False
    return bool(re.search(r"\b(avx512_bf16|amx_bf16)\b", flags))


def split_for(cfg: TrainConfig, data: PoseData, seed: int = 0) -> Split:
    """The train/test split of a config: its split.json, else its ``val_every`` or frame
    ranges (:func:`steptrack.export.autoconfig.split_from_rules`)."""
    from .autoconfig import split_from_rules

    if cfg.data.split:
        return read_split(cfg.data.split)
    split = split_from_rules(cfg, data, seed)
    if split is None:
        raise ConfigError("[data] needs split, val_every, or train_frames and val_frames")
    return split


def split_filters(cfg: TrainConfig, data: PoseData, split: Split | None = None):
    """(train filter, validation filter) over LabeledFrames; validation is the test side."""
    idx = SplitIndex(split if split is not None else split_for(cfg, data))
    return (
        (lambda lf: idx.side(lf.source, lf.frame_index) == "train"),
        (lambda lf: idx.side(lf.source, lf.frame_index) == "test"),
    )


def _video_span(data: PoseData, keep) -> tuple[int, int] | None:
    """[first, last + 1) of the video frames the split uses (None: nothing to decode)."""
    from steptrack.io.images import is_image

    frames = [lf.frame_index for lf in data.frames if not is_image(lf.source) and keep(lf)]
    return (min(frames), max(frames) + 1) if frames else None


def build_samplers(cfg: TrainConfig, split: Split | None = None, data: PoseData | None = None):
    """Train and validation samplers from the config's labels and split."""
    data = data if data is not None else read_labels(cfg.data.labels)
    if len(data.keypoint_names) != cfg.model.num_keypoints:
        raise ConfigError(
            f"[model] num_keypoints = {cfg.model.num_keypoints} but {cfg.data.labels} has "
            f"{len(data.keypoint_names)} keypoints"
        )
    split = split if split is not None else split_for(cfg, data)
    tr_f, va_f = split_filters(cfg, data, split)
    if not split.test:
        log.warning("the split has no test frames: validating on the training frames")
        va_f = tr_f
    span = _video_span(data, lambda lf: tr_f(lf) or va_f(lf))  # decode only what is used
    frames = FrameStore(cache_dir=cfg.data.cache_dir, frame_range=span)
    train_s = SequenceSampler(data, frames, cfg.sampler, frame_filter=tr_f, mode=cfg.data.mode)
    clean = dataclasses.replace(cfg.sampler, rig_prob=0.0)  # validate on the training rig
    val_s = SequenceSampler(data, frames, clean, frame_filter=va_f, mode=cfg.data.mode)
    return data, train_s, val_s


# ------------------------------------------------------------------ validation
@torch.no_grad()
def evaluate(
    net: StepNet, batches: list[dict], device, sigmas: np.ndarray, weights: LossWeights
) -> dict[str, Any]:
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
    return {
        "pdj05": float(np.nanmean(pdjs)),
        "oks": float(np.nanmean(okss)),
        "iou": float(np.mean(ious)),
        "val_loss": float(np.mean(losses)),
        "pdj05_per_keypoint": [round(float(h / n), 4) if n else None for h, n in zip(hits, seen)],
    }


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
    own = net.fine_blocks  # the keypoint branch's own trunk blocks, if it has them
    trunk = [*net.backbone.parameters(), *(own.parameters() if own is not None else ())]
    bb = [p for p in trunk if p.requires_grad]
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


def run_provenance(ckpt: dict, cfg: TrainConfig, data: PoseData) -> dict[str, Any]:
    """What a bundle records about its training run: the command, the split (compact, by
    source name) and the DLC pcutoff."""
    run = dict(ckpt.get("run") or {})
    out: dict[str, Any] = {"command": run.get("command", "")}
    if run.get("init_from"):
        out["init_from"] = run["init_from"]
    try:
        out["split"] = split_for(cfg, data).to_dict(compact=True)
    except (StepError, OSError) as e:
        log.warning("split not recorded in the bundle: %s", e)
    if cfg.data.pcutoff is not None:
        out["pcutoff"] = float(cfg.data.pcutoff)
    return out


def _append_jsonl(path: Path, row: dict) -> None:
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")


def _truncate_jsonl(path: Path, step: int) -> None:
    if not path.exists():
        return
    rows = [r for r in path.read_text().splitlines() if r.strip()]
    keep = [r for r in rows if json.loads(r).get("step", 0) <= step]
    path.write_text("".join(r + "\n" for r in keep))


def prepare_run(
    cfg: TrainConfig, out: Path, split: Split, command: str = "", summary: Sequence[str] = ()
) -> TrainConfig:
    """Write RUN/split.json and RUN/config.toml (the full config, loadable again); returns
    the config with ``data.split`` pointing at RUN/split.json."""
    out.mkdir(parents=True, exist_ok=True)
    write_split(split, out / "split.json")
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, split="split.json"))
    head = [
        "Written by steptrack train: the full resolved config of this run.",
        "Paths are relative to this file's folder; train it again with",
        "`steptrack train RUN/config.toml --out NEW_RUN`.",
    ]
    if command:
        head.append(f"command: {command}")
    head += list(summary)
    write_text(out / "config.toml", config_to_toml(cfg, "\n".join(head)))
    return dataclasses.replace(
        cfg, data=dataclasses.replace(cfg.data, split=str((out / "split.json").resolve()))
    )


def _sizes(data: PoseData, split: Split, train_s, val_s) -> dict[str, Any]:
    return {
        "labelled frames": len(data.frames),
        "train frames": len(split.train),
        "test frames": len(split.test),
        "train targets": len(train_s),
        "val targets": len(val_s),
    }


def train(
    cfg: TrainConfig,
    out: Path,
    max_steps: int | None = None,
    resume: bool = False,
    seed: int = 0,
    device: str = "auto",
    quiet: bool = False,
    split: Split | None = None,
    command: str = "",
    summary_notes: Sequence[str] = (),
    data: PoseData | None = None,
) -> dict[str, Any]:
    """Run (or continue) training; returns the last validation row.

    Writes RUN/split.json, RUN/config.toml, metrics.jsonl, checkpoint.pt, best.pt and, at
    the end, summary.json. ``cfg.optim.time_budget_s`` > 0 stops the run at that budget
    (best.pt kept); ``cfg.optim.init_from`` may be a checkpoint, run folder or bundle.
    """
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    if cfg.optim.threads:
        torch.set_num_threads(cfg.optim.threads)
    dev = pick_device(device)
    max_steps = max_steps if max_steps is not None else cfg.optim.max_steps
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    data = data if data is not None else read_labels(cfg.data.labels)
    split = split if split is not None else split_for(cfg, data, seed)
    cfg = prepare_run(cfg, out, split, command, summary_notes)
    data, train_s, val_s = build_samplers(cfg, split, data)
    sigmas = resolve_sigmas(cfg)
    net = StepNet(cfg.model).to(dev)
    ck = out / "checkpoint.pt"
    init_src = ""
    if cfg.optim.init_from and not (resume and ck.exists()):
        from .init_source import resolve_init_source

        init_src = str(resolve_init_source(cfg.optim.init_from))
        init_weights(net, init_src)
    if cfg.optim.train_keypoints_only:
        log.info("training the keypoint branch only: %d parameters", freeze_box_path(net))
    net.bf16_backbone = cfg.optim.bf16_backbone and native_bf16(dev)
    if cfg.optim.bf16_backbone and not net.bf16_backbone:
        log.info("bf16 trunk off: %s computes bf16 only by emulation (slower than fp32)", dev)
    opt = make_optimizer(net, cfg)
    step, best = 0, -1.0
    metrics = out / "metrics.jsonl"
    run_info = {
        "command": command,
        "split": str(out / "split.json"),
        "init_from": init_src,
        "split_rule": split.rule,
        "train_frames": len(split.train),
        "test_frames": len(split.test),
        "seed": seed,
    }
    if resume and ck.exists():
        state = load_checkpoint(ck)
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step, best = int(state["step"]), float(state["best"])
        seed = int(state.get("seed", seed))  # the batches of a step depend on the run's seed
        rng.bit_generator.state = json.loads(state["rng"])
        torch.set_rng_state(state["torch_rng"])
        run_info = (
            {**state.get("run", {}), "resumed_with": command} if state.get("run") else run_info
        )
        _truncate_jsonl(metrics, step)
        log.info("resumed from %s at step %d", ck, step)
    elif not resume and metrics.exists():
        metrics.unlink()
    (out / "config.json").write_text(json.dumps(config_to_dict(cfg), indent=2))
    val = validation_batches(val_s, cfg.optim.val_samples, cfg.optim.batch_size)
    scale = cfg.model.crop_size / cfg.model.stride
    net.train()
    pre = Prefetcher(train_s, seed, step + 1, cfg.optim.batch_size, cfg.optim.photometric)
    prog = Progress(
        step, max_steps, _sizes(data, split, train_s, val_s), cfg.optim.time_budget_s, quiet, t0
    )
    last_val: dict[str, Any] = {}
    best_row: dict[str, Any] = {}
    validated_at = -1
    t_log, n_log = time.perf_counter(), 0

    def validate() -> None:
        nonlocal last_val, best, best_row, validated_at, t_log
        tv = time.perf_counter()
        last_val = {"step": step, "split": "val", **evaluate(net, val, dev, sigmas, cfg.loss)}
        _append_jsonl(metrics, last_val)
        score = (last_val["pdj05"] + last_val["oks"] + last_val["iou"]) / 3
        if score > best:
            best, best_row = score, last_val
            save_checkpoint(
                out / "best.pt", net, opt, step, cfg, best, rng, last_val, seed=seed, run=run_info
            )
        log.info(
            "step %d validation: PDJ@0.05 %.3f, OKS %.3f, IoU %.3f%s",
            step,
            last_val["pdj05"],
            last_val["oks"],
            last_val["iou"],
            " (best so far)" if best_row is last_val else "",
        )
        prog.validated(time.perf_counter() - tv)
        validated_at = step
        t_log = time.perf_counter()

    try:
        while step < max_steps:
            if prog.over_budget():
                log.info("time budget reached after step %d", step)
                break
            for g, base in zip(opt.param_groups, (cfg.optim.lr, cfg.optim.lr_backbone)):
                g["lr"] = base * lr_factor(step, cfg, prog.planned)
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
            prog.step_done(step, float(parts["loss"].detach()))
            if step % cfg.optim.log_every == 0 or step == max_steps:
                dt = time.perf_counter() - t_log
                row = {
                    "step": step,
                    **{k: float(v.detach()) for k, v in parts.items()},
                    "samples_per_s": n_log * cfg.optim.batch_size / dt,
                    "lr": opt.param_groups[0]["lr"],
                }
                _append_jsonl(metrics, row)
                t_log, n_log = time.perf_counter(), 0
            if step % cfg.optim.val_every == 0 or step == max_steps:
                validate()
            if step % cfg.optim.checkpoint_every == 0 or step == max_steps:
                save_checkpoint(ck, net, opt, step, cfg, best, rng, seed=seed, run=run_info)
        if step > prog.start and validated_at != step:  # stopped early: score the last weights
            validate()
            save_checkpoint(ck, net, opt, step, cfg, best, rng, seed=seed, run=run_info)
    finally:
        prog.close()
        pre.close()
    summary = {
        "steps": step,
        "wall_s": time.perf_counter() - t0,
        "s_per_step": prog.step_s if np.isfinite(prog.step_s) else None,
        "stopped_by_budget": prog.stopped_by_budget,
        "probe": prog.probe,
        "best": best_row or _best_from(out / "best.pt"),
        "last": last_val,
        "best_checkpoint": str(out / "best.pt"),
        "keypoints": list(data.keypoint_names),
        "split": run_info,
    }
    write_text(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    for line in summary_lines(summary, data.keypoint_names):
        log.info(line)
    return last_val


def _best_from(path: Path) -> dict[str, Any]:
    if not path.exists():
        return {}
    return dict(load_checkpoint(path).get("extra", {}))


def stage_dirs(names: Sequence[str], out: Path) -> list[Path]:
    """Where each stage of a recipe trains: the last in RUN itself (so ``steptrack export
    RUN`` takes the recipe's result), the others in RUN/stages/NAME."""
    return [out / "stages" / n for n in names[:-1]] + [out]


def train_stages(
    stages: Sequence[Any], out: Path, resume: bool = False, **kw: Any
) -> dict[str, Any]:
    """Train a recipe's stages (:func:`steptrack.export.config.load_stages`) in order; each
    stage after the first starts from the previous stage's last weights (its
    checkpoint.pt). ``--resume`` skips the stages that finished (their summary.json) and
    continues the first that did not. Returns the last stage's last validation row."""
    dirs = stage_dirs([s.name for s in stages], out)
    extra = tuple(kw.pop("summary_notes", ()))
    last: dict[str, Any] = {}
    for i, (stage, where) in enumerate(zip(stages, dirs)):
        cfg = stage.config
        if i:
            cfg = dataclasses.replace(
                cfg,
                optim=dataclasses.replace(cfg.optim, init_from=str(dirs[i - 1] / "checkpoint.pt")),
            )
        if resume and (where / "summary.json").is_file():
            log.info("stage %d/%d (%s) finished before: skipped", i + 1, len(stages), stage.name)
            continue
        log.info("stage %d/%d (%s) -> %s", i + 1, len(stages), stage.name, where)
        note = f"stage {i + 1} of {len(stages)} ({stage.name}) of a [[stage]] recipe"
        last = train(cfg, where, resume=resume, summary_notes=(note, *extra), **kw)
    return last
