"""The pose representation the models see, and back.

Per frame: joints relative to the pelvis, except that the pelvis row keeps the
pelvis height above the floor (0, y, 0), so crouches and jumps survive encoding.
World heading stays in the pose; where the dancer stands on the floor is placement.
"""

from __future__ import annotations

import numpy as np

from dany.engine.motion.skeleton import PELVIS


def to_model(joints: np.ndarray) -> np.ndarray:
    """World joints (..., 24, 3) -> model poses (..., 24, 3)."""
    out = joints - joints[..., PELVIS : PELVIS + 1, :]
    out[..., PELVIS, 1] = joints[..., PELVIS, 1]
    return out


def root_xz(joints: np.ndarray) -> np.ndarray:
    """Pelvis position on the floor (..., 2) as (x, z)."""
    return joints[..., PELVIS, [0, 2]]


def to_world(poses: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Model poses (..., 24, 3) placed with pelvis floor position root (..., 2) -> world joints."""
    out = poses.copy()
    height = poses[..., PELVIS, 1].copy()
    out[..., PELVIS, 1] = 0.0
    out[..., 0] += root[..., None, 0]
    out[..., 2] += root[..., None, 1]
    out[..., 1] += height[..., None]
    return out
