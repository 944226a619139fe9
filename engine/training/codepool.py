"""Training windows of codes, encoded once per augmented take instead of once per step.

Augmentations (mirror, and role swap if asked) are applied to whole takes and each variant is
encoded with the frozen VQ-VAE up front; a training window is then a slice of
codes, so the diffusion stages pay nothing for the VQ-VAE. Model frames are in the
dancer's own heading frame, so rotating the couple would change nothing. Takes that
share their motion (one dance under several soundtracks, `variants`) are encoded once.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from dany.engine.errors import DanyError
from dany.engine.model.danymodel import DanyModel
from dany.engine.motion.pose import to_model
from dany.engine.motion.skeleton import mirror
from dany.engine.motion.take import Take


class CodeWindows(torch.utils.data.Dataset):
    """Random windows of `window_units` units: lead codes (as an aligned partner copies them),
    partner codes, and music per unit. Items: lead (N,2,C), partner (N,2,C), music (N,F,D).

    With `swap_roles` each take is also seen the other way round, its follower as the lead; without,
    the partner side holds only the takes' partners (docs/design.md, "Whose partner it learns")."""

    def __init__(
        self,
        model: DanyModel,
        takes: Sequence[Take],
        window_units: int,
        *,
        samples_per_epoch: int = 4096,
        seed: int = 0,
        swap_roles: bool = False,
    ) -> None:
        f = model.cfg.unit_frames
        self.window_units = window_units
        self.items: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]] = []
        encoded: dict[tuple[int, bool, bool], tuple[torch.Tensor, torch.Tensor]] = {}
        with torch.no_grad():
            for take in takes:
                if take.partner is None or len(take) < window_units * f:
                    continue
                n = len(take) // f * f
                music = None
                if take.music is not None:
                    music = torch.from_numpy(take.music[:n].reshape(n // f, f, -1).astype(np.float32))
                for swap in (False, True) if swap_roles else (False,):
                    lead, partner = (take.partner, take.lead) if swap else (take.lead, take.partner)
                    for mirrored in (False, True):
                        key = (id(take.lead), swap, mirrored)
                        if key not in encoded:
                            lm, pm = (mirror(lead), mirror(partner)) if mirrored else (lead, partner)
                            lead_codes = model.vqvae.codes(model.encode(model.lead_as_partner(lm[:n])[None]))[
                                0
                            ]
                            partner_codes = model.vqvae.codes(model.encode(to_model(pm[:n], take.fps)[None]))[
                                0
                            ]
                            encoded[key] = (lead_codes, partner_codes)
                        self.items.append((*encoded[key], music))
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
