"""First-order lags, frame by frame: the one rule placement, spacing and the hands ease by."""

from __future__ import annotations

import math


def follow_gain(time_s: float, fps: float) -> float:
    """Per-frame share of an error closed by a first-order lag with this time constant (s) at `fps`:
    1 for a time constant of 0 (no lag)."""
    return 1.0 - math.exp(-1.0 / max(1e-6, time_s * fps))
