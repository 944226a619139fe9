"""Dance Motion Transfer Diffusion: partner codes from masked lead codes and masked music."""

from __future__ import annotations

import torch
from torch import nn

from dany.engine.model.denoiser import Denoiser, DenoiserConfig
from dany.engine.model.guidance import compose
from dany.engine.model.tokens import token_mask, unit_count


class DMTD(nn.Module):
    """x0 prediction; the lead guides only aligned units, the music only the others.

    A dropped condition (classifier-free training, or no music at all) is a learned
    null token at every position, so its information never reaches the network.
    """

    def __init__(
        self, cfg: DenoiserConfig, *, code_dim: int, window_units: int, music_dim: int, unit_frames: int
    ) -> None:
        super().__init__()
        d = cfg.dim
        self.net = Denoiser(cfg, code_dim=code_dim, window_units=window_units, extra_dim=0, cross=True)
        self.lead_proj = nn.Linear(code_dim, d)
        self.music_proj = nn.Linear(unit_frames * music_dim, d)
        self.null = nn.Parameter(torch.randn(2, d) * 0.02)  # dropped lead, dropped music
        self.masked = nn.Parameter(torch.randn(2, d) * 0.02)  # lead off omega, music on omega
        self.kind = nn.Parameter(torch.randn(2, d) * 0.02)  # lead token, music token

    def conditions(
        self,
        lead: torch.Tensor,
        aligned: torch.Tensor,
        music: torch.Tensor | None,
        drop_lead: torch.Tensor,
        drop_music: torch.Tensor,
    ) -> torch.Tensor:
        """Condition tokens (B, 3N, d): 2N lead tokens then N music tokens."""
        b, n = len(lead), unit_count(lead)
        tok_mask = token_mask(aligned)[..., None]  # (B, 2N, 1)
        lead_tok = torch.where(tok_mask, self.lead_proj(lead), self.masked[0])
        lead_tok = torch.where(drop_lead[:, None, None], self.null[0], lead_tok)
        lead_tok = lead_tok + self.net.token_position(n) + self.kind[0]
        if music is None:
            music_tok = self.null[1].expand(b, n, -1)
        else:
            music_tok = torch.where(aligned[..., None], self.masked[1], self.music_proj(music.flatten(2)))
            music_tok = torch.where(drop_music[:, None, None], self.null[1], music_tok)
        pos = self.net.pos[self.net.window_units - n :]
        music_tok = music_tok + pos + self.kind[1]
        return torch.cat([lead_tok, music_tok], dim=1)

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        lead: torch.Tensor,
        aligned: torch.Tensor,
        music: torch.Tensor | None,
        drop_lead: torch.Tensor,
        drop_music: torch.Tensor,
    ) -> torch.Tensor:
        # x_t, lead (B, 2N, C); aligned (B, N) bool; music (B, N, F, D) or None; drops (B,) bool
        cond = self.conditions(lead, aligned, music, drop_lead, drop_music)
        return self.net(x_t, t, cond=cond)


def dmtd_loss(
    out: torch.Tensor, lead: torch.Tensor, partner: torch.Tensor, token_mask: torch.Tensor, tau: float
) -> dict[str, torch.Tensor]:
    """Paper eq. 7: ||out - lead|| on omega + tau * ||out - partner|| elsewhere (mean squares)."""
    m = token_mask.to(out.dtype)
    on = (((out - lead) ** 2).mean(-1) * m).sum() / m.sum().clamp(min=1)
    off = (((out - partner) ** 2).mean(-1) * (1 - m)).sum() / (1 - m).sum().clamp(min=1)
    return {"lead": on, "partner": off, "total": on + tau * off}


# The guidance variants: which conditions each keeps (lead, music), named and ordered as in guidance.compose.
VARIANTS = {"u": (False, False), "l": (True, False), "m": (False, True), "lm": (True, True)}


def composed_prediction(
    dmtd: DMTD,
    x_t: torch.Tensor,
    t: torch.Tensor,
    lead: torch.Tensor,
    aligned: torch.Tensor,
    music: torch.Tensor | None,
    no_music: torch.Tensor,
    alpha: float,
    chi: float,
) -> torch.Tensor:
    """DMTD's x0 prediction (B, 2N, C) under composed guidance (paper eq. 8), all four variants in
    one batch; rows with `no_music` (B,) bool hear no music in any variant (as with music None)."""
    b, v = len(x_t), len(VARIANTS)
    keep = torch.tensor(list(VARIANTS.values()), device=x_t.device).repeat(b, 1)  # (B V, 2), row-major
    cond = dmtd.conditions(
        lead.repeat_interleave(v, 0),
        aligned.repeat_interleave(v, 0),
        None if music is None else music.repeat_interleave(v, 0),
        ~keep[:, 0],
        ~keep[:, 1] | no_music.repeat_interleave(v, 0),
    )
    u, l, m, lm = dmtd.net(x_t, t, memory=dmtd.net.memory(cond)).unflatten(0, (b, v)).unbind(1)
    phi = token_mask(aligned)[..., None].to(x_t.dtype)
    return compose(u, l, m, lm, phi, alpha, chi)
