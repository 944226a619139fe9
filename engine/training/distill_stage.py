"""Guidance distillation: a copy of DMTD that predicts in one pass what DMTD's guided variants compose.

Composed classifier-free guidance runs DMTD three times a step (the unconditional, the
lead's or the music's, both), and four drafts of a unit make that twelve rows a call:
the live engine's largest cost. The student (`DanyModel.guided`), started from DMTD's
weights, is given both conditions and trained to match the teacher's composed x0
prediction at one (alpha, chi): Meng et al., "On Distillation of Guided Diffusion
Models" (CVPR 2023), its first stage. Windows, lambda masks and music are drawn as in
DMTD's own training; the timesteps half uniformly, half from the engine's own DDIM
schedules, and the newest unit (the only one the stream keeps) weighs double.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

from dany.engine.model.danymodel import DanyModel
from dany.engine.model.diffusion import TRAIN_STEPS, cosine_alphas_cumprod, ddim_timesteps, q_sample
from dany.engine.model.dmtd import composed_prediction
from dany.engine.model.tokens import newest_positions, unit_count
from dany.engine.motion.take import Take
from dany.engine.training.diffusion_stage import train_part, transfer_window
from dany.engine.training.loop import TrainConfig

KIND = "distill"
NO_MUSIC_P = 0.2  # share of windows composed as without music (a stream with no music runs so)
SCHEDULE_P = 0.5  # share of timesteps drawn from the engine's own DDIM schedules
NEWEST_WEIGHT = 1.0  # the newest unit's extra weight in the loss


def schedule_timesteps(strength: float, most_steps: int = 4) -> torch.Tensor:
    """Every timestep the engine's DMTD visits at this strength with 1..most_steps steps (it drops to
    fewer when late), and from noise (no pre-fill)."""
    steps = {t for s in range(1, most_steps + 1) for st in (strength, 1.0) for t in ddim_timesteps(s, st)}
    return torch.tensor(sorted(steps))


def distill_step(model: DanyModel, abar: torch.Tensor, visited: torch.Tensor):
    alpha, chi = model.cfg.distilled

    def loss(model: DanyModel, batch: dict[str, torch.Tensor], gen: torch.Generator):
        lead, _, aligned, _, target = transfer_window(model, batch, gen)
        b, n = len(lead), unit_count(lead)
        uniform = torch.randint(0, TRAIN_STEPS, (b,), generator=gen)
        on_schedule = visited[torch.randint(0, len(visited), (b,), generator=gen)]
        t = torch.where(torch.rand(b, generator=gen) < SCHEDULE_P, on_schedule, uniform)
        x_t = q_sample(target, t, torch.randn(target.shape, generator=gen), abar)
        music = model.music_units(batch["music"]) if "music" in batch else None
        no_music = (
            torch.rand(b, generator=gen) < NO_MUSIC_P if music is not None else torch.ones(b, dtype=bool)
        )
        with torch.no_grad():
            teacher = composed_prediction(model.dmtd, x_t, t, lead, aligned, music, no_music, alpha, chi)
        out = model.guided(x_t, t, lead, aligned, music, torch.zeros(b, dtype=torch.bool), no_music)
        err = ((out - teacher) ** 2).mean(-1)  # (B, 2N)
        newest = err[:, list(newest_positions(n))].mean()
        every = err.mean()
        return {"every": every, "newest": newest, "total": every + NEWEST_WEIGHT * newest}

    return loss


def start_from_teacher(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A model state without the student plus the student as a copy of DMTD (its starting point)."""
    return {
        **state,
        **{"guided." + k[len("dmtd.") :]: v.clone() for k, v in state.items() if k.startswith("dmtd.")},
    }


def train_distill(
    model: DanyModel,
    takes: Sequence[Take],
    train: TrainConfig,
    checkpoint: Path,
    *,
    strength: float,
    swap_roles: bool,
    resume: bool = True,
) -> dict[str, float]:
    """Train `model.guided` in place against `model.dmtd` (frozen), checkpointing the whole model."""
    if model.guided is None:
        raise ValueError("the model has no guided DMTD to distil (its config's `distilled` is None)")
    step = distill_step(model, cosine_alphas_cumprod(), schedule_timesteps(strength))
    return train_part(
        model, "guided", step, takes, train, checkpoint, kind=KIND, resume=resume, swap_roles=swap_roles
    )
