"""Dance Pre-generated Diffusion: fills the code tokens that are not known."""

from __future__ import annotations

import torch
from torch import nn

from dany.engine.model.denoiser import Denoiser, DenoiserConfig
from dany.engine.model.tokens import halves


class DPGD(nn.Module):
    """x0 prediction from x_t, the selected codes F_s (zeros where unknown) and the known mask."""

    def __init__(self, cfg: DenoiserConfig, *, code_dim: int, window_units: int) -> None:
        super().__init__()
        self.net = Denoiser(
            cfg, code_dim=code_dim, window_units=window_units, extra_dim=code_dim + 1, cross=False
        )

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, selected: torch.Tensor, mask: torch.Tensor):
        # x_t, selected (B, 2N, C); mask (B, 2N) bool
        m = mask[..., None].to(x_t.dtype)
        return self.net(x_t, t, extra=torch.cat([selected * m, m], dim=-1))


def nearest_code_distance(x: torch.Tensor, codebooks: torch.Tensor) -> torch.Tensor:
    """Squared distance (B, 2N) of each token to the nearest code of its half's codebook.

    x (B, 2N, C) with upper tokens first; codebooks (2, K, C).
    """
    out = []
    for half, tokens in enumerate(halves(x)):
        d = torch.cdist(tokens, codebooks[half][None].expand(len(tokens), -1, -1)) ** 2
        out.append(d.min(dim=-1).values)
    return torch.cat(out, dim=1)


def dpgd_loss(
    out: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, codebooks: torch.Tensor, gamma: float
):
    """Paper eq. 5: MSE on the known tokens + gamma * nearest-code distance on the filled ones."""
    m = mask.to(out.dtype)
    mse = (((out - target) ** 2).mean(-1) * m).sum() / m.sum().clamp(min=1)
    code = (nearest_code_distance(out, codebooks) / out.shape[-1] * (1 - m)).sum() / (1 - m).sum().clamp(
        min=1
    )
    return {"omega": mse, "codebook": code, "total": mse + gamma * code}
