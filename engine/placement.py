"""Where the partner stands and faces, relative to the lead, learned from pair data."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from engine.io import Take
from engine.skeleton import PELVIS, heading


@dataclass(frozen=True)
class Placement:
    """Partner pelvis offset in the lead's heading frame (metres) and relative heading (radians)."""

    lateral: float = 0.0  # towards the lead's left
    forward: float = 0.8  # in front of the lead
    relative_heading: float = math.pi  # partner heading minus lead heading: face to face
    heading_smoothing_s: float = 0.5  # time constant of the lead heading the offset follows

    @classmethod
    def fit(cls, takes: Sequence[Take]) -> Placement:
        """Median offset and circular-mean relative heading over every frame of the pairs."""
        pairs = [t for t in takes if t.partner is not None]
        if not pairs:
            return cls()
        lead = np.concatenate([t.lead for t in pairs])
        partner = np.concatenate([t.partner for t in pairs])
        h = heading(lead)
        off = partner[:, PELVIS, [0, 2]] - lead[:, PELVIS, [0, 2]]
        lateral = off[:, 0] * np.cos(h) - off[:, 1] * np.sin(h)
        forward = off[:, 0] * np.sin(h) + off[:, 1] * np.cos(h)
        rel = float(np.angle(np.exp(1j * (heading(partner) - h)).mean()))
        return cls(float(np.median(lateral)), float(np.median(forward)), rel)

    def offset_world(self, lead_heading: np.ndarray) -> np.ndarray:
        """Partner pelvis offset (..., 2) as world (x, z) for the lead heading(s)."""
        h = np.asarray(lead_heading, dtype=np.float64)
        x = self.lateral * np.cos(h) + self.forward * np.sin(h)
        z = -self.lateral * np.sin(h) + self.forward * np.cos(h)
        return np.stack([x, z], axis=-1)


class HeadingFilter:
    """Causal smoothing of the lead's heading (on the unit circle), frame by frame."""

    def __init__(self, time_constant_s: float, fps: float) -> None:
        self.keep = math.exp(-1.0 / max(1e-6, time_constant_s * fps))
        self.state: complex | None = None

    def __call__(self, headings: np.ndarray) -> np.ndarray:
        out = np.empty(len(headings))
        for i, h in enumerate(headings):
            z = complex(math.cos(h), math.sin(h))
            self.state = z if self.state is None else self.keep * self.state + (1 - self.keep) * z
            out[i] = math.atan2(self.state.imag, self.state.real)
        return out

    def reset(self) -> None:
        self.state = None
