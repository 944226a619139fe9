"""Where the partner stands and faces, relative to the lead, learned from pair data.

The decoded partner carries its own root motion (`pose.ROOT_MOTION`): steps in its
heading frame and turns. `Placer` integrates them, frame by frame and causally,
and adds three things the codes cannot know: a slow pull towards the offset and
relative heading the real pairs keep (so the couple does not drift apart), a
planted foot that stays where it touched down, and a hard floor on the torso
distance to the lead (the real pairs' closest), so the partner never stands
inside the lead.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dany.engine.motion.pose import body, root_xz, to_world, turn, velocity, wrap
from dany.engine.motion.skeleton import FEET, PELVIS, TORSO, heading, rotate_y, torso_xz
from dany.engine.motion.take import Take


@dataclass(frozen=True)
class Placement:
    """Partner pelvis offset in the lead's heading frame (metres), relative heading (radians), spacing."""

    lateral: float = 0.0  # towards the lead's left
    forward: float = 0.8  # in front of the lead
    relative_heading: float = math.pi  # partner heading minus lead heading: face to face
    heading_smoothing_s: float = 0.5  # time constant of the lead heading the offset follows
    min_gap: float = 0.25  # m: the closest the real pairs' torsos come (horizontal); a hard floor
    distance: float = 0.8  # m: the real pairs' median pelvis distance, which the pull keeps

    @classmethod
    def fit(cls, takes: Sequence[Take]) -> Placement:
        """Median offset, circular-mean relative heading and the closest torso gap over the pairs."""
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
        gap = float(np.linalg.norm(torso_xz(partner) - torso_xz(lead), axis=-1).min())
        distance = float(np.median(np.linalg.norm(off, axis=-1)))
        return cls(float(np.median(lateral)), float(np.median(forward)), rel, min_gap=gap, distance=distance)

    def offset_world(self, lead_heading: np.ndarray) -> np.ndarray:
        """Partner pelvis offset (..., 2) as world (x, z) for the lead heading(s)."""
        h = np.asarray(lead_heading, dtype=np.float64)
        x = self.lateral * np.cos(h) + self.forward * np.sin(h)
        z = -self.lateral * np.sin(h) + self.forward * np.cos(h)
        return np.stack([x, z], axis=-1)


TROUPE_GAP = 0.5  # m: the closest two partners' torsos come (horizontal), side by side with room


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


def _gain(time_s: float, fps: float) -> float:
    """Per-frame share of an error closed by a first-order pull with this time constant."""
    return 1.0 - math.exp(-1.0 / max(1e-6, time_s * fps))


