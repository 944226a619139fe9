"""Where the partner stands and faces, relative to the lead, learned from pair data.

The decoded partner carries its own root motion (`pose.ROOT_MOTION`): steps in its
heading frame and turns. `Placer` integrates them, frame by frame and causally,
and adds three things the codes cannot know: a slow pull towards where the real
pairs' follower stands given what the lead is doing (`spacing`) and the relative
heading they keep (so the couple comes together and apart as the pairs do), a
planted foot that stays where it touched down, and a hard floor on the torso
distance to the lead (the real pairs' closest), so the partner never stands
inside the lead. On the placed world frames the touching feet are then pinned
(`footlock`) and the hands closed on the lead's where they come near (`handhold`).
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dany.engine.motion.footlock import CONTACT_HEIGHT_M, FLOOR_WINDOW_S, FloorLevel, FootLock
from dany.engine.motion.handhold import HandHold
from dany.engine.motion.lag import follow_gain
from dany.engine.motion.pose import root_xz, to_world, turn, velocity, wrap
from dany.engine.motion.skeleton import FEET, PELVIS, TORSO, heading, torso_xz
from dany.engine.motion.spacing import Spacing, SpacingTracker, partner_offsets
from dany.engine.motion.take import Take


@dataclass(frozen=True)
class Placement:
    """Partner pelvis offset in the lead's heading frame (metres), relative heading (radians), spacing."""

    lateral: float = 0.0  # towards the lead's left
    forward: float = 0.8  # in front of the lead
    relative_heading: float = math.pi  # partner heading minus lead heading: face to face
    heading_smoothing_s: float = 0.5  # time constant of the lead heading the offset follows
    min_gap: float = 0.25  # m: the closest the real pairs' torsos come (horizontal); a hard floor
    distance: float = 0.8  # m: the real pairs' median pelvis distance (the pull aims GOAL_STRETCH times it)
    spacing: Spacing | None = None  # where the partner stands read from the lead; None: the offset above

    @classmethod
    def fit(cls, takes: Sequence[Take]) -> Placement:
        """Median offset, circular-mean relative heading and the closest torso gap over the pairs."""
        pairs = [t for t in takes if t.partner is not None]
        if not pairs:
            return cls()
        lead = np.concatenate([t.lead for t in pairs])
        partner = np.concatenate([t.partner for t in pairs])
        lateral, forward, distance = np.median(partner_offsets(lead, partner), axis=0).tolist()
        rel = float(np.angle(np.exp(1j * (heading(partner) - heading(lead))).mean()))
        gap = float(np.linalg.norm(torso_xz(partner) - torso_xz(lead), axis=-1).min())
        return cls(lateral, forward, rel, min_gap=gap, distance=distance, spacing=Spacing.fit(pairs))

    def offset_world(
        self, lead_heading: float, spot: tuple[float, float] | None = None
    ) -> tuple[float, float]:
        """Partner pelvis offset as world (x, z) for a lead heading (radians): the learnt one, or
        `spot` (lateral, forward) in the lead's heading frame."""
        lateral, forward = spot if spot is not None else (self.lateral, self.forward)
        c, s = math.cos(lead_heading), math.sin(lead_heading)
        return lateral * c + forward * s, -lateral * s + forward * c


