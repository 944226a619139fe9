"""The denoising network shared by DPGD and DMTD.

Tokens are a window's codes, upper-body units then lower-body units (2N tokens).
Each block: a residual conv over neighbouring tokens with FiLM from the timestep,
self-attention, and (DMTD) cross-attention to the condition tokens. The paper
describes a U-Net of ResNet blocks and two self-attention layers; for windows of a
few dozen tokens this flat stack is the same idea without resolution changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from dany.engine.model.tokens import to_tokens, unit_count


@dataclass(frozen=True)
class DenoiserConfig:
    dim: int = 128
    layers: int = 4
    heads: int = 4
    ff_mult: int = 2
    dropout: float = 0.0


PAPER_DENOISER = DenoiserConfig(dim=512, layers=5, heads=8, ff_mult=4)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding (B, dim) of integer timesteps (B,)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([args.sin(), args.cos()], dim=1)


class Block(nn.Module):
    def __init__(self, cfg: DenoiserConfig, cross: bool) -> None:
        super().__init__()
        d = cfg.dim
        self.norm_conv = nn.LayerNorm(d)
        self.conv = nn.Conv1d(d, d, 3, padding=1)
        self.film = nn.Linear(d, 2 * d)
        self.norm_self = nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, cfg.heads, dropout=cfg.dropout, batch_first=True)
        self.cross = (
            nn.MultiheadAttention(d, cfg.heads, dropout=cfg.dropout, batch_first=True) if cross else None
        )
        self.norm_cross = nn.LayerNorm(d) if cross else None
        self.norm_ff = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, cfg.ff_mult * d), nn.GELU(), nn.Linear(cfg.ff_mult * d, d))

    def forward(self, h: torch.Tensor, temb: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
        # h (B, L, d), temb (B, d), cond (B, M, d)
        scale, shift = self.film(temb)[:, None].chunk(2, dim=-1)
        x = self.norm_conv(h) * (1 + scale) + shift
        h = h + self.conv(F.silu(x).transpose(1, 2)).transpose(1, 2)
        x = self.norm_self(h)
        h = h + self.attn(x, x, x, need_weights=False)[0]
        if self.cross is not None and cond is not None:
            x = self.norm_cross(h)
            h = h + self.cross(x, cond, cond, need_weights=False)[0]
        return h + self.ff(self.norm_ff(h))


class Denoiser(nn.Module):
    """x0-prediction over 2N code tokens; `extra` per-token inputs and `cond` tokens optional."""

    def __init__(self, cfg: DenoiserConfig, *, code_dim: int, window_units: int, extra_dim: int, cross: bool):
        super().__init__()
        self.cfg = cfg
        d = cfg.dim
        self.window_units = window_units
        self.inp = nn.Linear(code_dim + extra_dim, d)
        self.pos = nn.Parameter(torch.randn(window_units, d) * 0.02)  # unit position in the window
        self.body_half = nn.Parameter(torch.randn(2, d) * 0.02)  # upper or lower body token
        self.temb = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(Block(cfg, cross) for _ in range(cfg.layers))
        self.out_norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, code_dim)

    def token_position(self, n_units: int) -> torch.Tensor:
        """(2N, d) embedding of each token's unit (counted back from the newest) and half."""
        pos = self.pos[self.window_units - n_units :]
        return to_tokens((pos[:, None] + self.body_half)[None])[0]

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        extra: torch.Tensor | None = None,
        cond: torch.Tensor | None = None,
    ) -> torch.Tensor:
        # x_t (B, 2N, C), t (B,), extra (B, 2N, E), cond (B, M, d)
        inp = x_t if extra is None else torch.cat([x_t, extra], dim=-1)
        h = self.inp(inp) + self.token_position(unit_count(x_t))
        temb = self.temb(timestep_embedding(t, self.cfg.dim))
        for block in self.blocks:
            h = block(h, temb, cond)
        return self.out(self.out_norm(h))
