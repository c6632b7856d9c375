"""Start narrower keypoint towers from a wider checkpoint's: keep each layer's strongest
channels (structured pruning), so a leaner student begins near its teacher (issue 22).

A tower is a run of Conv(no bias) -> BatchNorm -> ReLU blocks (``network._tower``),
optionally closed by a plain Conv with bias. Keeping output channels ``keep`` of block i
means slicing block i's conv rows and BatchNorm entries and block i+1's conv columns.
"""

from __future__ import annotations

import torch

#: Prefixes of the towers ``kp_tower_width`` narrows, in pruning order (omra_out reads
#: cat(omra_t1, omra_t2), so omra_t1 goes first).
KP_TOWERS = ("kp_loc", "omra_t1", "omra_out")


def channel_scores(
    gamma: torch.Tensor,
    beta: torch.Tensor,
    var: torch.Tensor,
    next_weight: torch.Tensor,
    eps: float = 1e-5,
) -> torch.Tensor:
    """Importance of a block's output channels: how far the BatchNorm can lift each above
    the ReLU (|gamma| / sigma, plus a positive beta) times the next conv's L1 use of it."""
    lift = gamma.abs() / torch.sqrt(var + eps) + beta.clamp(min=0)
    use = next_weight.abs().sum(dim=(0, 2, 3))
    return lift * use


def _blocks(state: dict, prefix: str) -> list[int]:
    """Indices of the conv layers of a tower in ``state`` (``prefix.<i>.weight``, 4-D)."""
    out = []
    for k, v in state.items():
        parts = k.split(".")
        if parts[0] == prefix and len(parts) == 3 and parts[2] == "weight" and v.dim() == 4:
            out.append(int(parts[1]))
    return sorted(out)


def narrowed_tower_sources(state: dict, own: dict) -> dict:
    """Tensors for ``own``'s kp towers where ``state`` holds the same towers wider.

    Blocks are pruned in order: a block's kept output channels are its top-scoring ones
    (:func:`channel_scores`), and the next conv keeps the matching input columns. OMRA's
    output tower reads cat(omra_t1, omra_t2): its input keeps omra_t1's kept channels and
    all of omra_t2's. Returns {} when the shapes already agree or the towers do not fit.
    """
    out: dict = {}
    kept_t1: torch.Tensor | None = None
    blocks = {p: _blocks(state, p) for p in KP_TOWERS}
    for prefix in KP_TOWERS:
        convs = blocks[prefix]
        if not convs or convs != _blocks(own, prefix):
            return {}
        if all(
            state[f"{prefix}.{i}.weight"].shape == own[f"{prefix}.{i}.weight"].shape for i in convs
        ):
            if prefix == "omra_t1":
                kept_t1 = torch.arange(state[f"{prefix}.{convs[-1]}.weight"].shape[0])
            continue
        cols: torch.Tensor | None = None  # input columns kept for the current conv
        if prefix == "omra_out":
            if kept_t1 is None:
                return {}
            wide_t1 = state[f"omra_t1.{blocks['omra_t1'][-1]}.weight"].shape[0]
            n_in = state[f"{prefix}.{convs[0]}.weight"].shape[1]
            cols = torch.cat([kept_t1, torch.arange(wide_t1, n_in)])
        for j, i in enumerate(convs):
            w = state[f"{prefix}.{i}.weight"]
            w = w if cols is None else w[:, cols]
            target = own[f"{prefix}.{i}.weight"].shape
            bn = f"{prefix}.{i + 1}"
            if f"{bn}.running_var" not in state:  # the closing conv (with bias): all rows
                if w.shape != target:
                    return {}
                out[f"{prefix}.{i}.weight"] = w.clone()
                if f"{prefix}.{i}.bias" in state:
                    out[f"{prefix}.{i}.bias"] = state[f"{prefix}.{i}.bias"].clone()
                cols = None
                continue
            if j + 1 < len(convs):
                nxt = state[f"{prefix}.{convs[j + 1]}.weight"]
            elif prefix == "omra_t1":
                nxt = state[f"omra_out.{blocks['omra_out'][0]}.weight"][:, : w.shape[0]]
            else:
                nxt = torch.ones(1, w.shape[0], 1, 1)
            score = channel_scores(
                state[f"{bn}.weight"], state[f"{bn}.bias"], state[f"{bn}.running_var"], nxt
            )
            keep = torch.sort(torch.topk(score, target[0]).indices).values
            out[f"{prefix}.{i}.weight"] = w[keep].clone()
            for name in ("weight", "bias", "running_mean", "running_var"):
                out[f"{bn}.{name}"] = state[f"{bn}.{name}"][keep].clone()
            if f"{bn}.num_batches_tracked" in state:
                out[f"{bn}.num_batches_tracked"] = state[f"{bn}.num_batches_tracked"].clone()
            cols = keep
        if prefix == "omra_t1":
            kept_t1 = cols
    return {k: v for k, v in out.items() if k in own and own[k].shape == v.shape}
