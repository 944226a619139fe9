"""Composed classifier-free guidance (paper eq. 8), as a wrapper around a denoiser.

    out = u + alpha * ( chi * (lm - u) + (1 - chi) * ( phi * (l - u) + (1 - phi) * (m - u) ) )

u, l, m, lm: predictions without condition, with the lead, with the music, with both;
phi: the per-token aligned mask. The weights sum to one, and x0 and eps are affine
in each other with the same coefficients for all four, so composing x0 predictions
equals composing eps predictions.
"""

from __future__ import annotations

import torch

# Order of the four condition variants in a batched forward pass.
VARIANTS = ("none", "lead", "music", "both")


def compose(
    u: torch.Tensor,
    l: torch.Tensor,
    m: torch.Tensor,
    lm: torch.Tensor,
    phi: torch.Tensor,
    alpha: float,
    chi: float,
) -> torch.Tensor:
    """Combine the four predictions; phi broadcasts over the channel dimension."""
    return u + alpha * (chi * (lm - u) + (1 - chi) * (phi * (l - u) + (1 - phi) * (m - u)))


def guided(forward4, phi: torch.Tensor, alpha: float, chi: float):
    """A denoiser (x_t, t) -> x0 from `forward4(x_t repeated 4x, t repeated 4x)` in VARIANTS order."""

    def denoise(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        b = x_t.shape[0]
        out = forward4(x_t.repeat(4, 1, 1), t.repeat(4))
        u, l, m, lm = out.split(b)
        return compose(u, l, m, lm, phi, alpha, chi)

    return denoise
