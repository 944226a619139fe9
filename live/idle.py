"""Alive while the lead rests: "waiting" units, the partner settling into a stand.

When the lead stops sending, the live session keeps the partner stream going at the
model rate, so a receiver can tell a pause from a dead engine: `IdleFiller` makes one
unit of mode "waiting" per unit slot, the partner easing from the last pose it danced to
a neutral stand (over `settle_s`, smoothstep), placed where it stood, facing where it
faced, at its own size; the lead's last pose is held (`held` true). The units continue the
unit numbers, frame numbers and lead times of the stream; they are made just before they
are due (`due(t)`: the sender's schedule), so the lead's return overtakes at most one.
Before the lead has ever been seen there is no pose to hold: `heartbeat` gives a status-only
record (unit -1, mode "waiting") once a second instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from dany.engine.motion.skeleton import JOINT_NAMES
from dany.engine.runtime.unit import UnitResult
from dany.live.osc_out import WAITING

# A neutral stand, metres: pelvis over the origin, feet on the floor (y = 0), facing +z with
# the left side on +x (the contract's orientation), arms down.
_STAND = {
    "pelvis": (0.0, 0.93, 0.0),
    "left_hip": (0.07, 0.85, 0.0),
    "right_hip": (-0.07, 0.85, 0.0),
    "spine1": (0.0, 1.04, -0.01),
    "left_knee": (0.09, 0.48, 0.01),
    "right_knee": (-0.09, 0.48, 0.01),
    "spine2": (0.0, 1.17, -0.01),
    "left_ankle": (0.09, 0.08, -0.03),
    "right_ankle": (-0.09, 0.08, -0.03),
    "spine3": (0.0, 1.22, 0.0),
    "left_foot": (0.11, 0.02, 0.09),
    "right_foot": (-0.11, 0.02, 0.09),
    "neck": (0.0, 1.45, -0.01),
    "left_collar": (0.07, 1.37, -0.01),
    "right_collar": (-0.07, 1.37, -0.01),
    "head": (0.0, 1.54, 0.04),
    "left_shoulder": (0.18, 1.38, -0.02),
    "right_shoulder": (-0.18, 1.38, -0.02),
    "left_elbow": (0.21, 1.12, -0.03),
    "right_elbow": (-0.21, 1.12, -0.03),
    "left_wrist": (0.23, 0.88, 0.0),
    "right_wrist": (-0.23, 0.88, 0.0),
    "left_hand": (0.23, 0.80, 0.01),
    "right_hand": (-0.23, 0.80, 0.01),
}
STAND = np.array([_STAND[name] for name in JOINT_NAMES], dtype=np.float64)
_J = {name: i for i, name in enumerate(JOINT_NAMES)}
_FEET = [_J[n] for n in ("left_ankle", "right_ankle", "left_foot", "right_foot")]
# bones whose lengths give a body's size whatever its pose
_BONES = [
    (_J[a], _J[b])
    for a, b in (
        ("pelvis", "spine1"),
        ("spine1", "spine2"),
        ("spine2", "spine3"),
        ("spine3", "neck"),
        ("neck", "head"),
        ("left_hip", "left_knee"),
        ("left_knee", "left_ankle"),
        ("right_hip", "right_knee"),
        ("right_knee", "right_ankle"),
    )
]


def _size(pose: np.ndarray) -> float:
    return float(sum(np.linalg.norm(pose[a] - pose[b]) for a, b in _BONES))


def stand_like(pose: np.ndarray) -> np.ndarray:
    """The neutral stand placed where `pose` stands: its pelvis, its facing, its size, its floor."""
    pose = np.asarray(pose, dtype=np.float64)
    across = pose[_J["left_hip"]] - pose[_J["right_hip"]]
    facing = np.cross(across, [0.0, 1.0, 0.0])
    angle = math.atan2(facing[0], facing[2]) if np.hypot(facing[0], facing[2]) > 1e-6 else 0.0
    c, s = math.cos(angle), math.sin(angle)
    scale = float(np.clip(_size(pose) / _size(STAND), 0.6, 1.6))
    body = STAND * scale
    turned = body.copy()
    turned[:, 0] = body[:, 0] * c + body[:, 2] * s
    turned[:, 2] = -body[:, 0] * s + body[:, 2] * c
    floor = float(pose[_FEET, 1].min()) - float(turned[_FEET, 1].min())
    turned += [pose[_J["pelvis"], 0], floor, pose[_J["pelvis"], 2]]  # the stand's pelvis is at x = z = 0
    return turned


class IdleFiller:
    """Makes the "waiting" units while the lead rests (see the module doc)."""

    def __init__(self, fps: float, unit_frames: int, *, settle_s: float = 1.0, ahead_s: float = 0.1) -> None:
        self.fps = float(fps)
        self.unit_frames = unit_frames
        self.settle_s = float(settle_s)
        self.ahead_s = float(ahead_s)  # a unit is made this long before its first frame is due
        self.heartbeat_s = 1.0
        self.active = False
        self.units = 0  # waiting units made
        self._last: UnitResult | None = None  # the newest unit emitted
        self._anchor: tuple[float, float] | None = None  # (lead time, local time) of the last lead unit
        self._from: np.ndarray | None = None  # (P, 24, 3): the partners' poses the rest started from
        self._stand: np.ndarray | None = None
        self._rest_frames = 0  # frames made since the rest began
        self._beat: float | None = None

    def emitted(self, record: UnitResult, now: float) -> None:
        """Note a unit that went out (a lead unit ends the rest)."""
        self._last = record
        if record.mode != WAITING:
            self.active = False
            self._anchor = (float(record.times[0]), now)

    def rest(self) -> None:
        """The lead is not streaming: rest from the next unit on (once a unit has gone out)."""
        if not self.active and self._last is not None and self._last.mode != WAITING:
            self.active = True
            self._from = np.stack([np.asarray(p[-1], dtype=np.float64) for p in self._last.partners])
            self._stand = np.stack([stand_like(pose) for pose in self._from])  # each partner its own
            self._rest_frames = 0

    def due_units(
        self,
        now: float,
        due: Callable[[float], float | None] | None,
        *,
        lam: float,
        dropped_inputs: int,
        music: Callable[[], np.ndarray | None] | None = None,
    ) -> list[UnitResult]:
        """The waiting units due by now (usually none or one)."""
        out: list[UnitResult] = []
        span = (self.unit_frames - 1) / self.fps

        def when(t: float) -> float | None:
            at = due(t) if due is not None else None
            if at is None and self._anchor is not None:  # no schedule: the last lead unit's pace
                at = self._anchor[1] + (t - self._anchor[0])
            return at

        while self.active and self._last is not None:
            t0 = float(self._last.times[-1]) + 1.0 / self.fps
            start = when(t0)
            if start is None or start - self.ahead_s > now:
                break
            skip = 0  # whole units already past (the rest began late): the time grid goes on
            while (end := when(t0 + skip * self.unit_frames / self.fps + span)) is not None and end < now:
                skip += 1
            t0 += skip * self.unit_frames / self.fps
            record = self._unit(t0, lam, dropped_inputs, None if music is None else music())
            self._last = record
            out.append(record)
        return out

    def heartbeat(self, now: float, *, lam: float, dropped_inputs: int) -> UnitResult | None:
        """A status-only "waiting" record once a second while no unit has ever gone out."""
        if self._last is not None:
            return None
        if self._beat is not None and now - self._beat < self.heartbeat_s:
            return None
        self._beat = now
        return UnitResult(-1, False, 0.0, WAITING, lam=lam, dropped_inputs=dropped_inputs)

    def _unit(self, t0: float, lam: float, dropped: int, music: np.ndarray | None) -> UnitResult:
        f = self.unit_frames
        last = self._last
        index = last.index + 1
        k = self._rest_frames + np.arange(1, f + 1)
        u = np.clip(k / (self.settle_s * self.fps), 0.0, 1.0)
        w = (u * u * (3.0 - 2.0 * u))[:, None, None]  # smoothstep
        w = w[None]  # over the partners
        partners = (self._from[:, None] + w * (self._stand - self._from)[:, None]).astype(np.float32)
        self._rest_frames += f
        self.units += 1
        lead = np.repeat(np.asarray(last.lead[-1], dtype=np.float32)[None], f, axis=0)
        return UnitResult(
            index=index,
            aligned=False,
            compute_ms=0.0,
            mode=WAITING,
            lam=lam,
            steps=0,
            dropped_inputs=dropped,
            partner=partners[0],
            troupe=tuple(
                replace(m, partner=p, aligned=False) for m, p in zip(last.troupe, partners[1:], strict=True)
            ),
            lead=lead,
            frames=np.arange(index * f, index * f + f, dtype=np.int64),
            times=t0 + np.arange(f) / self.fps,
            held=np.ones(f, dtype=bool),
            music=music,
        )
