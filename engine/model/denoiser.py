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


def widen(x: torch.Tensor, rows: int) -> torch.Tensor:
    """x (B, ...) with each row repeated to make `rows` rows (a multiple of B), partner-major."""
    return x if len(x) == rows else x.repeat_interleave(rows // len(x), dim=0)


class TokenConv(nn.Conv1d):
    """A kernel-3 convolution over neighbouring tokens (B, L, d), as one matrix product.

    The weights are a plain Conv1d's (the checkpoint's layout); the three neighbours are
    stacked along the channels instead, which on a CPU costs a fraction of a convolution
    call for sequences this short.
    """

    def __init__(self, dim: int) -> None:
        super().__init__(dim, dim, 3, padding=1)
        # Held tap-major in memory, (d_out, 3, d_in), so the product's matrix is a view, not a copy.
        self.weight = nn.Parameter(self.weight.detach().transpose(1, 2).contiguous().transpose(1, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, L, d) -> (B, L, d)
        pad = F.pad(x, (0, 0, 1, 1))
        stacked = torch.cat([pad[:, :-2], x, pad[:, 2:]], dim=-1)  # tokens t-1, t, t+1
        return F.linear(stacked, self.weight.transpose(1, 2).flatten(1), self.bias)


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, dropout: float = 0.0) -> torch.Tensor:
    """softmax(q k^T / sqrt(d)) v for queries (B, H, L, d) and keys and values (B, H, M, d).

    Written out as two batched products: for the few dozen tokens of a window PyTorch's
    fused CPU kernel (`scaled_dot_product_attention`) costs 1.5-4x as much (2 threads,
    DMTD's shapes: 172 against 68 us for 16 queries over 24 keys), and agrees to 5e-7.
    """
    weights = torch.softmax((q * q.shape[-1] ** -0.5) @ k.transpose(-2, -1), dim=-1)
    return F.dropout(weights, dropout) @ v if dropout else weights @ v


class Attention(nn.Module):
    """Multi-head attention with nn.MultiheadAttention's parameters (`attend`).

    Keys and values can be projected once (`memory`) and attended by many queries: the
    condition tokens of a unit do not change over its diffusion steps.
    """

    def __init__(self, dim: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def _split(self, x: torch.Tensor) -> torch.Tensor:  # (B, L, d) -> (B, H, L, d/H)
        b, n, d = x.shape
        return x.view(b, n, self.heads, d // self.heads).transpose(1, 2)

    def memory(self, source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values (B, H, M, d/H) of the tokens (B, M, d) to attend to."""
        d = source.shape[-1]
        k, v = F.linear(source, self.in_proj_weight[d:], self.in_proj_bias[d:]).chunk(2, dim=-1)
        return self._split(k), self._split(v)

    def forward(
        self,
        x: torch.Tensor,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
        source: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Self-attention over x (B, L, d), or x attending to a `memory` of keys and values, or to
        the tokens `source` (B, M, d) (x a subset of them: queries for those tokens only)."""
        d = x.shape[-1]
        if memory is None and source is None:
            q, k, v = map(self._split, F.linear(x, self.in_proj_weight, self.in_proj_bias).chunk(3, dim=-1))
        else:
            q = self._split(F.linear(x, self.in_proj_weight[:d], self.in_proj_bias[:d]))
            k, v = memory if memory is not None else self.memory(source)
        out = attend(q, k, v, self.dropout if self.training else 0.0)
        return self.out_proj(out.transpose(1, 2).flatten(2))


class Block(nn.Module):
    def __init__(self, cfg: DenoiserConfig, cross: bool) -> None:
        super().__init__()
        d = cfg.dim
        self.norm_conv = nn.LayerNorm(d)
        self.conv = TokenConv(d)
        self.film = nn.Linear(d, 2 * d)
        self.norm_self = nn.LayerNorm(d)
        self.attn = Attention(d, cfg.heads, cfg.dropout)
        self.cross = Attention(d, cfg.heads, cfg.dropout) if cross else None
        self.norm_cross = nn.LayerNorm(d) if cross else None
        self.norm_ff = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, cfg.ff_mult * d), nn.GELU(), nn.Linear(cfg.ff_mult * d, d))

    def forward(
        self,
        h: torch.Tensor,
        temb: torch.Tensor,
        memory: tuple[torch.Tensor, torch.Tensor] | None,
        only: list[int] | None = None,
    ) -> torch.Tensor:
        # h (B, L, d), temb (B, d); memory: the condition tokens' keys and values (B', H, M, d/H).
        # B' = B V: each row of h (one x_t shared by V guidance variants) widens to V rows at the
        # cross-attention, so what comes before it runs once per x_t. `only`: the tokens whose
        # output is wanted (B, len(only), d); every token is still attended to.
        scale, shift = self.film(temb)[:, None].chunk(2, dim=-1)
        h = h + self.conv(F.silu(self.norm_conv(h) * (1 + scale) + shift))
        if only is None:
            h = h + self.attn(self.norm_self(h))
        else:
            normed = self.norm_self(h)
            h = h[:, only] + self.attn(normed[:, only], source=normed)
        if self.cross is not None and memory is not None:
            h = widen(h, len(memory[0]))
            h = h + self.cross(self.norm_cross(h), memory)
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

    def memory(self, cond: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Every block's cross-attention keys and values for condition tokens (B, M, d)."""
        return [block.cross.memory(cond) for block in self.blocks]

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        extra: torch.Tensor | None = None,
        cond: torch.Tensor | None = None,
        memory: list[tuple[torch.Tensor, torch.Tensor]] | None = None,
        only: list[int] | None = None,
    ) -> torch.Tensor:
        # x_t (B, 2N, C), t (B,), extra (B, 2N, E); cond (B, M, d) tokens, or their `memory`.
        # A memory of batch B V gives B V predictions: each x_t under V conditions (see Block).
        # `only`: predictions (B, len(only), C) of these tokens alone (the stream keeps the newest
        # unit's): the last block runs its queries, cross-attention and feed-forward on them only.
        if memory is None and cond is not None:
            memory = self.memory(cond)
        inp = x_t if extra is None else torch.cat([x_t, extra], dim=-1)
        h = self.inp(inp) + self.token_position(unit_count(x_t))
        temb = self.temb(timestep_embedding(t, self.cfg.dim))
        last = len(self.blocks) - 1
        for i, block in enumerate(self.blocks):
            h = block(
                h, widen(temb, len(h)), None if memory is None else memory[i], only if i == last else None
            )
        return self.out(self.out_norm(h))
