"""Dance Pre-generated Diffusion: fills the code tokens that are not known."""

from __future__ import annotations

import torch
from torch import nn

from dany.engine.model.denoiser import Denoiser, DenoiserConfig


class DPGD(nn.Module):
    """x0 prediction from x_t, the selected codes F_s (zeros where unknown) and the known mask."""

    def __init__(self, cfg: DenoiserConfig, *, code_dim: int, window_units: int) -> None:
        super().__init__()
        self.net = Denoiser(
            cfg, code_dim=code_dim, window_units=window_units, extra_dim=code_dim + 1, cross=False
        )

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        selected: torch.Tensor,
        mask: torch.Tensor,
        only: list[int] | None = None,
    ):
        # x_t, selected (B, 2N, C); mask (B, 2N) bool; only: the tokens to predict (all: None)
        m = mask[..., None].to(x_t.dtype)
        return self.net(x_t, t, extra=torch.cat([selected * m, m], dim=-1), only=only)


def dpgd_loss(
    out: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, snapped: torch.Tensor, gamma: float
):
    """Paper eq. 5: MSE on the known tokens + gamma * nearest-code distance on the filled ones.

    ``snapped`` is ``out`` moved to its nearest codes (no gradient), so the second term pulls
    each filled token towards the code it would become.
    """
    m = mask.to(out.dtype)
    mse = (((out - target) ** 2).mean(-1) * m).sum() / m.sum().clamp(min=1)
    code = (((out - snapped) ** 2).mean(-1) * (1 - m)).sum() / (1 - m).sum().clamp(min=1)
    return {"omega": mse, "codebook": code, "total": mse + gamma * code}
