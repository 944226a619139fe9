"""Where the follower stands, read from what the lead is doing: a regression learnt from the pairs.

A lead's body says where its partner is: arms stretched out, the partner is at arm's length; a
lead stepping back draws the partner in after it; a lead turning under its own arm has the partner
beside it. `Spacing` is a ridge regression from the lead's recent motion (its body in its own
heading frame now and 4, 8, 16 and 30 frames ago, how far it travelled and turned since each) to
the partner's pelvis offset in the lead's heading frame (lateral, forward) and its distance,
fitted on the training pairs and their mirror images. `Placer` aims its pull there instead of at
one fixed offset (docs/design.md, Placement, "Spacing read from the lead"). Causal: only the lead
frames up to the one being placed; `SpacingTracker` keeps the history a stream needs, and the
offline and the streaming predictions are the same numbers.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from dany.engine.motion.lag import follow_gain
from dany.engine.motion.skeleton import PELVIS, heading, mirror, rotate_y
from dany.engine.motion.take import Take

LAGS = (0, 4, 8, 16, 30)  # frames back the lead is read at (30 fps)
# The ridge's weight. Leave-one-take-out on the 9 CMU training pairs (mirror images added), R^2 of
# lateral / forward / distance at 100: 0.46 / 0.28 / 0.46; 1000: 0.48 / 0.28 / 0.42; 10000: 0.42 /
# 0.30 / 0.33. The lead's travel and turns alone (no body) explain 0.03-0.15 of them; its body now
# alone 0.20-0.30.
ALPHA = 1000.0
# s: the predicted spot is low-passed with this time constant (its frame-to-frame change is about
# twice the real offset's). Training takes 05, 11, 02 (the spacing fitted without them; 4 seeds,
# lambda 0.5, `free_bearing` 0.5): 0 / 0.1 / 0.25 / 0.5 s FID_cd 1.41 / 1.27 / 1.43 / 1.49, FID_k
# 138.4 / 134.6 / 128.8 / 130.2, BAS 0.324 / 0.314 / 0.311 / 0.321
SPOT_SMOOTHING_S = 0.1


def lead_features(history: Sequence[np.ndarray]) -> np.ndarray:
    """Features (F,) of the newest frame of a lead history (N frames (24, 3), oldest first); frames
    before the history began count as its first."""
    now = len(history) - 1
    picked = np.stack([history[max(now - lag, 0)] for lag in LAGS]).astype(np.float64)  # (L, 24, 3)
    h = heading(picked)
    body = rotate_y(picked - picked[:, PELVIS : PELVIS + 1], -h)
    cols = [body.reshape(-1)]
    travel = picked[0, PELVIS] - picked[1:, PELVIS]  # since each lag, in the heading frame now
    travel = rotate_y(travel[:, None, :], -h[0])[:, 0]
    turned = h[0] - h[1:]
    cols += [travel[:, [0, 2]].reshape(-1), np.cos(turned), np.sin(turned)]
    return np.concatenate(cols)


def take_features(lead: np.ndarray) -> np.ndarray:
    """`lead_features` of every frame of a lead (T, 24, 3): (T, F)."""
    span = max(LAGS) + 1
    return np.stack([lead_features(lead[max(0, t + 1 - span) : t + 1]) for t in range(len(lead))])


def partner_offsets(lead: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """The partner's pelvis offset in the lead's heading frame (lateral: towards the lead's left,
    forward) and its floor distance, per frame (T, 3), metres."""
    off = partner[:, PELVIS] - lead[:, PELVIS]
    off = rotate_y(off[:, None, :].astype(np.float64), -heading(lead))[:, 0]
    return np.stack([off[:, 0], off[:, 2], np.hypot(off[:, 0], off[:, 2])], axis=-1)


@dataclass(frozen=True)
class Spacing:
    """Lead features -> (lateral, forward, distance): ((x - mean) / scale) @ weights + bias. The
    distance column is scaled so that its median over the training frames is the pairs' median
    distance, the figure the Placer's pull was built around."""

    mean: tuple[float, ...]
    scale: tuple[float, ...]
    weights: tuple[float, ...]  # (F, 3) row-major
    bias: tuple[float, float, float]
    distance_range: tuple[float, float] = (0.0, math.inf)  # m: the pairs' 1st to 99th percentile

    @classmethod
    def fit(cls, takes: Sequence[Take], alpha: float = ALPHA) -> Spacing | None:
        """Fitted on the pairs of `takes` and their mirror images; None without pairs."""
        pairs = [t for t in takes if t.partner is not None and len(t.lead) > max(LAGS)]
        if not pairs:
            return None
        xs, ys = [], []
        for t in pairs:
            for lead, partner in ((t.lead, t.partner), (mirror(t.lead), mirror(t.partner))):
                xs.append(take_features(lead))
                ys.append(partner_offsets(lead, partner))
        x, y = np.concatenate(xs), np.concatenate(ys)
        mean, scale = x.mean(0), x.std(0) + 1e-6
        z = (x - mean) / scale
        bias = y.mean(0)
        w = np.linalg.solve(z.T @ z + alpha * np.eye(z.shape[1]), z.T @ (y - bias))
        fitted = z @ w + bias
        k = float(np.median(y[:, 2]) / max(1e-6, np.median(fitted[:, 2])))
        w[:, 2] *= k
        bias[2] *= k
        low, high = np.percentile(y[:, 2], [1, 99])
        return cls(
            tuple(mean.tolist()),
            tuple(scale.tolist()),
            tuple(w.reshape(-1).tolist()),
            tuple(bias.tolist()),
            (float(low), float(high)),
        )

    @cached_property
    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The regression as arrays, folded: features @ weights + bias."""
        scale = np.asarray(self.scale)
        w = np.asarray(self.weights).reshape(len(scale), 3) / scale[:, None]
        return w, np.asarray(self.bias) - np.asarray(self.mean) @ w

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(lateral, forward, distance) (..., 3) for lead features (..., F)."""
        w, bias = self._arrays
        return features @ w + bias


class SpacingTracker:
    """A stream's `Spacing`: feed it each lead frame as it comes, read where the partner belongs."""

    def __init__(self, spacing: Spacing, fps: float, smoothing_s: float = SPOT_SMOOTHING_S) -> None:
        self.spacing = spacing
        self.gain = follow_gain(smoothing_s, fps)
        self.history: deque[np.ndarray] = deque(maxlen=max(LAGS) + 1)
        self.spot: np.ndarray | None = None

    def __deepcopy__(self, memo: dict) -> SpacingTracker:
        new = copy.copy(self)
        new.history = deque(self.history, maxlen=self.history.maxlen)
        return new

    def step(self, lead: np.ndarray) -> tuple[float, float, float]:
        """(lateral, forward, distance) for the newest lead frame (24, 3), the distance held within the
        pairs' own range (a lead pose unlike any in the pairs can ask for anything); a prediction that
        is not finite keeps the last spot."""
        self.history.append(np.asarray(lead, dtype=np.float64))
        spot = self.spacing.predict(lead_features(self.history))
        if np.isfinite(spot).all():
            self.spot = spot if self.spot is None else self.spot + self.gain * (spot - self.spot)
        elif self.spot is None:
            self.spot = np.asarray(self.spacing.bias, dtype=np.float64)
        lateral, forward, distance = self.spot.tolist()
        low, high = self.spacing.distance_range
        return lateral, forward, min(max(distance, low), high)
