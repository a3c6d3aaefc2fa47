"""Building blocks shared by the networks: patch tokens, time embedding, attention blocks.

Attention is written on ``F.scaled_dot_product_attention`` with explicit masks (no fused
``nn.Transformer*`` fast paths), so that every network exports to ONNX.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class PatchEmbed(nn.Module):
    """Groups of ``patch`` consecutive steps embedded together by a shared MLP.

    ``[B, T_o, F] -> [B, ceil(T_o / patch), d]``; the window is left-padded with zeros (the
    normalised mean) to a multiple of ``patch``, so the newest step always ends the last patch.
    ``patch = 1`` is the paper's per-step token. ``recent > 0`` appends the newest ``recent``
    steps as per-step tokens of their own (own embedding and positions), so the present is
    seen at single-step resolution whatever the patch.
    """

    def __init__(self, n_features: int, obs_steps: int, patch: int, d_model: int, hidden: int | None = None,
                 recent: int = 0):
        super().__init__()
        self.patch = patch
        self.n_tokens = -(-obs_steps // patch)
        self.pad = self.n_tokens * patch - obs_steps
        hidden = hidden or d_model
        self.mlp = nn.Sequential(nn.Linear(n_features * patch, hidden), nn.GELU(), nn.Linear(hidden, d_model))
        self.pos = nn.Parameter(torch.randn(1, self.n_tokens, d_model) * 0.02)
        self.recent = min(recent, obs_steps) if patch > 1 else 0
        if self.recent:
            self.recent_mlp = nn.Sequential(nn.Linear(n_features, hidden), nn.GELU(), nn.Linear(hidden, d_model))
            self.recent_pos = nn.Parameter(torch.randn(1, self.recent, d_model) * 0.02)

    def forward(self, obs: Tensor) -> Tensor:
        newest = obs[:, -self.recent:, :] if self.recent else None
        if self.pad:
            obs = F.pad(obs, (0, 0, self.pad, 0))
        B = obs.shape[0]
        x = obs.reshape(B, self.n_tokens, -1)
        h = self.mlp(x) + self.pos
        if newest is not None:
            h = torch.cat([h, self.recent_mlp(newest) + self.recent_pos], dim=1)
        return h


def sinusoidal(t: Tensor, dim: int, max_period: float = 10000.0, scale: float = 1000.0) -> Tensor:
    """Sinusoidal embedding of ``t`` in [0, 1] (scaled by ``scale``), ``[B] -> [B, dim]``."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    a = (t.float() * scale)[:, None] * freqs[None]
    emb = torch.cat([torch.cos(a), torch.sin(a)], dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class TimeEmbed(nn.Module):
    def __init__(self, d_model: int):
        super().__init__()
        self.d = d_model
        self.mlp = nn.Sequential(nn.Linear(d_model, d_model), nn.SiLU(), nn.Linear(d_model, d_model))

    def forward(self, t: Tensor) -> Tensor:
        return self.mlp(sinusoidal(t, self.d))


class MHA(nn.Module):
    def __init__(self, d_model: int, n_heads: int, dropout: float):
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model {d_model} must be divisible by n_heads {n_heads}")
        self.h = n_heads
        self.q = nn.Linear(d_model, d_model)
        self.kv = nn.Linear(d_model, 2 * d_model)
        self.o = nn.Linear(d_model, d_model)
        self.dropout = dropout

    def forward(self, x: Tensor, mem: Tensor, mask: Tensor | None = None) -> Tensor:
        B, Tq, D = x.shape
        Tk = mem.shape[1]
        h, dh = self.h, D // self.h
        q = self.q(x).reshape(B, Tq, h, dh).transpose(1, 2)
        k, v = self.kv(mem).reshape(B, Tk, 2, h, dh).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask,
                                           dropout_p=self.dropout if self.training else 0.0)
        return self.o(y.transpose(1, 2).reshape(B, Tq, D))


class FFN(nn.Module):
    def __init__(self, d_model: int, d_ff: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(d_model, d_ff), nn.GELU(), nn.Dropout(dropout), nn.Linear(d_ff, d_model))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class EncoderLayer(nn.Module):
    """Pre-norm self-attention + feed-forward."""

    def __init__(self, d_model: int, n_heads: int, d_ff: int, dropout: float):
        super().__init__()
        self.n1, self.n2 = nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.attn = MHA(d_model, n_heads, dropout)
        self.ff = FFN(d_model, d_ff, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        h = self.n1(x)
        x = x + self.drop(self.attn(h, h))
        return x + self.drop(self.ff(self.n2(x)))


class DecoderLayer(nn.Module):
    """Pre-norm (causal) self-attention, cross-attention to the condition, feed-forward."""

    def __init__(self, d_model: int, n_heads: int, d_ff: int, dropout: float):
        super().__init__()
        self.n1, self.n2, self.n3 = nn.LayerNorm(d_model), nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.self_attn = MHA(d_model, n_heads, dropout)
        self.cross = MHA(d_model, n_heads, dropout)
        self.ff = FFN(d_model, d_ff, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, mem: Tensor, mask: Tensor | None) -> Tensor:
        h = self.n1(x)
        x = x + self.drop(self.self_attn(h, h, mask))
        x = x + self.drop(self.cross(self.n2(x), mem))
        return x + self.drop(self.ff(self.n3(x)))


def causal_mask(n: int) -> Tensor:
    """Additive float mask: 0 on and below the diagonal, -inf above."""
    return torch.full((n, n), float("-inf")).triu(1)