TROUPE_GAP = 0.5  # m: the closest two partners' torsos come (horizontal), side by side with room
# s: how fast the partner's facing is pulled towards the lead. Chosen on training takes (05, 11, 02;
# 2 seeds) for the three-codebook model, whose own turns are livelier: at lambda 0.5 / 0 it faced
# the lead within 39 / 80 degrees at 0.6 s, 32 / 69 at 0.4, 27 / 60 at 0.25 (the real follower:
# 22), but at 0.25 the couple stood closer (0.39 statures at lambda 0 against 0.46 at 0.4; real 0.52)
TURN_TIME_S = 0.4
# The facing goal's weight on facing the lead, against the lead's smoothed heading plus the learnt
# relative heading (1 - FACE_LEAD). Chosen on training takes (05, 11, 02; 2 seeds; lambda 0.5, 4
# drafts): 0.5 faced the lead within 30.9 degrees (FID_k 144.7, FID_g 53.6, FID_cd 4.81), 0.75
# within 22.7 (144.4, 55.8, 4.68), 1 within 24.6 (154.9, 58.2, 3.99); the real follower 22.0
FACE_LEAD = 0.75
RECENT_FRAMES = 16  # world frames a Placer keeps of what it placed (the rhythm scoring's history)
# The pull's goal lies this many times the pairs' median distance from the lead: the partner's own
# steps carry it in faster than the pull brings it back, so it settles nearer than its goal.
# Chosen on training takes (05, 11, 02; 2 seeds; lambda 0.5) with the model of 2026-12-24, x1 /
# x1.25: couple distance 0.440 / 0.540 statures (the real follower 0.523), FID_k 128.0 / 124.2,
# FID_g 37.8 / 36.7, FID_cd 4.31 / 3.67, foot sliding 0.328 / 0.346, bearing 32.4 / 28.6 deg
GOAL_STRETCH = 1.25


@dataclass(frozen=True)
class Pull:
    """How a Placer pulls the partner towards where it should stand: the time constants (s) while a
    foot is planted and between supports, how far the goal's direction turns towards where the
    partner is (1) rather than where it should stand (0), and the time constant (s) over which the
    pull's gain goes over from its planted to its swing value and back as the feet lift and land
    (0: at once, on the frame a foot lands or the last one lifts)."""

    planted_s: float
    swing_s: float
    free_bearing: float
    blend_s: float = 0.0


