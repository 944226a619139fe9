"""FootLock: a touching foot stays where it touched down, legs keep their bone lengths."""

from __future__ import annotations

import numpy as np

from dany.engine.motion.footlock import LEGS, FootLock

FPS = 30.0


def standing(shift_x: float) -> np.ndarray:
    """A body (24, 3) with its left foot on the floor and its right foot lifted, moved by shift_x."""
    pose = np.zeros((24, 3), dtype=np.float32)
    pose[:, 1] = 1.2  # the upper body, well off the floor
    (lh, lk, la, lt), (rh, rk, ra, rt) = LEGS
    pose[lh], pose[lk], pose[la], pose[lt] = (
        (0.1, 0.9, 0),
        (0.1, 0.5, 0.12),
        (0.1, 0.08, 0),
        (0.1, 0.02, 0.12),
    )
    pose[rh], pose[rk], pose[ra], pose[rt] = (
        (-0.1, 0.9, 0),
        (-0.1, 0.55, 0.1),
        (-0.1, 0.3, 0),
        (-0.1, 0.25, 0.1),
    )
    pose[:, 0] += shift_x
    return pose


def leg_lengths(pose: np.ndarray) -> np.ndarray:
    return np.array(
        [[np.linalg.norm(pose[k] - pose[h]), np.linalg.norm(pose[a] - pose[k])] for h, k, a, _ in LEGS]
    )


def test_a_touching_foot_stays_put_while_the_body_slides_over_it():
    lock = FootLock(FPS, max_offset=0.12)
    frames = [standing(0.02 * t) for t in range(12)]  # 0.6 m/s: a decoded foot sliding
    out = [lock(f) for f in frames]
    (_, _, left_ankle, _), (_, _, right_ankle, _) = LEGS
    for t in range(7):  # pinned while the offset is at most 12 cm
        np.testing.assert_allclose(out[t][left_ankle, [0, 2]], frames[0][left_ankle, [0, 2]], atol=1e-5)
        np.testing.assert_allclose(leg_lengths(out[t]), leg_lengths(frames[t]), atol=1e-5)
        np.testing.assert_allclose(out[t][right_ankle], frames[t][right_ankle])  # the lifted foot: as decoded
    assert out[6][LEGS[0][1], 0] < frames[6][LEGS[0][1], 0]  # the knee bent back towards the planted foot
    # past 12 cm the body has moved on: the foot is let go, eases towards the decoded pose and
    # plants again where it is shown, never in a jump
    gap = [abs(float(o[left_ankle, 0] - f[left_ankle, 0])) for o, f in zip(out, frames, strict=True)]
    assert gap[7] < gap[6]
    steps = np.abs(np.diff([o[left_ankle, 0] for o in out]))
    assert steps.max() < 0.06


def test_a_lifted_foot_is_let_go():
    lock = FootLock(FPS)
    planted = [lock(standing(0.01 * t)) for t in range(3)]
    assert abs(planted[2][LEGS[0][2], 0] - standing(0.0)[LEGS[0][2], 0]) < 1e-5
    lifted = standing(0.03)
    lifted[list(LEGS[0][2:]), 1] += 0.2  # the left foot leaves the floor
    frames = [lock(lifted) for _ in range(6)]
    np.testing.assert_allclose(frames[-1], lifted, atol=1e-6)  # faded out: the decoded pose again
    assert abs(frames[0][LEGS[0][2], 0] - lifted[LEGS[0][2], 0]) > 1e-3  # but not in one jump
