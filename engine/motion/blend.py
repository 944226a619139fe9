"""Joining units without jumps."""

from __future__ import annotations

import numpy as np


class SeamBlender:
    """Fades out, over each new unit, where it leaves the motion so far: in position and in velocity.

    The motion so far continues its last velocity and (half) its last acceleration
    into the new unit's first frame; the new unit's offset from that and its velocity
    mismatch are corrected by a curve that starts with both and falls to nothing,
    with zero slope, on the next unit's first frame (a smoothstep). So the joined
    motion is continuous in position and velocity, with no frozen frame at a seam.
    """

    def __init__(self, acceleration_carry: float = 0.5) -> None:
        self.acceleration_carry = acceleration_carry
        self.last: np.ndarray | None = None  # the last three frames emitted

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        out = np.array(frames, dtype=np.float32, copy=True)
        n = len(out)
        if self.last is not None and len(self.last) >= 2 and n >= 2:
            v = self.last[-1] - self.last[-2]
            a = v - (self.last[-2] - self.last[-3]) if len(self.last) >= 3 else 0.0 * v
            step = v + self.acceleration_carry * a
            offset = self.last[-1] + step - out[0]
            slope = step - (out[1] - out[0])
            t = np.arange(n, dtype=np.float32)
            s = t / n
            fade = (1.0 - 3.0 * s**2 + 2.0 * s**3)[:, None, None]
            out += (offset[None] + slope[None] * t[:, None, None]) * fade
        self.last = (
            out[-3:] if self.last is None or n >= 3 else np.concatenate([self.last, out])[-3:]
        ).copy()
        return out

    def reset(self) -> None:
        self.last = None