# With the one learnt offset (a model without `Placement.spacing`). Chosen on training takes (05, 11,
# 02; 2 seeds; lambda 0.5, forecast, 4 drafts), planted / swing: 3 / 1 s (until 2026-12-21) FID_k
# 133, FID_g 40.7, FID_cd 4.64, foot sliding 0.315, distance 0.422 statures, bearing 42.7 deg; 2 /
# 0.25 s 110, 40.9, 3.98, 0.336, 0.441, 37.7; 1.5 / 0.25 s 124, 35.9, 4.16, 0.359; 1 / 0.25 s 115,
# 36.7, 4.49, 0.403; 1.5 / 0.5 s 121, 36.3, 4.53, 0.355 (the real follower: foot sliding 0.315,
# distance 0.523, bearing 13.8 deg)
FIXED_PULL = Pull(planted_s=2.0, swing_s=0.25, free_bearing=0.5)
# With the spot read from the lead, which moves as the couple comes together and apart. Training
# takes 05, 11, 02 (the spacing fitted without them; 4 seeds; lambda 0.5), planted 2 s, bearing
# 0.75 / 0.5 / 0.25 / 0: FID_cd 2.13 / 1.27 / 1.04 / 1.06, FID_k 152.6 / 134.6 / 125.8 / 127.8, BAS
# 0.334 / 0.314 / 0.327 / 0.296, foot sliding 0.343 / 0.370 / 0.374 / 0.369 (the fixed offset: 3.24,
# 135.6, 0.377, 0.390). Then, bearing 0.25, planted 2 / 4 s: foot sliding 0.374 / 0.357, FID_cd 1.04
# / 1.23, FID_k 125.8 / 130.8, FID_g 39.7 / 36.4; held out (take_03, take_10, seeds 6-11) 0.359 /
# 0.336 (the real follower 0.279), FID_cd 1.22 / 1.17, FID_k 245 / 211: the spot moves, and a pull
# while a foot is planted drags it (6 s: 0.351 / 0.320, but the couple's distance 0.03-0.04
# statures further from the real pairs', nearer on the training takes and farther held out).
# Then, planted 4 s, swing 0.15 / 0.25 / 0.5 s: pelvis jolt 81 / 57 / 40 m/s^2 (the real follower
# 24), FID_cd 1.16 / 1.25 / 1.29, FID_g 38.4 / 37.5 / 39.7, BAS 0.322 / 0.310 / 0.333, foot sliding
# 0.363 / 0.357 / 0.352; held out over seeds 0-17, 0.25 / 0.5 s: jolt 60.4 / 41.8, FID_cd 1.21 /
# 1.36, FID_g 38.4 / 36.4, foot sliding 0.332 / 0.314, FID_k 243 / 243, bearing 29 / 35 deg.
# Then (2026-12-25, evening) the jolt traced: the real follower's own frames placed (training takes
# 05, 11, 02) jolt 45 m/s^2 against their own 24; 36 planted with no pull at all, 24-26 with the
# root on the decoded steps alone (no foot planted), so about a third is the pull's gain stepping
# 16-fold on the frame a foot lands or the last one lifts. Eased over 0.1 s (`Pull.blend_s`), with
# the swing pull 0.25 / 0.5 s (DanY, training takes, seeds 4-11, lambda 0.5; switched at once,
# swing 0.5 s in brackets): pelvis jolt 33.8 / 32.0 (41.9), FID_k 110.7 / 134.9 (126.1), FID_g 43.3
# / 43.5 (46.1), FID_cd 1.28 / 1.43 (1.33), foot sliding 0.346 / 0.339 (0.341); 0.15 / 0.2 s eased
# over 0.1 / 0.15 s no better. Held out: docs/design.md, "The pull's gain eased".
READ_PULL = Pull(planted_s=4.0, swing_s=0.25, free_bearing=0.25, blend_s=0.1)
# s: the pelvis's floor velocity is low-passed with this time constant. Planted, the root follows the
# supporting foot; between supports, the decoded velocity; and the pull changes its gain when a foot
# lands: the real follower's own frames placed so had a pelvis jolt (horizontal acceleration p95) of
# 67-85 m/s^2 against its 23-24 (takes 03, 05, 10), 53-66 at 0.02 s, 42-51 at 0.03. Training takes
# (05, 11, 02; 2 seeds; lambda 0.5), 0 / 0.02 / 0.03 / 0.05 / 0.1 s: FID_k 124.2 / 112.3 / 104.7 /
# 101.4 / 107.5, FID_g 36.7 / 40.7 / 39.9 / 38.1 / 39.8, BAS 0.344 / 0.354 / 0.355 / 0.315 / 0.301,
# FID_cd 3.67 / 3.47 / 3.59 / 3.62 / 3.80, foot sliding 0.346 / 0.351 / 0.359 / 0.391 / 0.405,
# bearing 28.6 / 26.0 / 25.7 / 31.3 / 30.7 deg. 0.02 and 0.03 alike there. Smoothing costs the
# drafts some of their hold on the beat (tests/test_rhythm.py's click track, 8 seeds, lift over the
# null with 4 drafts over 1: 0.288 at 0, 0.279 at 0.01, 0.229 at 0.02, 0.238 at 0.03); on Vibe Ace
# (held out, seeds 3-8, lambda 0.5) the lift over the null was 0.179 at 0, 0.176 at 0.02, 0.118 at
# 0.03: so 0.02.
ROOT_SMOOTHING_S = 0.02


class HeadingFilter:
    """Causal smoothing of the lead's heading (on the unit circle), frame by frame."""

    def __init__(self, time_constant_s: float, fps: float) -> None:
        self.keep = math.exp(-1.0 / max(1e-6, time_constant_s * fps))
        self.state: complex | None = None

    def __deepcopy__(self, memo: dict) -> HeadingFilter:
        return copy.copy(self)  # its state is one immutable number

    def step(self, h: float) -> float:
        """The smoothed heading after one more frame's heading h (radians)."""
        z = complex(math.cos(h), math.sin(h))
        self.state = z if self.state is None else self.keep * self.state + (1 - self.keep) * z
        return math.atan2(self.state.imag, self.state.real)


