"""Noise schedule and DDIM (eta = 0) as plain functions, with a single-step interface.

Denoisers predict x0 (as the paper, after unCLIP). A denoiser here is any callable
`denoise(x_t, t) -> x0_hat`; guidance and inpainting are wrappers around it, so the
sampler knows about neither.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

Denoise = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]

TRAIN_STEPS = 1000


def cosine_alphas_cumprod(n: int = TRAIN_STEPS, s: float = 0.008) -> torch.Tensor:
    """alpha_bar(t) for t = 0..n-1 of the cosine schedule (Nichol & Dhariwal)."""
    t = torch.arange(n + 1, dtype=torch.float64) / n
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    abar = (f / f[0])[1:]
    return abar.clamp(1e-5, 1.0).float()


def q_sample(x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor, abar: torch.Tensor) -> torch.Tensor:
    """Forward process: x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise, t (B,) integer steps."""
    a = abar[t].view(-1, *([1] * (x0.dim() - 1)))
    return a.sqrt() * x0 + (1 - a).sqrt() * noise


def ddim_timesteps(steps: int, strength: float = 1.0, n: int = TRAIN_STEPS) -> list[int]:
    """Descending integer timesteps for `steps` DDIM steps starting at strength * n."""
    if not 1 <= steps <= 1000:
        raise ValueError(f"steps must lie in 1..1000, got {steps}")
    if not 0.0 < strength <= 1.0:
        raise ValueError(f"strength must lie in (0, 1], got {strength}")
    top = max(1, round(strength * n)) - 1
    return [round(top * (steps - i) / steps) for i in range(steps)]


def ddim_step(
    x_t: torch.Tensor, x0_hat: torch.Tensor, t: int, t_prev: int | None, abar: torch.Tensor
) -> torch.Tensor:
    """One deterministic DDIM step from t to t_prev (None: to the clean sample)."""
    if t_prev is None:
        return x0_hat
    a_t, a_prev = abar[t], abar[t_prev]
    eps = (x_t - a_t.sqrt() * x0_hat) / (1 - a_t).sqrt()
    return a_prev.sqrt() * x0_hat + (1 - a_prev).sqrt() * eps


def sample(
    denoise: Denoise,
    x_start: torch.Tensor,
    timesteps: list[int],
    abar: torch.Tensor,
    *,
    callback: Callable[[int, torch.Tensor], None] | None = None,
) -> torch.Tensor:
    """DDIM from x_start (noise at timesteps[0]) down to a clean sample."""
    x = x_start
    for i, t in enumerate(timesteps):
        t_prev = timesteps[i + 1] if i + 1 < len(timesteps) else None
        x0_hat = denoise(x, torch.full((x.shape[0],), t, dtype=torch.long, device=x.device))
        x = ddim_step(x, x0_hat, t, t_prev, abar)
        if callback is not None:
            callback(i, x)
    return x


def inpaint(denoise: Denoise, known: torch.Tensor, mask: torch.Tensor) -> Denoise:
    """A denoiser whose x0 prediction keeps `known` where mask is true (window continuity)."""

    def wrapped(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return torch.where(mask, known, denoise(x_t, t))

    return wrapped
