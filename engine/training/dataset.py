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
from dany.engine.motion.timewarp import FASTEST, SLOWEST, time_warp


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
    time_warp: tuple[float, float] = (SLOWEST, FASTEST)  # playback rate range, drawn log-uniformly


NO_AUGMENT = Augment(swap_roles=0.0, mirror=0.0, rotate=False, time_warp=(1.0, 1.0))


class PairWindows(torch.utils.data.Dataset):
    """Random crops of `frames` frames from takes, as model frames (lead, partner, music).

    Items: dict with lead (F,25,3), partner (F,25,3) (the lead again for solo takes),
    music (F,D) when the takes carry music features and time is not warped, and has_partner.
    Each crop starts one frame early so its first frame has a step too.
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
        self.span = int(np.ceil(frames * augment.time_warp[1])) + 1  # source frames a crop may need
        self.takes = [t for t in takes if len(t) >= self.span]
        if not self.takes:
            raise DanyError(f"no take is at least {frames} frames long")
        self.frames = frames
        self.augment = augment
        weights = np.array([len(t) - self.span + 1 for t in self.takes], dtype=np.float64)
        self.weights = weights / weights.sum()
        self.length = samples_per_epoch or int(sum(len(t) for t in self.takes) // frames)
        self.seed = seed

    def __len__(self) -> int:
        return self.length

    def window(self, take_index: int, start: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        take = self.takes[take_index]
        lo, hi = self.augment.time_warp
        rate = float(np.exp(rng.uniform(np.log(lo), np.log(hi)))) if hi > lo else lo
        span = int(np.ceil(self.frames * rate)) + 1
        sl = slice(start, start + span)
        lead = time_warp(take.lead[sl], rate)[: self.frames + 1]
        partner = time_warp(take.partner[sl], rate)[: self.frames + 1] if take.partner is not None else lead
        if rng.random() < self.augment.swap_roles and take.partner is not None:
            lead, partner = partner, lead
        if rng.random() < self.augment.mirror:
            lead, partner = mirror(lead), mirror(partner)
        if self.augment.rotate:
            angle = rng.uniform(-np.pi, np.pi)
            lead, partner = rotate_y(lead, angle), rotate_y(partner, angle)
        item = {
            "lead": to_model(lead, take.fps)[1:].astype(np.float32),
            "partner": to_model(partner, take.fps)[1:].astype(np.float32),
            "has_partner": np.asarray(take.partner is not None),
        }
        if take.music is not None and self.augment.time_warp == (1.0, 1.0):  # warped music is not music
            item["music"] = take.music[start + 1 : start + 1 + self.frames].astype(np.float32)
        return item

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        rng = np.random.default_rng((self.seed, index))
        k = int(rng.choice(len(self.takes), p=self.weights))
        start = int(rng.integers(0, len(self.takes[k]) - self.span + 1))
        return self.window(k, start, rng)
