"""Joining units without jumps."""

from __future__ import annotations

import numpy as np


class SeamBlender:
    """Fades out where each new unit leaves the motion so far, in position and in velocity.

    The motion so far continues its last velocity and (half) its last acceleration
    into the new unit's first frame. The new unit's offset from that, and its
    velocity mismatch, are corrected by a curve that starts with both and falls to
    nothing with zero slope (a smoothstep) over `fade_frames`, which may reach into
    the following units: the rest of the curve is added to them when they come. So
    the joined motion is continuous in position and velocity, no frame is frozen at
    a seam, and a longer fade spreads the correction's acceleration thinner.
    """

    def __init__(self, fade_frames: int = 8, acceleration_carry: float = 0.5) -> None:
        if fade_frames < 2:
            raise ValueError(f"fade_frames must be at least 2, got {fade_frames}")
        self.fade_frames = fade_frames
        self.acceleration_carry = acceleration_carry
        self.reset()

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        out = np.array(frames, dtype=np.float32, copy=True)
        n = len(out)
        if self.pending is not None:  # the tails of earlier seams' corrections
            k = min(n, len(self.pending))
            out[:k] += self.pending[:k]
            self.pending = self.pending[k:] if len(self.pending) > k else None
        if self.last is not None and n >= 2:
            v = self.last[-1] - self.last[-2]
            a = v - (self.last[-2] - self.last[-3]) if len(self.last) >= 3 else np.zeros_like(v)
            step = v + self.acceleration_carry * a
            offset = self.last[-1] + step - out[0]
            slope = step - (out[1] - out[0])
            t = np.arange(self.fade_frames, dtype=np.float32)
            s = t / self.fade_frames
            fade = (1.0 - 3.0 * s**2 + 2.0 * s**3)[:, None, None]
            curve = (offset[None] + slope[None] * t[:, None, None]) * fade
            k = min(n, self.fade_frames)
            out[:k] += curve[:k]
            rest = curve[k:]
            if len(rest):
                if self.pending is None:
                    self.pending = rest
                else:
                    m = max(len(rest), len(self.pending))
                    both = np.zeros((m, *rest.shape[1:]), np.float32)
                    both[: len(rest)] += rest
                    both[: len(self.pending)] += self.pending
                    self.pending = both
        history = out if self.last is None else np.concatenate([self.last, out])
        self.last = history[-3:].copy()
        return out

    def reset(self) -> None:
        self.last: np.ndarray | None = None  # the last three frames emitted
        self.pending: np.ndarray | None = None  # correction still owed to the coming frames
