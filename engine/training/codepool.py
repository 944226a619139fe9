"""Training windows of codes, encoded once per augmented take instead of once per step.

Augmentations (role swap, mirror, rotations about the vertical axis) are applied to
whole takes and each variant is encoded with the frozen VQ-VAE up front; a training
window is then a slice of codes, so the diffusion stages pay nothing for the VQ-VAE.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from dany.engine.errors import DanyError
from dany.engine.model.danymodel import DanyModel
from dany.engine.motion.pose import to_model
from dany.engine.motion.skeleton import mirror, rotate_y
from dany.engine.motion.take import Take


class CodeWindows(torch.utils.data.Dataset):
    """Random windows of `window_units` units: lead codes (as an aligned partner copies them),
    partner codes, and music per unit. Items: lead (N,2,C), partner (N,2,C), music (N,F,D)."""

    def __init__(
        self,
        model: DanyModel,
        takes: Sequence[Take],
        window_units: int,
        *,
        rotations: int = 8,
        samples_per_epoch: int = 4096,
        seed: int = 0,
    ) -> None:
        f = model.cfg.unit_frames
        self.window_units = window_units
        self.items: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]] = []
        with torch.no_grad():
            for take in takes:
                if take.partner is None or len(take) < window_units * f:
                    continue
                n = len(take) // f * f
                music = None
                if take.music is not None:
                    music = torch.from_numpy(take.music[:n].reshape(n // f, f, -1).astype(np.float32))
                for swap in (False, True):
                    lead, partner = (take.partner, take.lead) if swap else (take.lead, take.partner)
                    for mirrored in (False, True):
                        lm, pm = (mirror(lead), mirror(partner)) if mirrored else (lead, partner)
                        for r in range(rotations):
                            angle = 2 * np.pi * r / rotations
                            lr, pr = rotate_y(lm[:n], angle), rotate_y(pm[:n], angle)
                            lead_codes = model.vqvae.codes(model.encode(model.lead_as_partner(lr)[None]))[0]
                            partner_codes = model.vqvae.codes(model.encode(to_model(pr)[None]))[0]
                            self.items.append((lead_codes, partner_codes, music))
        if not self.items:
            raise DanyError(f"no pair take is at least {window_units * f} frames long")
        lengths = np.array([len(it[0]) - window_units + 1 for it in self.items], dtype=np.float64)
        self.weights = lengths / lengths.sum()
        self.length = samples_per_epoch
        self.seed = seed

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng((self.seed, index))
        k = int(rng.choice(len(self.items), p=self.weights))
        lead, partner, music = self.items[k]
        start = int(rng.integers(0, len(lead) - self.window_units + 1))
        sl = slice(start, start + self.window_units)
        item = {"lead_codes": lead[sl], "partner_codes": partner[sl]}
        if music is not None:
            item["music"] = music[sl].flatten(0, 1)  # (N*F, D) frames, as PairWindows gives them
        return item
