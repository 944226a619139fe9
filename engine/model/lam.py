"""Lambda selection: which code units the partner takes from the lead.

One rule serves offline windows and streams alike. Unit k is aligned when the
running sum of lambda crosses a half-integer:

    aligned(k) = floor(S(k+1) + 1/2) > floor(S(k) + 1/2),   S(k) = lambda_0 + ... + lambda_{k-1}

With a constant lambda over N units starting at 0 this keeps round(N * lambda)
evenly spaced units (the paper's uniform selection); in a stream the share of
aligned units over any stretch is lambda within one unit, even when lambda changes.
"""

from __future__ import annotations

import math

import numpy as np


def aligned_units(n_units: int, lam: float, start: int = 0) -> np.ndarray:
    """Aligned flags (n_units,) for units start..start+n_units-1 at a constant lambda."""
    schedule = LambdaSchedule()
    # The same float additions as a stream, so both agree bit for bit at half-integers.
    flags = [schedule.next(lam) for _ in range(start + n_units)]
    return np.array(flags[start:], dtype=bool)


class LambdaSchedule:
    """The streaming form: call next(lam) once per unit; lambda may change between calls."""

    def __init__(self) -> None:
        self.total = 0.0  # S(k): the sum of lambda over the units so far
        self.units = 0

    def next(self, lam: float) -> bool:
        _check(lam)
        before = math.floor(self.total + 0.5)
        self.total += lam
        self.units += 1
        return math.floor(self.total + 0.5) > before

    def reset(self) -> None:
        self.total = 0.0
        self.units = 0


def _check(lam: float) -> None:
    if not 0.0 <= lam <= 1.0 or math.isnan(lam):
        raise ValueError(f"lambda must lie in [0, 1], got {lam}")
