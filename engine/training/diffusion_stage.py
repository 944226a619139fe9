"""Training DPGD and DMTD on windows of pair data, with the VQ-VAE frozen."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from dany.engine.model.danymodel import DanyModel
from dany.engine.model.diffusion import TRAIN_STEPS, cosine_alphas_cumprod, q_sample
from dany.engine.model.dmtd import dmtd_loss
from dany.engine.model.dpgd import dpgd_loss
from dany.engine.model.lam import aligned_units
from dany.engine.model.tokens import token_mask, unit_count
from dany.engine.motion.take import Take
from dany.engine.training.codepool import CodeWindows
from dany.engine.training.loop import LossFn, TrainConfig, fit

# Classifier-free condition dropout (paper fig. 4): none, lead only, music only, both.
CONDITION_P = (0.1, 0.2, 0.2, 0.5)
PAST_KNOWN_P = 0.5  # share of DPGD windows whose older units are known, as in a stream


@torch.no_grad()
def fit_statistics(model: DanyModel, takes: Sequence[Take]) -> None:
    """Code and music normalisation from the training takes (VQ-VAE already trained)."""
    v = torch.cat([model.vqvae.codes(idx[None])[0] for idx in model.dancer_codes(takes)])  # (N, 2, C)
    model.code_mean.copy_(v.mean(0))
    model.code_std.copy_((v - v.mean(0)).pow(2).mean(dim=(0, 2)).sqrt().clamp(min=1e-6))
    music = [t.music for t in takes if t.music is not None]
    if music:
        m = torch.from_numpy(np.concatenate(music))
        model.music_mean.copy_(m.mean(0))
        model.music_std.copy_(m.std(0).clamp(min=1e-3))


def random_aligned(batch: int, n_units: int, gen: torch.Generator) -> torch.Tensor:
    """Aligned units (B, N) for a random lambda and phase per window."""
    lam = torch.rand(batch, generator=gen).numpy()
    start = torch.randint(0, 64, (batch,), generator=gen).numpy()
    return torch.from_numpy(
        np.stack([aligned_units(n_units, float(l), int(s)) for l, s in zip(lam, start, strict=True)])
    )


@torch.no_grad()
def window_tokens(model: DanyModel, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Tokens of the lead (as an aligned partner would copy it) and of the partner (CodeWindows batch)."""
    return model.tokens(batch["lead_codes"]), model.tokens(batch["partner_codes"])


def dpgd_step(model: DanyModel, abar: torch.Tensor):
    def loss(model: DanyModel, batch: dict[str, torch.Tensor], gen: torch.Generator):
        _, partner = window_tokens(model, batch)  # a single dancer's codes
        b, n = len(partner), unit_count(partner)
        units = random_aligned(b, n, gen)
        past = torch.rand(b, generator=gen) < PAST_KNOWN_P
        units[past, : n - 1] = True  # every unit but the newest
        mask = token_mask(units)
        selected = partner * mask[..., None]
        t = torch.randint(0, TRAIN_STEPS, (b,), generator=gen)
        x_t = q_sample(selected, t, torch.randn(selected.shape, generator=gen), abar)
        out = model.dpgd(x_t, t, selected, mask)
        return dpgd_loss(out, partner, mask, model.snap(out.detach()), model.cfg.gamma)

    return loss


def transfer_window(model: DanyModel, batch: dict[str, torch.Tensor], gen: torch.Generator):
    """A DMTD training window: the lead's and partner's tokens (B, 2N, C), random aligned units (B, N)
    and their token mask (B, 2N), and the clean target (the lead on aligned units, the partner elsewhere)."""
    lead, partner = window_tokens(model, batch)
    aligned = random_aligned(len(lead), unit_count(lead), gen)
    mask = token_mask(aligned)
    return lead, partner, aligned, mask, torch.where(mask[..., None], lead, partner)


def dmtd_step(model: DanyModel, abar: torch.Tensor):
    def loss(model: DanyModel, batch: dict[str, torch.Tensor], gen: torch.Generator):
        lead, partner, aligned, mask, target = transfer_window(model, batch, gen)
        b = len(lead)
        t = torch.randint(0, TRAIN_STEPS, (b,), generator=gen)
        x_t = q_sample(target, t, torch.randn(target.shape, generator=gen), abar)
        variant = torch.multinomial(torch.tensor(CONDITION_P), b, replacement=True, generator=gen)
        drop_lead = (variant == 0) | (variant == 2)
        drop_music = (variant == 0) | (variant == 1)
        music = model.music_units(batch["music"]) if "music" in batch else None
        out = model.dmtd(x_t, t, lead, aligned, music, drop_lead, drop_music)
        return dmtd_loss(out, lead, partner, mask, model.cfg.tau)

    return loss


def train_part(
    model: DanyModel,
    part: str,
    loss: LossFn,
    takes: Sequence[Take],
    train: TrainConfig,
    checkpoint: Path,
    *,
    kind: str,
    swap_roles: bool,
    resume: bool = True,
) -> dict[str, float]:
    """Train `model`'s `part` ("dpgd", "dmtd", "guided") in place on code windows of `takes` with
    `loss`, every other part frozen, checkpointing the whole model as `kind` (`swap_roles`:
    `CodeWindows`)."""
    for name, p in model.named_parameters():
        p.requires_grad_(name.startswith(part + "."))
    model.vqvae.eval()
    data = CodeWindows(model, takes, model.cfg.window_units, swap_roles=swap_roles)
    return fit(
        model,
        loss,
        data,
        train,
        kind=kind,
        checkpoint=checkpoint,
        payload=lambda _m: model.payload(),
        resume=resume,
        desc=kind,
    )


def train_stage(
    model: DanyModel,
    stage: str,
    takes: Sequence[Take],
    train: TrainConfig,
    checkpoint: Path,
    *,
    swap_roles: bool,
    resume: bool = True,
) -> dict[str, float]:
    """Train the "dpgd" or "dmtd" part of model in place; other parts stay frozen."""
    if stage not in ("dpgd", "dmtd"):
        raise ValueError(f"unknown stage {stage!r}")
    abar = cosine_alphas_cumprod()
    step = dpgd_step(model, abar) if stage == "dpgd" else dmtd_step(model, abar)
    return train_part(
        model, stage, step, takes, train, checkpoint, kind=stage, resume=resume, swap_roles=swap_roles
    )
