"""Feet that stay where they touch down: a leg fix-up on placed world joints, frame by frame.

`FootPlanter` keeps one foot joint planted by moving the root over it; the other foot
still moves with the decoded pose while it touches the floor, and slides. `FootLock`
pins every touching foot: while a leg's ankle or toe is within `contact_height` of
the recent floor, its ankle keeps the floor position it touched down at; the knee is
re-solved by two-bone inverse kinematics in the plane of the decoded leg (bone
lengths kept), and the toe moves with the ankle. When the contact ends, or the pinned
ankle would lie further than `max_offset` from the decoded one (the body has moved
on), the offset fades out over `release_frames`. Causal and per frame, so a stream
and an offline run give the same joints.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Iterable

import numpy as np

LEGS = ((1, 4, 7, 10), (2, 5, 8, 11))  # (hip, knee, ankle, toe): left, right (SMPL-24)
CONTACT_HEIGHT_M = 0.04  # a foot joint this close above the recent floor touches it
FLOOR_WINDOW_S = 2.0  # the recent floor: the lowest foot height over this long


class FloorLevel:
    """Where the feet touch, judged from the feet alone: foot joints sit above the floor by a
    skeleton-dependent amount (ankle and toe markers), so the floor is the lowest foot height of
    the last `window_s`, and a joint touches within `contact_height` of it."""

    def __init__(
        self, fps: float, contact_height: float = CONTACT_HEIGHT_M, window_s: float = FLOOR_WINDOW_S
    ) -> None:
        self.contact_height = contact_height
        self.lows: deque[float] = deque(maxlen=max(1, round(window_s * fps)))

    def __deepcopy__(self, memo: dict) -> FloorLevel:
        new = copy.copy(self)  # the settings are shared; the heights seen are the copy's own
        new.lows = deque(self.lows, maxlen=self.lows.maxlen)
        return new

    def touch_below(self, heights: Iterable[float]) -> float:
        """After one more frame's foot joint heights: the height under which a joint touches."""
        self.lows.append(min(heights))
        return min(self.lows) + self.contact_height


def _sub(a: list[float], b: list[float]) -> list[float]:
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def _norm(a: list[float]) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def two_bone(
    hip: list[float], knee: list[float], ankle: list[float], target: list[float]
) -> tuple[list[float], list[float]]:
    """Knee and ankle (x, y, z) moved so the ankle reaches `target` as near as the bone lengths
    allow, the knee in the plane of hip, target and the decoded knee. Plain floats: three points."""
    a, b = _norm(_sub(knee, hip)), _norm(_sub(ankle, knee))
    to = _sub(target, hip)
    c = _norm(to)
    if c < 1e-6 or a < 1e-6 or b < 1e-6:
        return knee, ankle
    u = [v / c for v in to]
    c = min(max(c, abs(a - b) + 1e-4), a + b - 1e-4)
    x = (a * a - b * b + c * c) / (2 * c)  # the knee's distance along hip -> target
    r = math.sqrt(max(a * a - x * x, 0.0))
    hk = _sub(knee, hip)
    along = hk[0] * u[0] + hk[1] * u[1] + hk[2] * u[2]
    pole = [hk[k] - along * u[k] for k in range(3)]  # where the decoded knee points
    n = _norm(pole)
    if n < 1e-6:
        return knee, ankle
    new_knee = [hip[k] + x * u[k] + r * pole[k] / n for k in range(3)]
    return new_knee, [hip[k] + c * u[k] for k in range(3)]


class FootLock:
    """Pins touching feet of placed world joints (24, 3), one frame after another (see the module)."""

    def __init__(
        self,
        fps: float,
        *,
        contact_height: float = CONTACT_HEIGHT_M,
        floor_window_s: float = FLOOR_WINDOW_S,
        max_offset: float = 0.12,
        release_frames: int = 4,
    ) -> None:
        self.floor = FloorLevel(fps, contact_height, floor_window_s)
        self.max_offset = max_offset
        self.release_frames = release_frames
        self.anchor: list[tuple[float, float] | None] = [None, None]  # per leg: the pinned ankle's (x, z)
        self.offset = [(0.0, 0.0), (0.0, 0.0)]  # per leg: what was added to the ankle's (x, z) last frame
        self.fading = [0, 0]  # frames of fade left after a release

    def __deepcopy__(self, memo: dict) -> FootLock:
        """A lock that goes on from this one's state on its own (drafts are placed on copies)."""
        new = copy.copy(self)
        new.floor = copy.deepcopy(self.floor)
        new.anchor, new.offset, new.fading = list(self.anchor), list(self.offset), list(self.fading)
        return new

    def __call__(self, joints: np.ndarray) -> np.ndarray:
        """The frame (24, 3) with its touching feet pinned."""
        p = joints.tolist()
        floor = self.floor.touch_below(p[j][1] for leg in LEGS for j in leg[2:])
        changed = False
        for i, (hip, knee, ankle, toe) in enumerate(LEGS):
            touching = min(p[ankle][1], p[toe][1]) < floor
            hx, hz = p[ankle][0], p[ankle][2]
            if touching and self.anchor[i] is None:
                self.anchor[i] = (hx + self.offset[i][0], hz + self.offset[i][1])  # where it touched down
            if self.anchor[i] is not None:
                ox, oz = self.anchor[i][0] - hx, self.anchor[i][1] - hz
                if not touching or math.hypot(ox, oz) > self.max_offset:
                    self.anchor[i], self.fading[i] = None, self.release_frames
                else:
                    self.offset[i] = (ox, oz)
            if self.anchor[i] is None:
                if self.fading[i] > 0:
                    self.fading[i] -= 1
                    keep = self.fading[i] / (self.fading[i] + 1)
                    self.offset[i] = (self.offset[i][0] * keep, self.offset[i][1] * keep)
                else:
                    self.offset[i] = (0.0, 0.0)
            ox, oz = self.offset[i]
            if ox == 0.0 and oz == 0.0:
                continue
            target = [p[ankle][0] + ox, p[ankle][1], p[ankle][2] + oz]
            new_knee, new_ankle = two_bone(p[hip], p[knee], p[ankle], target)
            p[toe] = [p[toe][k] + new_ankle[k] - p[ankle][k] for k in range(3)]
            p[knee], p[ankle] = new_knee, new_ankle
            changed = True
        return np.array(p, dtype=np.float32) if changed else joints
