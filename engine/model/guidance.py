"""Composed classifier-free guidance (paper eq. 8) on the four condition variants' predictions.

    out = u + alpha * ( chi * (lm - u) + (1 - chi) * ( phi * (l - u) + (1 - phi) * (m - u) ) )

u, l, m, lm: predictions without condition, with the lead, with the music, with both;
phi: the per-token aligned mask. The weights sum to one, and x0 and eps are affine
in each other with the same coefficients for all four, so composing x0 predictions
equals composing eps predictions.
"""

from __future__ import annotations

import torch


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
