"""The diffusion token layout, in one place: a window of N units as 2N tokens.

Tokens are the upper-body codes of units 0..N-1, then the lower-body codes of the
same units: token j < N is unit j's upper half, token N + j its lower half. The
newest unit (the one a stream step generates) is at positions N - 1 and 2N - 1.
Per-unit tensors are (B, N, 2, C) (half 0 upper, 1 lower), per-unit masks (B, N).
"""

from __future__ import annotations

import torch


def to_tokens(units: torch.Tensor) -> torch.Tensor:
    """Per-unit vectors (B, N, 2, C) -> tokens (B, 2N, C), upper units first."""
    return units.transpose(1, 2).flatten(1, 2)


def from_tokens(tokens: torch.Tensor) -> torch.Tensor:
    """Tokens (B, 2N, C) -> per-unit vectors (B, N, 2, C)."""
    b, n2, c = tokens.shape
    return tokens.reshape(b, 2, n2 // 2, c).transpose(1, 2)


def unit_count(tokens: torch.Tensor) -> int:
    """N, the units in a window of tokens (B, 2N, ...)."""
    return tokens.shape[1] // 2


def halves(tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The upper-body tokens (B, N, ...) and the lower-body tokens (B, N, ...)."""
    n = unit_count(tokens)
    return tokens[:, :n], tokens[:, n:]


def newest_positions(n_units: int) -> tuple[int, int]:
    """Token positions of the newest unit's upper and lower half."""
    return n_units - 1, 2 * n_units - 1


def newest(tokens: torch.Tensor) -> torch.Tensor:
    """The newest unit's two tokens (B, 2, ...): upper, lower."""
    return tokens[:, list(newest_positions(unit_count(tokens)))]


def at_newest(pred: torch.Tensor, n_units: int) -> torch.Tensor:
    """The newest unit's two tokens (B, 2, ...) in a window of n_units units (B, 2N, ...), zeros
    elsewhere: `newest`'s inverse."""
    out = pred.new_zeros(pred.shape[0], 2 * n_units, *pred.shape[2:])
    out[:, list(newest_positions(n_units))] = pred
    return out


def token_mask(units: torch.Tensor) -> torch.Tensor:
    """A per-unit mask (B, N) as the per-token mask (B, 2N): both halves of each unit."""
    return torch.cat([units, units], dim=1)


def newest_mask(n_units: int, device: torch.device | str | None = None) -> torch.Tensor:
    """(1, 2N) bool: the newest unit's two tokens."""
    return token_mask(torch.arange(n_units, device=device)[None] == n_units - 1)


def history_mask(n_units: int, device: torch.device | str | None = None) -> torch.Tensor:
    """(1, 2N) bool: the tokens of every unit but the newest (a stream's held past)."""
    return token_mask(torch.arange(n_units, device=device)[None] < n_units - 1)
