"""Joining units without jumps."""

from __future__ import annotations

import numpy as np


class SeamBlender:
    """Fades out, over each new unit, its jump from a constant-velocity continuation of the last two frames."""

    def __init__(self) -> None:
        self.last: np.ndarray | None = None  # the last two frames emitted

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        out = np.array(frames, dtype=np.float32, copy=True)
        if self.last is not None:
            expected = 2 * self.last[-1] - self.last[-2]
            fade = (1.0 - np.arange(len(out)) / len(out))[:, None, None]
            out -= fade * (out[0] - expected)
        self.last = out[-2:].copy()
        return out

    def reset(self) -> None:
        self.last = None
