"""Training throughput of a config on this CPU: samples/s (forward + backward + step), and
where the time goes (torch.profiler, top operators), for the frozen trunk in fp32 and bf16.

    python benchmarks/train_speed.py [--config export/configs/flies.toml] [--steps 8]
                                     [--threads 1] [--json OUT]
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch
from _common import parser, write_json
from steptrack.export.batches import to_torch
from steptrack.export.config import load_stages
from steptrack.export.losses import step_loss
from steptrack.export.network import StepNet
from steptrack.export.train import build_samplers, make_optimizer


def timed_steps(net, opt, batches, cfg, steps: int) -> list[float]:
    scale = cfg.model.crop_size / cfg.model.stride
    times = []
    for i in range(steps):
        b = batches[i % len(batches)]
        t = time.perf_counter()
        out = net(b["mem_crops"], b["mem_bom"], b["mem_bgm"], b["test_crop"])
        loss = step_loss(out, b, scale, cfg.loss)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    return times


def main(argv=None) -> int:
    p = parser(__doc__)
    p.add_argument("--config", default="export/configs/flies.toml")
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    cfg = load_stages(a.config)[-1].config  # a recipe's last stage
    _, train_s, _ = build_samplers(cfg)
    rng = np.random.default_rng(0)
    bs = cfg.optim.batch_size
    t = time.perf_counter()
    batches = [to_torch(train_s.sample_batch(rng, bs), torch.device("cpu")) for _ in range(3)]
    sample_ms = 1000 * (time.perf_counter() - t) / (3 * bs)
    report = {
        "config": a.config,
        "batch_size": bs,
        "threads": a.threads,
        "sampler_ms_per_sample": sample_ms,
        "variants": {},
    }
    for name, bf16 in (("fp32", False), ("bf16_trunk", True)):
        torch.manual_seed(0)
        net = StepNet(cfg.model).train()
        net.bf16_backbone = bf16
        opt = make_optimizer(net, cfg)
        timed_steps(net, opt, batches, cfg, 2)  # warm-up
        ts = timed_steps(net, opt, batches, cfg, a.steps)
        med = statistics.median(ts)
        report["variants"][name] = {
            "s_per_step": med,
            "s_per_sample": med / bs,
            "samples_per_s": bs / med,
        }
        print(
            f"{name}: {med / bs:.3f} s per sample ({bs / med:.1f} samples/s), batch {bs}, "
            f"{a.threads} thread(s)"
        )
    # Where the time goes, for the configured variant.
    net = StepNet(cfg.model).train()
    net.bf16_backbone = cfg.optim.bf16_backbone
    opt = make_optimizer(net, cfg)
    timed_steps(net, opt, batches, cfg, 1)
    with torch.profiler.profile(
        activities=[torch.profiler.ProfilerActivity.CPU], record_shapes=False
    ) as prof:
        timed_steps(net, opt, batches, cfg, 2)
    table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15)
    print(table)
    total = sum(e.self_cpu_time_total for e in prof.key_averages())
    report["profile_top"] = [
        {
            "op": e.key,
            "self_ms_per_step": e.self_cpu_time_total / 2000,
            "share": e.self_cpu_time_total / total,
        }
        for e in sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:15]
    ]
    # Trunk vs the rest: time the frozen trunk's forward alone on this batch's crops.
    b = batches[0]
    crops = torch.cat([b["mem_crops"].flatten(0, 1), b["test_crop"]])
    with torch.no_grad():
        net.features(crops)
        t = time.perf_counter()
        net.features(crops)
        trunk = time.perf_counter() - t
    report["trunk_forward_s_per_step"] = trunk
    print(f"trunk forward (no grad, {len(crops)} crops): {trunk:.3f} s per step")
    write_json(a.json, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