class FootPlanter:
    """Causal root placement from the partner's own steps, with the supporting foot planted.

    While a foot touches the floor it stays put and the pelvis moves over it (the
    root follows from the foot); between supports the root travels with the decoded
    velocity. Either way a pull towards the target (the lead's position plus the
    learnt offset) keeps the couple together: slow while planted, faster in the air.
    A torso closer to the lead's than ``min_gap`` is pushed straight out to it.
    """

    def __init__(
        self,
        fps: float,
        *,
        contact_height: float = 0.04,  # above the recent floor
        floor_window_s: float = 2.0,
        planted_time_s: float = 3.0,
        swing_time_s: float = 1.0,
        feet: tuple[int, ...] = FEET,
    ) -> None:
        self.fps = fps
        self.contact_height = contact_height
        self.planted_gain = _gain(planted_time_s, fps)
        self.swing_gain = _gain(swing_time_s, fps)
        self.feet = list(feet)
        self.floor_frames = max(1, round(floor_window_s * fps))
        self.reset()

    def reset(self) -> None:
        self.root: np.ndarray | None = None
        self.torso: np.ndarray | None = None  # the torso's floor position (2,) after the last step
        self.support: int | None = None  # index into feet of the planted joint
        self.support_xz: np.ndarray | None = None
        self.lows: deque[float] = deque(maxlen=self.floor_frames)

    def step(
        self, pose: np.ndarray, goal: np.ndarray, facing: float, keep_out: Sequence[tuple[np.ndarray, float]]
    ) -> np.ndarray:
        """The pelvis floor position (2,) for one model frame (25, 3) facing `facing`, pulled to `goal`.

        `keep_out`: (point (2,), gap) pairs, torsos the partner's torso stays `gap` away from; the
        last one (the lead) holds exactly, the others up to what it leaves."""
        goal = np.asarray(goal, dtype=np.float64)
        feet = rotate_y(pose[self.feet].astype(np.float64), facing)[:, [0, 2]]  # pelvis-relative, world axes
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
            root = goal
        elif support is not None and support == self.support and self.support_xz is not None:
            root = self.support_xz - feet[support]  # the foot stays put, the body moves over it
            root = root + self.planted_gain * (goal - root)
        else:
            c, s = math.cos(facing), math.sin(facing)
            vx, vz = velocity(pose, self.fps).astype(np.float64)
            root = self.root + np.array([c * vx + s * vz, -s * vx + c * vz])
            root = root + self.swing_gain * (goal - root)
        torso = rotate_y(body(pose)[list(TORSO)].mean(axis=0).astype(np.float64)[None, None], facing)[
            0, 0, [0, 2]
        ]
        for _ in range(2 if len(keep_out) > 1 else 1):  # twice: a push from one may go into another
            for point, gap in keep_out:
                if gap > 0:
                    root = self._keep_out(root, goal, torso, point, gap)
        self.root = root
        self.torso = root + torso
        self.support = support
        self.support_xz = root + feet[support] if support is not None else None
        return root

    @staticmethod
    def _keep_out(
        root: np.ndarray, goal: np.ndarray, torso: np.ndarray, other: np.ndarray, gap: float
    ) -> np.ndarray:
        """The root moved so the torso (root-relative, world axes) is at least `gap` from `other`,
        straight away from it."""
        mine = root + torso
        away = mine - other
        dist = float(np.hypot(*away))
        if dist >= gap:
            return root
        if dist < 1e-6:  # right on top: step out towards where the partner should stand
            away = goal - other
            norm = float(np.hypot(*away))
            away = away / norm if norm > 1e-6 else np.array([0.0, 1.0])
        else:
            away = away / dist
        return root + (other + gap * away - mine)


