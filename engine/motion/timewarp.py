"""Time warping of motion: the same dance, faster or slower."""

from __future__ import annotations

import numpy as np

from dany.engine.motion.take import Take

SLOWEST, FASTEST = 0.8, 1.25  # the rates the pairs are danced at in training (variants.TIME_WARPS)


def resample_at(frames: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Frames (T, ...) at fractional frame positions (N,), linearly between neighbours, clamped to the ends."""
    frames = np.asarray(frames)
    pos = np.clip(np.asarray(positions, dtype=np.float64), 0.0, len(frames) - 1)
    i = np.floor(pos).astype(int)
    j = np.minimum(i + 1, len(frames) - 1)
    w = (pos - i).reshape((-1,) + (1,) * (frames.ndim - 1))
    return ((1 - w) * frames[i] + w * frames[j]).astype(frames.dtype, copy=False)


def time_warp(frames: np.ndarray, rate: float) -> np.ndarray:
    """Frames (T, ...) played at `rate` (> 1: faster), resampled linearly to the same frame rate."""
    if rate <= 0:
        raise ValueError(f"rate must be > 0, got {rate}")
    frames = np.asarray(frames)
    n = max(1, int(np.floor((len(frames) - 1) / rate)) + 1)
    return resample_at(frames, np.arange(n) * rate)


def warp_take(take: Take, rate: float) -> Take:
    """The take danced at `rate` (music dropped: it must be made for the new timing)."""
    if rate == 1.0:
        return Take(take.name, take.lead, take.fps, take.partner)
    partner = time_warp(take.partner, rate) if take.partner is not None else None
    return Take(f"{take.name}@{rate:g}", time_warp(take.lead, rate), take.fps, partner)
