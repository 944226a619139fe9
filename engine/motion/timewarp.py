"""Time warping of motion: the same dance, faster or slower."""

from __future__ import annotations

import numpy as np

from dany.engine.motion.take import Take


def resample(frames: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Frames (T, ...) at fractional source positions (N,), linearly interpolated."""
    frames = np.asarray(frames)
    pos = np.clip(np.asarray(positions, dtype=np.float64), 0, len(frames) - 1)
    i = np.minimum(np.floor(pos).astype(int), len(frames) - 1)
    j = np.minimum(i + 1, len(frames) - 1)
    w = (pos - i).reshape((-1,) + (1,) * (frames.ndim - 1))
    return ((1 - w) * frames[i] + w * frames[j]).astype(frames.dtype, copy=False)


def time_warp(frames: np.ndarray, rate: float) -> np.ndarray:
    """Frames (T, ...) played at `rate` (> 1: faster), resampled linearly to the same frame rate."""
    if rate <= 0:
        raise ValueError(f"rate must be > 0, got {rate}")
    n = max(1, int(np.floor((len(frames) - 1) / rate)) + 1)
    return resample(frames, np.arange(n) * rate)


def drift_positions(n_source: int, depth: float, period: float, phase: float) -> np.ndarray:
    """Source positions of a playback whose rate swings smoothly about 1: 1 + depth sin(2 pi t / period + phase)
    per output frame t (period in frames), until the source runs out. The tempo drifts, the dance stays whole."""
    if not 0 <= depth < 1 or period <= 0:
        raise ValueError(f"drift needs 0 <= depth < 1 and period > 0, got {depth}, {period}")
    t = np.arange(int(np.ceil(n_source / (1 - depth))) + 1)
    rates = 1 + depth * np.sin(2 * np.pi * t / period + phase)
    pos = np.concatenate([[0.0], np.cumsum(rates[:-1])])
    return pos[pos <= n_source - 1]


def warp_take(take: Take, rate: float) -> Take:
    """The take danced at `rate` (music dropped: it must be made for the new timing)."""
    if rate == 1.0:
        return Take(take.name, take.lead, take.fps, take.partner)
    partner = time_warp(take.partner, rate) if take.partner is not None else None
    return Take(f"{take.name}@{rate:g}", time_warp(take.lead, rate), take.fps, partner)