class FootPlanter:
    """Causal root placement from the partner's own steps, with the supporting foot planted.

    While a foot touches the floor it stays put and the pelvis moves over it (the
    root follows from the foot); between supports the root travels with the decoded
    velocity. Either way a pull towards the target (the lead's position plus the
    learnt offset) keeps the couple together: slow while planted, faster in the air.
    The root's step from frame to frame is then low-passed over ``smoothing_s``
    (`ROOT_SMOOTHING_S`; the foot lock pins the feet afterwards), so switching between
    these does not jolt the pelvis. A torso closer to the lead's than ``min_gap`` is
    pushed straight out to it.
    """

    def __init__(
        self,
        fps: float,
        *,
        contact_height: float = CONTACT_HEIGHT_M,
        floor_window_s: float = FLOOR_WINDOW_S,
        planted_time_s: float = FIXED_PULL.planted_s,
        swing_time_s: float = FIXED_PULL.swing_s,
        blend_time_s: float = FIXED_PULL.blend_s,
        smoothing_s: float | None = None,
        feet: tuple[int, ...] = FEET,
    ) -> None:
        self.fps = fps
        self.smooth_gain = follow_gain(
            ROOT_SMOOTHING_S if smoothing_s is None else smoothing_s, fps
        )  # 0 s: 1, off
        self.contact_height, self.floor_window_s = contact_height, floor_window_s
        self.planted_gain = follow_gain(planted_time_s, fps)
        self.swing_gain = follow_gain(swing_time_s, fps)
        self.blend_gain = follow_gain(blend_time_s, fps) if blend_time_s > 0 else None  # None: switched
        self.feet = list(feet)
        self.reset()

    def __deepcopy__(self, memo: dict) -> FootPlanter:
        """A planter that goes on from this one's state on its own (its other state is immutable)."""
        new = copy.copy(self)
        new.floor = copy.deepcopy(self.floor)
        return new

    def reset(self) -> None:
        self.root: np.ndarray | None = None
        self.velocity: tuple[float, float] | None = None  # the pelvis's smoothed floor step (m a frame)
        self.torso: np.ndarray | None = None  # the torso's floor position (2,) after the last step
        self.support: int | None = None  # index into feet of the planted joint
        self.support_xz: np.ndarray | None = None
        self.airborne: float | None = None  # the pull's gain between planted (0) and swing (1)
        self.floor = FloorLevel(self.fps, self.contact_height, self.floor_window_s)

    def step(
        self,
        pose: np.ndarray,
        goal: tuple[float, float],
        facing: float,
        keep_out: Sequence[tuple[Sequence[float], float]],
    ) -> tuple[float, float]:
        """The pelvis floor position (x, z) for one model frame (25, 3) facing `facing`, pulled to `goal`.

        `keep_out`: (point (x, z), gap) pairs, torsos the partner's torso stays `gap` away from;
        the last one (the lead) holds exactly, the others up to what it leaves. Plain float
        arithmetic: a frame is a few dozen numbers, far below what numpy pays off for."""
        p = pose.tolist()
        c, s = math.cos(facing), math.sin(facing)
        gx, gz = float(goal[0]), float(goal[1])
        feet = [(c * p[j][0] + s * p[j][2], -s * p[j][0] + c * p[j][2]) for j in self.feet]  # world axes
        height = [p[j][1] + p[PELVIS][1] for j in self.feet]  # world heights of the foot joints
        floor = self.floor.touch_below(height)
        touching = [h < floor for h in height]
        # Keep the planted joint while it touches (hysteresis), else plant the lowest touching one.
        support = self.support if self.support is not None and touching[self.support] else None
        if support is None and any(touching):
            support = min((h, i) for i, h in enumerate(height) if touching[i])[1]
        planted_gain, swing_gain = self.planted_gain, self.swing_gain
        if self.blend_gain is not None:  # one gain, eased from planted to swing and back
            air = 0.0 if support is not None else 1.0
            was = air if self.airborne is None else self.airborne
            self.airborne = was + self.blend_gain * (air - was)
            planted_gain = swing_gain = planted_gain + (swing_gain - planted_gain) * self.airborne
        if self.root is None:
            rx, rz = gx, gz
        elif support is not None and support == self.support and self.support_xz is not None:
            rx, rz = self.support_xz[0] - feet[support][0], self.support_xz[1] - feet[support][1]
            rx, rz = rx + planted_gain * (gx - rx), rz + planted_gain * (gz - rz)
        else:
            vx, vz = velocity(pose, self.fps).tolist()
            rx, rz = self.root[0] + c * vx + s * vz, self.root[1] - s * vx + c * vz
            rx, rz = rx + swing_gain * (gx - rx), rz + swing_gain * (gz - rz)
        if self.root is not None and self.smooth_gain < 1.0:
            vx, vz = rx - self.root[0], rz - self.root[1]
            if self.velocity is not None:
                k = self.smooth_gain
                vx, vz = (
                    self.velocity[0] + k * (vx - self.velocity[0]),
                    self.velocity[1] + k * (vz - self.velocity[1]),
                )
            self.velocity = (vx, vz)
            rx, rz = self.root[0] + vx, self.root[1] + vz
        bx = sum(p[j][0] for j in TORSO) / len(TORSO)
        bz = sum(p[j][2] for j in TORSO) / len(TORSO)
        torso = (c * bx + s * bz, -s * bx + c * bz)
        for _ in range(2 if len(keep_out) > 1 else 1):  # twice: a push from one may go into another
            for point, gap in keep_out:
                if gap > 0:
                    rx, rz = self._keep_out((rx, rz), (gx, gz), torso, point, gap)
        self.root = (rx, rz)
        self.torso = (rx + torso[0], rz + torso[1])
        self.support = support
        self.support_xz = (rx + feet[support][0], rz + feet[support][1]) if support is not None else None
        return self.root

    @staticmethod
    def _keep_out(
        root: tuple[float, float],
        goal: tuple[float, float],
        torso: tuple[float, float],
        other: Sequence[float],
        gap: float,
    ) -> tuple[float, float]:
        """The root moved so the torso (root-relative, world axes) is at least `gap` from `other`,
        straight away from it."""
        mx, mz = root[0] + torso[0], root[1] + torso[1]
        ax, az = mx - other[0], mz - other[1]
        dist = math.hypot(ax, az)
        if dist >= gap:
            return root
        if dist < 1e-6:  # right on top: step out towards where the partner should stand
            ax, az = goal[0] - other[0], goal[1] - other[1]
            norm = math.hypot(ax, az)
            ax, az = (ax / norm, az / norm) if norm > 1e-6 else (0.0, 1.0)
        else:
            ax, az = ax / dist, az / dist
        return root[0] + other[0] + gap * ax - mx, root[1] + other[1] + gap * az - mz