class Placer:
    """Stands decoded partner frames beside the lead, frame by frame and causally.

    Position: `FootPlanter` over the partner's own steps, pulled towards a point at
    the real pairs' median distance from the lead, in a direction halfway between
    where the partner is and where the learnt offset would put it (so the partner
    may circle the lead, but drifts back in front of it), never closer than the
    learnt torso gap. Facing: the partner's own turns, pulled halfway between facing
    the lead and the lead's smoothed heading plus the learnt relative heading.
    `slot` turns the learnt offset about the lead (radians): a troupe's places.
    """

    def __init__(
        self,
        placement: Placement,
        fps: float,
        *,
        slot: float = 0.0,
        turn_time_s: float = 0.6,
        free_bearing: float = 0.5,
    ) -> None:
        self.placement = placement
        self.fps = fps
        self.slot = slot
        self.turn_gain = _gain(turn_time_s, fps)
        self.free_bearing = free_bearing
        self.heading = HeadingFilter(placement.heading_smoothing_s, fps)
        self.planter = FootPlanter(fps)
        self.facing: float | None = None

    def _goal(self, lead_root: np.ndarray, offset: np.ndarray, root: np.ndarray | None) -> np.ndarray:
        learnt = offset / max(1e-6, float(np.hypot(*offset)))
        if root is None:
            return lead_root + self.placement.distance * learnt
        here = root - lead_root
        norm = float(np.hypot(*here))
        here = here / norm if norm > 1e-6 else learnt
        way = self.free_bearing * here + (1.0 - self.free_bearing) * learnt
        way = way / max(1e-6, float(np.hypot(*way)))
        return lead_root + self.placement.distance * way

    def _facing(self, turned: float, lead_root: np.ndarray, along: float, root) -> float:
        """The heading after a frame's own turn `turned`, pulled towards the lead (see the class)."""
        goal = complex(math.cos(along), math.sin(along))
        if root is not None:
            to_lead = lead_root - root
            if float(np.hypot(*to_lead)) > 1e-6:
                goal += complex(*reversed(to_lead / np.hypot(*to_lead)))  # (z, x) -> angle atan2(x, z)
        g = math.atan2(goal.imag, goal.real)
        if self.facing is None:
            return g
        f = self.facing + turned
        return float(wrap(f + self.turn_gain * float(wrap(g - f))))

    def place(
        self, frame: np.ndarray, lead: np.ndarray, keep_out: Sequence[tuple[np.ndarray, float]] = ()
    ) -> np.ndarray:
        """World joints (24, 3) of one model frame (25, 3) beside one lead frame (24, 3), the next in
        time: clear of the lead and of `keep_out` ((point, gap) pairs). The torso's floor position is
        then `planter.torso`."""
        lead = lead[None]
        lead_h = self.heading(heading(lead))
        lead_root = root_xz(lead)[0].astype(np.float64)
        offset = self.placement.offset_world(lead_h + self.slot)[0]
        along = float(lead_h[0]) + self.placement.relative_heading
        self.facing = self._facing(float(turn(frame, self.fps)), lead_root, along, self.planter.root)
        goal = self._goal(lead_root, offset, self.planter.root)
        away = [*keep_out, (torso_xz(lead)[0], self.placement.min_gap)]  # the lead's last: it holds
        root = self.planter.step(frame, goal, self.facing, away)
        return to_world(frame, root, np.float64(self.facing)).astype(np.float32)

    def __call__(self, frames: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """World joints (T, 24, 3) for model frames (T, 25, 3) beside lead world joints (T, 24, 3)."""
        return np.stack([self.place(frame, pose) for frame, pose in zip(frames, lead, strict=True)])


def slots(partners: int) -> list[float]:
    """Bearings (radians, about the lead, from the learnt offset) of a troupe's places: evenly spread,
    centred on the learnt offset, 60 degrees apart until they go all round."""
    spread = min(math.pi / 3, 2 * math.pi / partners)
    return [(i - (partners - 1) / 2) * spread for i in range(partners)]


class Floor:
    """Where a stream's partners stand: a Placer each.

    Together (a troupe), each partner has its own slot around the lead, and no torso
    comes closer than `gap` to another partner's (as it stood at its latest frame) nor
    closer than the learnt gap to the lead's. Apart, each is placed as if it danced
    alone with the lead (batched solos).
    """

    def __init__(
        self, placement: Placement, fps: float, partners: int, *, together: bool, gap: float = TROUPE_GAP
    ):
        self.together, self.gap = together, gap
        bearings = slots(partners) if together else [0.0] * partners
        self.placers = [Placer(placement, fps, slot=b) for b in bearings]

    def frame(self, frames: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """World joints (P, 24, 3) of every partner's next model frame (P, 25, 3) beside one lead frame (24, 3)."""
        if not self.together:
            return np.stack([placer.place(f, lead) for placer, f in zip(self.placers, frames, strict=True)])
        out = []
        for i, (placer, f) in enumerate(zip(self.placers, frames, strict=True)):
            others = [
                (p.planter.torso, self.gap)
                for j, p in enumerate(self.placers)
                if j != i and p.planter.torso is not None
            ]
            out.append(placer.place(f, lead, others))
        return np.stack(out)

    def __call__(self, frames: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """World joints (P, T, 24, 3) for every partner's model frames (P, T, 25, 3) beside the lead (T, 24, 3)."""
        return np.stack([self.frame(frames[:, t], lead[t]) for t in range(frames.shape[1])], axis=1)
