"""Lambda selection: which code units the partner takes from the lead.

One rule serves offline windows and streams alike. Unit k is aligned when the
running sum of lambda crosses a half-integer:

    aligned(k) = floor(S(k+1) + 1/2) > floor(S(k) + 1/2),   S(k) = lambda_0 + ... + lambda_{k-1}

With a constant lambda over N units starting at 0 this keeps round(N * lambda)
evenly spaced units (the paper's uniform selection); in a stream the share of
aligned units over any stretch is lambda within one unit, even when lambda changes.

The phase, S(0) in [0, 1), shifts which units those are (0: the engine's, live and
offline). `dany evaluate` gives each seed its own phase, so that the units copied at
one lambda are not always the same moments of a take (docs/design.md, MFID).
"""

from __future__ import annotations

import math

import numpy as np


def aligned_units(n_units: int, lam: float, start: int = 0, phase: float = 0.0) -> np.ndarray:
    """Aligned flags (n_units,) for units start..start+n_units-1 at a constant lambda."""
    schedule = LambdaSchedule(phase)
    # The same float additions as a stream, so both agree bit for bit at half-integers.
    flags = [schedule.next(lam) for _ in range(start + n_units)]
    return np.array(flags[start:], dtype=bool)


class LambdaSchedule:
    """The streaming form: call next(lam) once per unit; lambda may change between calls."""

    def __init__(self, phase: float = 0.0) -> None:
        if not 0.0 <= phase < 1.0:
            raise ValueError(f"a lambda phase lies in [0, 1), got {phase}")
        self.phase = phase
        self.total = phase  # S(k): the phase plus the sum of lambda over the units so far
        self.units = 0

    def next(self, lam: float) -> bool:
        _check(lam)
        before = math.floor(self.total + 0.5)
        self.total += lam
        self.units += 1
        return math.floor(self.total + 0.5) > before

    def reset(self) -> None:
        self.total = self.phase
        self.units = 0


_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def seed_phase(seed: int) -> float:
    """The lambda phase `dany evaluate` gives a seed: seed 0 the engine's own (0), and any run of
    seeds spread evenly over [0, 1) (the golden-ratio sequence)."""
    return (seed * _GOLDEN) % 1.0


def _check(lam: float) -> None:
    if not 0.0 <= lam <= 1.0 or math.isnan(lam):
        raise ValueError(f"lambda must lie in [0, 1], got {lam}")
