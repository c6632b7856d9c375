"""Transformer pieces of the STEP model predictor: sine position encoding, attention with
cacheable memory keys/values, post-norm encoder and decoder layers."""

from __future__ import annotations

import math

import torch
from torch import nn


def sine_position_encoding(d: int, h: int, w: int, grid: int = 0) -> torch.Tensor:
    """DETR-style 2D sine encoding, (h*w, d): half the channels for y, half for x.

    ``grid`` > h: the centre h x w cells of a grid x grid encoding, so a smaller crop at the
    same pixel scale gives each cell the position it had at the larger crop.
    """
    npf = d // 2
    gh, gw = max(grid, h), max(grid, w)
    y = (torch.arange(h, dtype=torch.float32) + 1 + (gh - h) / 2) / gh * 2 * math.pi
    x = (torch.arange(w, dtype=torch.float32) + 1 + (gw - w) / 2) / gw * 2 * math.pi
    dim_t = 10000 ** (2 * (torch.arange(npf) // 2) / npf)
    py = y[:, None] / dim_t
    px = x[:, None] / dim_t
    py = torch.stack([py[:, 0::2].sin(), py[:, 1::2].cos()], dim=2).flatten(1)
    px = torch.stack([px[:, 0::2].sin(), px[:, 1::2].cos()], dim=2).flatten(1)
    pos = torch.cat([py[:, None, :].expand(h, w, npf), px[None, :, :].expand(h, w, npf)], dim=2)
    return pos.reshape(h * w, d)


class Attention(nn.Module):
    """Multi-head attention with separate q/k/v projections so memory keys/values can be cached.

    The key projection has no bias: it would shift every logit of a query equally, which
    softmax ignores, so it could never learn (and would be a dead parameter).
    """

    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        self.h = heads
        self.q = nn.Linear(d, d)
        self.k = nn.Linear(d, d, bias=False)
        self.v = nn.Linear(d, d)
        self.o = nn.Linear(d, d)

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask=None) -> torch.Tensor:
        """q (B,Tq,d), k/v (B,Tk,d) already projected -> (B,Tq,d)."""
        b, tq, d = q.shape
        tk = k.shape[1]
        hd = d // self.h
        q = q.reshape(b, tq, self.h, hd).transpose(1, 2)
        k = k.reshape(b, tk, self.h, hd).transpose(1, 2)
        v = v.reshape(b, tk, self.h, hd).transpose(1, 2)
        att = (q @ k.transpose(-1, -2)) * (hd**-0.5)
        if mask is not None:
            att = att + mask
        out = att.softmax(-1) @ v
        return self.o(out.transpose(1, 2).reshape(b, tq, d))


class EncoderLayer(nn.Module):
    """Post-norm transformer encoder layer; positional encodings added to queries and keys."""

    def __init__(self, d: int, heads: int, ffn: int) -> None:
        super().__init__()
        self.attn = Attention(d, heads)
        self.n1 = nn.LayerNorm(d)
        self.n2 = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, ffn), nn.ReLU(), nn.Linear(ffn, d))

    def _post(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        x = self.n1(x + a)
        return self.n2(x + self.ff(x))

    def memory_kv(self, mem: torch.Tensor, pos_m: torch.Tensor):
        """The cached keys and values of memory tokens at this layer."""
        return self.attn.k(mem + pos_m), self.attn.v(mem)

    def forward_memory(self, mem: torch.Tensor, pos_m: torch.Tensor, kv=None) -> torch.Tensor:
        """Memory tokens attend to memory tokens only."""
        k, v = kv if kv is not None else self.memory_kv(mem, pos_m)
        return self._post(mem, self.attn.attend(self.attn.q(mem + pos_m), k, v))

    def forward_test(self, test, pos_t, mem_k, mem_v) -> torch.Tensor:
        """Test tokens attend to the (cached) memory keys/values and to each other."""
        qk = test + pos_t
        k = torch.cat([mem_k, self.attn.k(qk)], dim=1)
        v = torch.cat([mem_v, self.attn.v(test)], dim=1)
        return self._post(test, self.attn.attend(self.attn.q(qk), k, v))

    def forward_full(self, x: torch.Tensor, pos: torch.Tensor, mask=None) -> torch.Tensor:
        """All tokens at once with an optional additive attention mask (reference path)."""
        qk = x + pos
        a = self.attn.attend(self.attn.q(qk), self.attn.k(qk), self.attn.v(x), mask)
        return self._post(x, a)


class SingleQuerySelfAttention(nn.Module):
    """Self-attention of one query: the softmax over its single key is 1, so it reduces to
    o(v(q)); query/key projections would never receive a gradient and are left out."""

    def __init__(self, d: int) -> None:
        super().__init__()
        self.v = nn.Linear(d, d)
        self.o = nn.Linear(d, d)

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.o(self.v(q))


class DecoderLayer(nn.Module):
    """Query self-attention, cross-attention to the encoded memory, FFN (post-norm).

    One learned query predicts the target-model weights (per-task projections follow).
    """

    def __init__(self, d: int, heads: int, ffn: int) -> None:
        super().__init__()
        self.self_attn = SingleQuerySelfAttention(d)
        self.cross = Attention(d, heads)
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, ffn), nn.ReLU(), nn.Linear(ffn, d))

    def forward(self, q: torch.Tensor, qpos: torch.Tensor, mem: torch.Tensor, pos_m: torch.Tensor):
        q = self.n1(q + self.self_attn(q))
        c = self.cross.attend(self.cross.q(q + qpos), self.cross.k(mem + pos_m), self.cross.v(mem))
        q = self.n2(q + c)
        return self.n3(q + self.ff(q))
