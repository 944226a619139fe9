"""Joining units cut from different sequences without jumps."""

from __future__ import annotations

import numpy as np

ENGINE_JOIN = 0.4  # the share of the seam mismatch the stream engine fades out (docs/design.md, Seams)


class SeamBlender:
    """Fades out, over each new unit, where it leaves the motion so far: in position and in velocity.

    The motion so far continues its last velocity and (half) its last acceleration
    into the new unit's first frame. The new unit's offset from that, and its
    velocity mismatch, are corrected by a curve that starts with both and falls to
    nothing with zero slope (a smoothstep) at the next unit's first frame. So the
    joined motion is continuous in position and velocity, and no frame is frozen at a
    seam. `weight` is the share of the mismatch corrected: 1 for the nearest-neighbour
    baseline, whose units are cut from different takes; `ENGINE_JOIN` for the stream
    engine, whose decoder already joins units with their history.
    """

    def __init__(self, acceleration_carry: float = 0.5, weight: float = 1.0) -> None:
        self.acceleration_carry = acceleration_carry
        self.weight = weight
        self.reset()

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        out = np.array(frames, dtype=np.float32, copy=True)
        n = len(out)
        if self.last is not None and n >= 2:
            v = self.last[-1] - self.last[-2]
            a = v - (self.last[-2] - self.last[-3]) if len(self.last) >= 3 else np.zeros_like(v)
            step = v + self.acceleration_carry * a
            offset = self.last[-1] + step - out[0]
            slope = step - (out[1] - out[0])
            t = np.arange(n, dtype=np.float32)
            s = t / n
            fade = (1.0 - 3.0 * s**2 + 2.0 * s**3)[:, None, None]
            out += self.weight * (offset[None] + slope[None] * t[:, None, None]) * fade
        history = out if self.last is None else np.concatenate([self.last, out])
        self.last = history[-3:].copy()
        return out

    def reset(self) -> None:
        self.last: np.ndarray | None = None  # the last three frames emitted
