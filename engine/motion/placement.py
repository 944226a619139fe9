"""Where the partner stands and faces, relative to the lead, learned from pair data."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dany.engine.motion.pose import root_xz, to_world
from dany.engine.motion.skeleton import PELVIS, heading
from dany.engine.motion.take import Take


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


class FootPlanter:
    """Causal root placement that keeps a supporting foot planted while it touches the floor.

    The partner's pelvis is drawn towards its target (the lead's position plus the learned
    offset) slowly while a foot is planted and quickly while both feet are in the air, so
    the partner travels by stepping rather than skating.
    """

    def __init__(
        self,
        fps: float,
        *,
        contact_height: float = 0.04,  # above the recent floor
        floor_window_s: float = 2.0,
        planted_time_s: float = 0.5,
        swing_time_s: float = 0.1,
        feet: tuple[int, ...] = (7, 8, 10, 11),
    ) -> None:
        self.contact_height = contact_height
        self.planted_gain = 1.0 - math.exp(-1.0 / (planted_time_s * fps))
        self.swing_gain = 1.0 - math.exp(-1.0 / (swing_time_s * fps))
        self.feet = list(feet)
        self.floor_frames = max(1, round(floor_window_s * fps))
        self.reset()

    def reset(self) -> None:
        self.root: np.ndarray | None = None
        self.support: int | None = None  # index into feet of the planted joint
        self.support_xz: np.ndarray | None = None
        self.lows: deque[float] = deque(maxlen=self.floor_frames)

    def __call__(self, poses: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Pelvis floor positions (T, 2) for model poses (T, 24, 3) and target positions (T, 2)."""
        out = np.empty((len(poses), 2))
        for t, (pose, goal) in enumerate(zip(poses, target, strict=True)):
            height = pose[self.feet, 1] + pose[PELVIS, 1]  # world heights of the foot joints
            # Foot joints sit above the floor by a skeleton-dependent amount (ankle and toe markers),
            # so contact is judged against the lowest foot height of the last few seconds.
            self.lows.append(float(height.min()))
            touching = height < min(self.lows) + self.contact_height
            # Keep the planted joint while it touches (hysteresis), else plant the lowest touching one.
            support = self.support if self.support is not None and touching[self.support] else None
            if support is None and touching.any():
                support = int(np.argmin(np.where(touching, height, np.inf)))
            if self.root is None:
                root = goal.astype(np.float64)
            elif support is not None and support == self.support and self.support_xz is not None:
                root = self.support_xz - pose[self.feet[support], [0, 2]]  # the foot stays put
                root = root + self.planted_gain * (goal - root)
            else:
                root = self.root + self.swing_gain * (goal - self.root)
            self.root = root
            self.support = support
            self.support_xz = root + pose[self.feet[support], [0, 2]] if support is not None else None
            out[t] = root
        return out


class Placer:
    """Stands model poses where the partner goes for a lead, frame by frame and causally:
    the lead's floor position plus the offset along its smoothed heading, feet planted."""

    def __init__(self, placement: Placement, fps: float) -> None:
        self.placement = placement
        self.heading = HeadingFilter(placement.heading_smoothing_s, fps)
        self.planter = FootPlanter(fps)

    def __call__(self, poses: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """World joints (T, 24, 3) for model poses (T, 24, 3) beside lead world joints (T, 24, 3)."""
        target = root_xz(lead) + self.placement.offset_world(self.heading(heading(lead)))
        return to_world(poses, self.planter(poses, target)).astype(np.float32)

    def reset(self) -> None:
        self.heading.reset()
        self.planter.reset()
