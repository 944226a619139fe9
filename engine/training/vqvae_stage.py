"""Training and held-out evaluation of the pose VQ-VAE."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dany.engine.config import to_dict
from dany.engine.model.vqvae import PoseVQVAE, VQVAEConfig
from dany.engine.motion.pose import body, to_model
from dany.engine.motion.take import Take
from dany.engine.training.dataset import Augment, PairWindows
from dany.engine.training.loop import TrainConfig, fit

KIND = "vqvae"


def vqvae_loss(model: torch.nn.Module, batch: dict[str, torch.Tensor], gen: torch.Generator):
    # Lead and partner are both single-dancer material for the codebook.
    poses = torch.cat([batch["lead"], batch["partner"][batch["has_partner"]]])
    _, losses = model(poses)
    return losses


def payload(model: PoseVQVAE) -> dict:
    """What a VQ-VAE checkpoint holds: its config and weights."""
    return {"config": to_dict(model.cfg), "state": model.state_dict()}


def train_vqvae(
    takes: Sequence[Take],
    cfg: VQVAEConfig,
    train: TrainConfig,
    checkpoint: Path,
    *,
    window_units: int = 8,
    resume: bool = True,
) -> PoseVQVAE:
    torch.manual_seed(train.seed)  # the same initial weights on every run
    model = PoseVQVAE(cfg)
    data = PairWindows(takes, window_units * cfg.downsample, augment=Augment())
    fit(
        model,
        vqvae_loss,
        data,
        train,
        kind=KIND,
        checkpoint=checkpoint,
        payload=payload,
        resume=resume,
        desc="vqvae",
    )
    return model


@dataclass(frozen=True)
class ReconReport:
    mpjpe_mm: float  # mean per-joint position error, root-relative in the heading frame, held-out takes
    usage_upper: tuple[float, ...]  # per codebook level: share of its codes used on the held-out takes
    usage_lower: tuple[float, ...]
    frames: int

    def __str__(self) -> str:
        def shares(usage: tuple[float, ...]) -> str:
            return " / ".join(f"{u:.0%}" for u in usage)

        return (
            f"held-out reconstruction: {self.mpjpe_mm:.1f} mm MPJPE over {self.frames} frames; "
            f"codebook usage (per level) upper {shares(self.usage_upper)}, lower {shares(self.usage_lower)}"
        )


@torch.no_grad()
def reconstruction_report(model: PoseVQVAE, takes: Sequence[Take]) -> ReconReport:
    """Held-out MPJPE (mm) of encode -> quantise -> decode, and each codebook's usage."""
    model.eval()
    d = model.cfg.downsample
    errors, frames = [], 0
    used: list[list[set[int]]] = [[set() for _ in h.books] for h in model.halves]
    for take in takes:
        for joints in [take.lead] + ([take.partner] if take.partner is not None else []):
            n = len(joints) // d * d
            poses = torch.from_numpy(to_model(joints[:n], take.fps))[None]
            idx = model.quantize(model.encode(poses))
            recon = model.decode(model.codes(idx))
            errors.append((body(recon) - body(poses)).norm(dim=-1).mean(dim=-1)[0].numpy())
            for half, (h, sets) in enumerate(zip(model.halves, used, strict=True)):
                for level, codes in zip(sets, h.levels_of(idx[0, :, half]), strict=True):
                    level.update(codes.tolist())
            frames += n
    k = model.cfg.codebook_size
    upper, lower = (tuple(len(s) / k for s in sets) for sets in used)
    return ReconReport(float(np.concatenate(errors).mean() * 1000), upper, lower, frames)