class Placer:
    """Stands decoded partner frames beside the lead, frame by frame and causally.

    Position: `FootPlanter` over the partner's own steps, pulled towards a point at
    `GOAL_STRETCH` times the distance the partner should keep from the lead, in a direction between
    where the partner is and where it should stand (so the partner may circle the lead, but drifts
    back), never closer than the learnt torso gap. Where it should stand and how far: read from the
    lead's recent motion frame by frame (`Placement.spacing`, a `SpacingTracker`), or for a model
    without one the pairs' median offset and distance; how fast: `Pull` (`READ_PULL` or
    `FIXED_PULL`). Facing: the partner's own turns, pulled towards facing the lead (weight
    FACE_LEAD) and the lead's smoothed heading plus the learnt relative heading.
    `slot` turns the learnt offset about the lead (radians): a troupe's places.
    """

    def __init__(
        self,
        placement: Placement,
        fps: float,
        *,
        slot: float = 0.0,
        turn_time_s: float = TURN_TIME_S,
        pull: Pull | None = None,
        lock_feet: bool = True,
        hold_hands: bool = True,
    ) -> None:
        self.placement = placement
        self.fps = fps
        self.slot = slot
        self.turn_gain = follow_gain(turn_time_s, fps)
        if pull is None:
            pull = FIXED_PULL if placement.spacing is None else READ_PULL
        self.pull = pull
        self.heading = HeadingFilter(placement.heading_smoothing_s, fps)
        self.spacing = SpacingTracker(placement.spacing, fps) if placement.spacing is not None else None
        self.planter = FootPlanter(
            fps, planted_time_s=pull.planted_s, swing_time_s=pull.swing_s, blend_time_s=pull.blend_s
        )
        # every touching foot pinned after the root is placed; off for the lead's own motion placed
        # as a partner (copy and mirror references), whose feet are real
        self.lock = FootLock(fps) if lock_feet else None
        # the partner's hands closed on the lead's where they come near; in a troupe one partner's
        self.hands = HandHold(fps) if hold_hands else None
        self.facing: float | None = None
        self.recent: deque[np.ndarray] = deque(maxlen=RECENT_FRAMES)  # the last world frames placed

    def __deepcopy__(self, memo: dict) -> Placer:
        """A placer that goes on from this one's state on its own, as a unit's drafts and a forecast
        unit are tried: the settings are shared, the changing state copied (the frames placed so
        far shared, since none is ever changed; a whole deep copy cost about 3x as much)."""
        new = copy.copy(self)
        new.heading, new.planter = copy.deepcopy(self.heading), copy.deepcopy(self.planter)
        new.spacing = copy.deepcopy(self.spacing)
        new.lock = copy.deepcopy(self.lock)
        new.hands = copy.deepcopy(self.hands)
        new.recent = deque(self.recent, maxlen=self.recent.maxlen)
        return new

    def _goal(
        self, lead_root: tuple[float, float], offset: tuple[float, float], distance: float, root
    ) -> tuple[float, float]:
        n = max(1e-6, math.hypot(*offset))
        lx, lz = offset[0] / n, offset[1] / n  # the learnt direction
        d = distance * GOAL_STRETCH
        if root is None:
            return lead_root[0] + d * lx, lead_root[1] + d * lz
        hx, hz = root[0] - lead_root[0], root[1] - lead_root[1]
        norm = math.hypot(hx, hz)
        hx, hz = (hx / norm, hz / norm) if norm > 1e-6 else (lx, lz)
        b = self.pull.free_bearing
        wx, wz = b * hx + (1.0 - b) * lx, b * hz + (1.0 - b) * lz
        n = max(1e-6, math.hypot(wx, wz))
        return lead_root[0] + d * wx / n, lead_root[1] + d * wz / n

    def _facing(self, turned: float, lead_root: tuple[float, float], along: float, root) -> float:
        """The heading after a frame's own turn `turned`, pulled towards the lead (see the class)."""
        goal = complex(math.cos(along), math.sin(along)) * (1.0 - FACE_LEAD)
        if root is not None:
            tx, tz = lead_root[0] - root[0], lead_root[1] - root[1]
            n = math.hypot(tx, tz)
            if n > 1e-6:
                goal += complex(tz / n, tx / n) * FACE_LEAD  # (z, x) -> angle atan2(x, z)
        g = math.atan2(goal.imag, goal.real)
        if self.facing is None:
            return g
        f = self.facing + turned
        return wrap(f + self.turn_gain * wrap(g - f))

    def step(
        self,
        frame: np.ndarray,
        turned: float,
        lead: LeadMarks,
        lead_joints: np.ndarray,
        keep_out: Sequence[tuple[Sequence[float], float]] = (),
    ) -> tuple[tuple[float, float], float]:
        """Place the next model frame (25, 3), whose own turn is `turned`, beside the lead frame of
        the same instant (its marks and world joints (24, 3)): its pelvis floor position (x, z) and
        facing, clear of the lead and of `keep_out` ((point, gap) pairs). The torso's floor position
        is then `planter.torso`."""
        lead_h = self.heading.step(lead.heading)
        pl = self.placement
        if self.spacing is not None:
            lateral, forward, distance = self.spacing.step(lead_joints)
            offset = pl.offset_world(lead_h + self.slot, (lateral, forward))
        else:
            offset, distance = pl.offset_world(lead_h + self.slot), pl.distance
        self.facing = self._facing(turned, lead.root, lead_h + pl.relative_heading, self.planter.root)
        goal = self._goal(lead.root, offset, distance, self.planter.root)
        away = [*keep_out, (lead.torso, pl.min_gap)]  # the lead's last: it holds
        return self.planter.step(frame, goal, self.facing, away), self.facing

    def __call__(self, frames: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """World joints (T, 24, 3) for model frames (T, 25, 3) beside lead world joints (T, 24, 3)."""
        placed = [
            self.step(f, a, m, j)
            for f, a, m, j in zip(
                frames, turn(frames, self.fps).tolist(), lead_marks(lead), lead, strict=True
            )
        ]
        return self.world(frames, placed, lead)

    def world(
        self, frames: np.ndarray, placed: list[tuple[tuple[float, float], float]], lead: np.ndarray
    ) -> np.ndarray:
        """World joints (T, 24, 3) of model frames (T, 25, 3) at their placed (root, facing)s beside the
        lead's (T, 24, 3): feet pinned, hands held."""
        world = _world(frames, placed)
        if len(world):  # none when every frame was placed one by one (forecast)
            if self.lock is not None:
                world = np.stack([self.lock(pose) for pose in world])
            if self.hands is not None:
                world = np.stack([self.hands(pose, other) for pose, other in zip(world, lead, strict=True)])
        self.recent.extend(world)
        return world


@dataclass(frozen=True)
class LeadMarks:
    """What placement needs of one lead frame: its heading (radians), pelvis and torso floor positions (x, z)."""

    heading: float
    root: tuple[float, float]
    torso: tuple[float, float]


def lead_marks(lead: np.ndarray) -> list[LeadMarks]:
    """The marks of each lead frame of (T, 24, 3), computed together."""
    return [
        LeadMarks(h, tuple(r), tuple(t))
        for h, r, t in zip(
            heading(lead).tolist(), root_xz(lead).tolist(), torso_xz(lead).tolist(), strict=True
        )
    ]


def _world(frames: np.ndarray, placed: list[tuple[tuple[float, float], float]]) -> np.ndarray:
    """World joints (T, 24, 3) of model frames (T, 25, 3) at their placed (root, facing)s."""
    roots = np.array([r for r, _ in placed], dtype=np.float64).reshape(len(frames), 2)
    facings = np.array([f for _, f in placed], dtype=np.float64)
    return to_world(frames, roots, facings).astype(np.float32)


def slots(partners: int) -> list[float]:
    """Bearings (radians, about the lead, from the learnt offset) of a troupe's places: evenly spread,
    centred on the learnt offset, 60 degrees apart until they go all round."""
    spread = min(math.pi / 3, 2 * math.pi / partners)
    return [(i - (partners - 1) / 2) * spread for i in range(partners)]


class Floor:
    """Where a stream's partners stand: a Placer each.

    Together (a troupe), each partner has its own slot around the lead, and no torso
    comes closer than `gap` to another partner's (as it stood at its latest frame) nor
    closer than the learnt gap to the lead's, and only the partner nearest the lead's front
    takes the lead's hands (a lead has two). Apart, each is placed as if it danced alone
    with the lead (batched solos), hands and all.
    """

    def __init__(
        self, placement: Placement, fps: float, partners: int, *, together: bool, gap: float = TROUPE_GAP
    ):
        self.together, self.gap = together, gap
        bearings = slots(partners) if together else [0.0] * partners
        # a lead has two hands: together, only the partner nearest the front takes them
        front = min(range(partners), key=lambda i: abs(bearings[i]))
        self.placers = [
            Placer(placement, fps, slot=b, hold_hands=not together or i == front)
            for i, b in enumerate(bearings)
        ]

    def frame(self, frames: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """World joints (P, 24, 3) of every partner's next model frame (P, 25, 3) beside one lead frame (24, 3)."""
        return self(frames[:, None], lead[None])[:, 0]

    def __call__(self, frames: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """World joints (P, T, 24, 3) for every partner's model frames (P, T, 25, 3) beside the lead (T, 24, 3)."""
        if not self.together:
            return np.stack([placer(f, lead) for placer, f in zip(self.placers, frames, strict=True)])
        turns = turn(frames, self.placers[0].fps).tolist()  # (P, T)
        placed: list[list] = [[] for _ in self.placers]
        for t, marks in enumerate(lead_marks(lead)):
            for i, placer in enumerate(self.placers):
                others = [
                    (p.planter.torso, self.gap)
                    for j, p in enumerate(self.placers)
                    if j != i and p.planter.torso is not None
                ]
                placed[i].append(placer.step(frames[i, t], turns[i][t], marks, lead[t], others))
        return np.stack(
            [p.world(f, placed_i, lead) for p, f, placed_i in zip(self.placers, frames, placed, strict=True)]
        )
