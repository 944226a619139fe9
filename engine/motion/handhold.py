"""Hands that take the lead's: an arm fix-up on placed world joints, frame by frame and causal.

In the CMU pairs the follower's right hand is within 0.15 m of the lead's left on a fifth of the
frames and its left within 0.15 m of the lead's right on one in thirteen: the couple holds hands.
The decoded partner dances at the right distance but its hands go where its own dance takes them,
so it almost never takes a hand held out to it. `HandHold` closes each partner hand on the lead's
opposite hand (right to left, left to right, as a couple facing each other holds) while the two
come within `reach`: the hand goes a share of the way to `HAND_GAP` from the lead's, the share
rising smoothly from nothing at `reach` to all of it at `grip` and eased over `ease_s`, so a hold
takes and lets go without a jump. The arm is re-solved by two-bone inverse kinematics (shoulder,
elbow, wrist; bone lengths kept, the elbow in the plane of the decoded arm) and the hand keeps its
offset from the wrist. A hand out of reach is left exactly as decoded.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from dany.engine.motion.footlock import two_bone
from dany.engine.motion.lag import follow_gain
from dany.engine.motion.skeleton import (
    LEFT_ELBOW,
    LEFT_HAND,
    LEFT_SHOULDER,
    LEFT_WRIST,
    RIGHT_ELBOW,
    RIGHT_HAND,
    RIGHT_SHOULDER,
    RIGHT_WRIST,
)

ARMS = {  # hand: (shoulder, elbow, wrist)
    LEFT_HAND: (LEFT_SHOULDER, LEFT_ELBOW, LEFT_WRIST),
    RIGHT_HAND: (RIGHT_SHOULDER, RIGHT_ELBOW, RIGHT_WRIST),
}
HOLDS = ((RIGHT_HAND, LEFT_HAND), (LEFT_HAND, RIGHT_HAND))  # (partner hand, lead hand)
HAND_GAP = 0.06  # m: how far apart the hand joints of two held hands are
# Chosen on training takes 05, 11 and 02 (DanY, seeds 4-11, against no hold; docs/design.md,
# Placement, "Hands held"): reach / grip / ease 0.45 / 0.2 / 0.1: FID_cd at lambda 0 / 0.5 1.55 /
# 1.27 (1.50 / 1.28), FID_g 27.9 / 40.0 (28.9 / 43.3); 0.6 / 0.3 / 0.1: 1.27 / 1.09, 24.7 / 41.3,
# frame jump p99.9 0.40 / 0.36 m (0.32 / 0.27); 0.6 / 0.3 / 0.2: 1.16 / 1.00, 25.7 / 40.4, 0.36 /
# 0.35; 0.75 / 0.35 / 0.2: 1.08 / 1.11, 25.2 / 43.2, 0.39 / 0.38.
REACH_M = 0.6  # m: a partner hand this close to the lead's starts to take it
GRIP_M = 0.3  # m: this close, it holds
EASE_S = 0.2  # s: how fast a hold follows the hands coming in and out of reach


class HandHold:
    """Closes the partner's hands on the lead's, one placed frame after another (see the module)."""

    def __init__(
        self, fps: float, *, reach: float = REACH_M, grip: float = GRIP_M, ease_s: float = EASE_S
    ) -> None:
        if not 0.0 <= grip < reach:
            raise ValueError(f"a hold needs 0 <= grip < reach, got grip {grip} and reach {reach}")
        self.reach, self.grip = reach, grip
        self.ease = follow_gain(ease_s, fps)
        self.held = [0.0] * len(HOLDS)  # per hold: the share of the way its hand goes now

    def __deepcopy__(self, memo: dict) -> HandHold:
        new = copy.copy(self)  # the settings are shared; the holds are the copy's own
        new.held = list(self.held)
        return new

    def __call__(self, partner: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """The partner frame (24, 3) with its hands on the lead frame's (24, 3) where they hold."""
        p, q = partner.tolist(), lead.tolist()
        changed = False
        for i, (hand, other) in enumerate(HOLDS):
            to = [q[other][k] - p[hand][k] for k in range(3)]
            d = math.sqrt(to[0] * to[0] + to[1] * to[1] + to[2] * to[2])
            x = (self.reach - d) / (self.reach - self.grip) if math.isfinite(d) else 0.0
            x = min(1.0, max(0.0, x))
            self.held[i] += self.ease * (x * x * (3.0 - 2.0 * x) - self.held[i])
            share = self.held[i] * (d - HAND_GAP) / d if HAND_GAP < d < math.inf else 0.0  # NaN: none
            if share < 1e-4:
                continue
            shoulder, elbow, wrist = ARMS[hand]
            offset = [p[hand][k] - p[wrist][k] for k in range(3)]
            target = [p[wrist][k] + share * to[k] for k in range(3)]
            p[elbow], p[wrist] = two_bone(p[shoulder], p[elbow], p[wrist], target)
            p[hand] = [p[wrist][k] + offset[k] for k in range(3)]
            changed = True
        return np.array(p, dtype=np.float32) if changed else partner
