"""SMPL-24 joint layout: names, parents, body halves and the left/right mirror."""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)
NUM_JOINTS = len(JOINT_NAMES)

# Parent of each joint in the kinematic tree; the pelvis is the root.
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

# Bone list (child, parent) for drawing and bone-length checks.
BONES: tuple[tuple[int, int], ...] = tuple((j, p) for j, p in enumerate(PARENTS) if p >= 0)

# Body halves as in Bailando: 15 upper-body joints, 9 lower-body joints.
UPPER_BODY: tuple[int, ...] = (3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23)
LOWER_BODY: tuple[int, ...] = (0, 1, 2, 4, 5, 7, 8, 10, 11)

# Joint index of each joint's mirror image (left <-> right).
MIRROR: tuple[int, ...] = (
    0,
    2,
    1,
    3,
    5,
    4,
    6,
    8,
    7,
    9,
    11,
    10,
    12,
    14,
    13,
    15,
    17,
    16,
    19,
    18,
    21,
    20,
    23,
    22,
)

PELVIS = 0
HEAD = 15
FEET = (7, 8, 10, 11)  # ankles and toes, for foot contact
LEFT_HIP, RIGHT_HIP = 1, 2
LEFT_SHOULDER, RIGHT_SHOULDER = 16, 17
LEFT_ELBOW, RIGHT_ELBOW = 18, 19
LEFT_WRIST, RIGHT_WRIST = 20, 21
LEFT_HAND, RIGHT_HAND = 22, 23
TORSO = (0, 3, 6, 9)  # pelvis, spine1, spine2, spine3: where two dancers must not overlap


def mirror(joints: np.ndarray) -> np.ndarray:
    """Left/right mirror image of poses (..., 24, 3): swap sides and negate x."""
    out = joints[..., list(MIRROR), :].copy()
    out[..., 0] = -out[..., 0]
    return out


def root_relative(joints: np.ndarray) -> np.ndarray:
    """Joints (..., 24, 3) relative to the pelvis of the same frame."""
    return joints - joints[..., PELVIS : PELVIS + 1, :]


def torso_xz(joints: np.ndarray) -> np.ndarray:
    """Floor position (..., 2) as (x, z) of the torso centroid (mean of `TORSO`) of joints (..., 24, 3)."""
    return np.asarray(joints)[..., list(TORSO), :].mean(axis=-2)[..., [0, 2]]


def heading(joints: np.ndarray) -> np.ndarray:
    """Facing angle about y (radians) per frame of (..., 24, 3); 0 faces +z.

    The forward direction is the cross product of the right-to-left hip
    and shoulder axis with up, so it does not depend on where the arms are.
    """
    across = (joints[..., LEFT_HIP, :] - joints[..., RIGHT_HIP, :]) + (
        joints[..., LEFT_SHOULDER, :] - joints[..., RIGHT_SHOULDER, :]
    )
    # forward = across x up, with up = +y: (-across_z, 0, across_x)
    fwd_x = -across[..., 2]
    fwd_z = across[..., 0]
    return np.arctan2(fwd_x, fwd_z)


def rotate_y(joints: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Rotate points (..., J, 3) about the vertical axis by angle (radians, per frame)."""
    angle = np.asarray(angle, dtype=np.float64)
    c = np.cos(angle)[..., None]
    s = np.sin(angle)[..., None]
    x, y, z = joints[..., 0], joints[..., 1], joints[..., 2]
    out = np.stack([c * x + s * z, y, -s * x + c * z], axis=-1)
    return out.astype(joints.dtype, copy=False)
