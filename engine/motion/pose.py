"""The motion frame the models see, and back.

A model frame is 25 rows of 3 numbers:

- rows 0-23, the body: joints relative to the pelvis, turned into the dancer's own
  heading frame (facing +z), except that the pelvis row keeps the pelvis height
  above the floor (0, y, 0), so crouches and jumps survive encoding;
- row 24, the root motion (`ROOT_MOTION`): the pelvis's floor velocity in the
  heading frame (x: to the dancer's left, z: forward, m/s) and the heading's rate of
  turn (y, `YAW_SCALE` x rad/s), from the previous frame to this one.

So the codebook spends nothing on which way the dancer faces or where they stand,
and a decoded partner carries its own steps and turns; the placement integrates
them (`Placer`). The first frame of a sequence has no previous frame: zero motion.
"""

from __future__ import annotations

import numpy as np

from dany.engine.motion.skeleton import PELVIS, heading, rotate_y

BODY_ROWS = 24
ROOT_MOTION = 24  # the row of the root motion
MODEL_ROWS = 25
YAW_SCALE = 0.2  # rad/s -> model units, so a fast spin (10 rad/s) is about as big as a limb


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """Angles (radians) wrapped to [-pi, pi): an array for an array, a float for a float."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def to_model(joints: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """World joints (..., T, 24, 3) -> model frames (..., T, 25, 3)."""
    joints = np.asarray(joints)
    h = heading(joints)  # (..., T)
    body = joints - joints[..., PELVIS : PELVIS + 1, :]
    body = rotate_y(body, -h)
    body[..., PELVIS, 1] = joints[..., PELVIS, 1]
    step = np.zeros(joints.shape[:-2] + (3,), dtype=np.float64)
    if joints.shape[-3] > 1:
        root = joints[..., PELVIS, :].astype(np.float64)
        move = np.zeros_like(root)
        move[..., 1:, :] = root[..., 1:, :] - root[..., :-1, :]
        move[..., 1] = 0.0
        step = rotate_y(move[..., None, :], -h)[..., 0, :] * fps
        turn = np.zeros(h.shape)
        turn[..., 1:] = wrap(h[..., 1:] - h[..., :-1])
        step[..., 1] = turn * fps * YAW_SCALE
    out = np.concatenate([body, step[..., None, :].astype(body.dtype)], axis=-2)
    return out.astype(joints.dtype if joints.dtype.kind == "f" else np.float32, copy=False)


def body(frames: np.ndarray) -> np.ndarray:
    """The body rows (..., 24, 3) of model frames (..., 25, 3)."""
    return frames[..., :BODY_ROWS, :]


def velocity(frames: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """Per-frame floor displacement (..., 2) as (x, z) in the heading frame, metres per frame."""
    return frames[..., ROOT_MOTION, [0, 2]] / fps


def turn(frames: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """Per-frame heading change (...,), radians per frame."""
    return frames[..., ROOT_MOTION, 1] / (fps * YAW_SCALE)


def turn_root_motion(frames: np.ndarray, angle: float) -> np.ndarray:
    """Model frames with their root velocity turned by angle (the same steps seen from a dancer turned by -angle)."""
    out = np.array(frames, copy=True)
    v = rotate_y(out[..., ROOT_MOTION : ROOT_MOTION + 1, :] * np.array([1.0, 0.0, 1.0]), angle)
    out[..., ROOT_MOTION, 0] = v[..., 0, 0]
    out[..., ROOT_MOTION, 2] = v[..., 0, 2]
    return out


def root_xz(joints: np.ndarray) -> np.ndarray:
    """Pelvis position on the floor (..., 2) as (x, z)."""
    return joints[..., PELVIS, [0, 2]]


def to_world(frames: np.ndarray, root: np.ndarray, facing: np.ndarray) -> np.ndarray:
    """Model frames (..., 25, 3) turned to heading `facing` (...,) and stood at pelvis floor position root (..., 2)."""
    out = rotate_y(np.array(body(frames), dtype=np.float64), np.asarray(facing, dtype=np.float64))
    height = frames[..., PELVIS, 1].astype(np.float64)
    out[..., PELVIS, 1] = 0.0
    out[..., 0] += root[..., None, 0]
    out[..., 2] += root[..., None, 1]
    out[..., 1] += height[..., None]
    return out
