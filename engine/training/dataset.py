"""Pair data for training: takes split by take, and augmented lead/partner windows."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dany.engine.errors import DanyError
from dany.engine.motion.files import find_takes, load_pair
from dany.engine.motion.pose import to_model
from dany.engine.motion.skeleton import mirror, rotate_y
from dany.engine.motion.take import Take


def load_takes(folder: str | Path, fps: float) -> list[Take]:
    """Every take in a folder (any supported format) at fps."""
    takes = [load_pair(name, lead, partner, fps) for name, lead, partner in find_takes(folder)]
    if not takes:
        raise DanyError(f"{folder}: no takes found")
    return takes


def split_by_take(takes: Sequence[Take], held_out: Sequence[str]) -> tuple[list[Take], list[Take]]:
    """Training and held-out takes; whole takes only, since neighbouring frames are near-duplicates."""
    names = {t.name for t in takes}
    unknown = sorted(set(held_out) - names)
    if unknown:
        raise DanyError(f"held-out takes not in the data: {', '.join(unknown)}")
    train = [t for t in takes if t.name not in held_out]
    test = [t for t in takes if t.name in held_out]
    return train, test


@dataclass(frozen=True)
class Augment:
    """Which augmentations a window gets (each drawn per window)."""

    swap_roles: float = 0.5  # probability the follower becomes the lead
    mirror: float = 0.5  # probability of a left/right mirror image of both dancers
    rotate: bool = True  # a uniform rotation of the couple about the vertical axis


NO_AUGMENT = Augment(swap_roles=0.0, mirror=0.0, rotate=False)


class PairWindows(torch.utils.data.Dataset):
    """Random crops of `frames` frames from takes, as model poses (lead, partner, music).

    Items: dict with lead (F,24,3), partner (F,24,3) (the lead again for solo takes),
    music (F,D) when the takes carry music features, and has_partner.
    """

    def __init__(
        self,
        takes: Sequence[Take],
        frames: int,
        *,
        augment: Augment = NO_AUGMENT,
        samples_per_epoch: int | None = None,
        seed: int = 0,
    ) -> None:
        self.takes = [t for t in takes if len(t) >= frames]
        if not self.takes:
            raise DanyError(f"no take is at least {frames} frames long")
        self.frames = frames
        self.augment = augment
        weights = np.array([len(t) - frames + 1 for t in self.takes], dtype=np.float64)
        self.weights = weights / weights.sum()
        self.length = samples_per_epoch or int(sum(len(t) for t in self.takes) // frames)
        self.seed = seed

    def __len__(self) -> int:
        return self.length

    def window(self, take_index: int, start: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        take = self.takes[take_index]
        sl = slice(start, start + self.frames)
        lead = take.lead[sl]
        partner = take.partner[sl] if take.partner is not None else lead
        if rng.random() < self.augment.swap_roles and take.partner is not None:
            lead, partner = partner, lead
        if rng.random() < self.augment.mirror:
            lead, partner = mirror(lead), mirror(partner)
        if self.augment.rotate:
            angle = rng.uniform(-np.pi, np.pi)
            lead, partner = rotate_y(lead, angle), rotate_y(partner, angle)
        item = {
            "lead": to_model(lead).astype(np.float32),
            "partner": to_model(partner).astype(np.float32),
            "has_partner": np.asarray(take.partner is not None),
        }
        if take.music is not None:
            item["music"] = take.music[sl].astype(np.float32)
        return item

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        rng = np.random.default_rng((self.seed, index))
        k = int(rng.choice(len(self.takes), p=self.weights))
        start = int(rng.integers(0, len(self.takes[k]) - self.frames + 1))
        return self.window(k, start, rng)
