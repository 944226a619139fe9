"""A take: a lead and (for pairs) a partner at one frame rate, as every reader returns it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Take:
    """One take: joint positions (T, 24, 3) in metres, y up, SMPL-24 order."""

    name: str
    lead: np.ndarray  # (T, 24, 3) float32, metres
    fps: float
    partner: np.ndarray | None = None  # (T, 24, 3)
    music: np.ndarray | None = None  # (T, MUSIC_DIM) music features, when the take has real music
    aligned: np.ndarray | None = None  # (T,) bool, in generated output
    troupe: np.ndarray | None = None  # (T, P-1, 24, 3): a troupe's partners after the first
    troupe_aligned: np.ndarray | None = None  # (T, P-1) bool

    def __len__(self) -> int:
        return int(self.lead.shape[0])

    @property
    def duration(self) -> float:
        return len(self) / self.fps
