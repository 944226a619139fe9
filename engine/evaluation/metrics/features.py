"""Per-sequence motion features of AIST++/Bailando: kinetic (72-d) and geometric (32-d).

Both take joint positions (T, 24, 3) in metres, y up, SMPL-24 order. They follow
the AIST++ API / Bailando code (`extract_kinetic_features`,
`extract_manual_features`) term by term, vectorised, with two deliberate
differences that are flags here:

- acceleration: their shared `calc_average_acceleration` computes the backward
  velocity as ``p[k] - p[k-1] / dt`` (operator precedence) instead of
  ``(p[k] - p[k-1]) / dt``. We compute it correctly unless ``bugged_accel=True``,
  which exists only to compare with published FID_k / Div_k numbers.
- frame rate: a parameter everywhere. Bailando's kinetic features use 60 fps;
  its geometric relations hard-code 1/120 s per frame whatever the data rate,
  so pass ``geometric_features(..., fps=120)`` to reproduce their numbers on
  60 fps data.
"""

from __future__ import annotations

import numpy as np

from dany.engine.motion.skeleton import NUM_JOINTS, PELVIS, heading, rotate_y

KINETIC_DIM = 3 * NUM_JOINTS
GEOMETRIC_DIM = 32

# Reference lengths of the geometric relations, from the SMPL template as in
# AIST++/Bailando (humerus = left shoulder to left elbow; shoulder and hip widths),
# so thresholds do not depend on the dancer being measured.
_TEMPLATE = {
    "lshoulder": np.array([1.99113488e-01, 2.36807942e-01, -1.80702247e-02]),
    "lelbow": np.array([4.54445392e-01, 2.21158922e-01, -4.10167128e-02]),
    "rshoulder": np.array([-1.91692337e-01, 2.36928746e-01, -1.23055102e-02]),
    "lhip": np.array([5.64076714e-02, -3.23069185e-01, 1.09197125e-02]),
    "rhip": np.array([-6.24834076e-02, -3.31302464e-01, 1.50412619e-02]),
}
HUMERUS = float(np.linalg.norm(_TEMPLATE["lshoulder"] - _TEMPLATE["lelbow"]))
SHOULDER_WIDTH = float(np.linalg.norm(_TEMPLATE["lshoulder"] - _TEMPLATE["rshoulder"]))
HIP_WIDTH = float(np.linalg.norm(_TEMPLATE["lhip"] - _TEMPLATE["rhip"]))

# AIST++ joint names in SMPL-24 order (engine.skeleton.JOINT_NAMES, abbreviated).
_J = {
    name: i
    for i, name in enumerate(
        (
            "root", "lhip", "rhip", "belly", "lknee", "rknee", "spine", "lankle", "rankle",
            "chest", "ltoes", "rtoes", "neck", "linshoulder", "rinshoulder", "head",
            "lshoulder", "rshoulder", "lelbow", "relbow", "lwrist", "rwrist", "lhand", "rhand",
        )
    )
}  # fmt: skip

# The 32 boolean relations of AIST++ `extract_manual_features`, in its order:
# (kind, four joints or one, threshold as (multiple, reference length) or angle range).
# As in AIST++, "move" ignores its 4th joint: it is the velocity of the 3rd joint
# relative to the 1st, along the 1st -> 2nd direction.
_HL, _SW, _HW = "hl", "sw", "hw"
_RELATIONS: tuple[tuple[str, tuple[str, ...], tuple[float, str] | tuple[float, float]], ...] = (
    ("nmove", ("neck", "rhip", "lhip", "rwrist"), (1.8, _HL)),
    ("nmove", ("neck", "lhip", "rhip", "lwrist"), (1.8, _HL)),
    ("nplane", ("chest", "neck", "neck", "rwrist"), (0.2, _HL)),
    ("nplane", ("chest", "neck", "neck", "lwrist"), (0.2, _HL)),
    ("move", ("belly", "chest", "chest", "rwrist"), (1.8, _HL)),
    ("move", ("belly", "chest", "chest", "lwrist"), (1.8, _HL)),
    ("angle", ("relbow", "rshoulder", "relbow", "rwrist"), (0.0, 110.0)),
    ("angle", ("lelbow", "lshoulder", "lelbow", "lwrist"), (0.0, 110.0)),
    ("nplane", ("lshoulder", "rshoulder", "lwrist", "rwrist"), (2.5, _SW)),
    ("move", ("lwrist", "rwrist", "rwrist", "lwrist"), (1.4, _HL)),
    ("move", ("rwrist", "root", "lwrist", "root"), (1.4, _HL)),
    ("move", ("lwrist", "root", "rwrist", "root"), (1.4, _HL)),
    ("fast", ("rwrist",), (2.5, _HL)),
    ("fast", ("lwrist",), (2.5, _HL)),
    ("plane", ("root", "lhip", "ltoes", "rankle"), (0.38, _HL)),
    ("plane", ("root", "rhip", "rtoes", "lankle"), (0.38, _HL)),
    ("nplane", ("zero", "y_unit", "y_min", "rankle"), (1.2, _HL)),
    ("nplane", ("zero", "y_unit", "y_min", "lankle"), (1.2, _HL)),
    ("nplane", ("lhip", "rhip", "lankle", "rankle"), (2.1, _HW)),
    ("angle", ("rknee", "rhip", "rknee", "rankle"), (0.0, 110.0)),
    ("angle", ("lknee", "lhip", "lknee", "lankle"), (0.0, 110.0)),
    ("fast", ("rankle",), (2.5, _HL)),
    ("fast", ("lankle",), (2.5, _HL)),
    ("angle", ("neck", "root", "rshoulder", "relbow"), (25.0, 180.0)),
    ("angle", ("neck", "root", "lshoulder", "lelbow"), (25.0, 180.0)),
    ("angle", ("neck", "root", "rhip", "rknee"), (50.0, 180.0)),
    ("angle", ("neck", "root", "lhip", "lknee"), (50.0, 180.0)),
    ("plane", ("rankle", "neck", "lankle", "root"), (0.5, _HL)),
    ("angle", ("neck", "root", "zero", "y_unit"), (70.0, 110.0)),
    ("nplane", ("zero", "minus_y_unit", "y_min", "rwrist"), (-1.2, _HL)),
    ("nplane", ("zero", "minus_y_unit", "y_min", "lwrist"), (-1.2, _HL)),
    ("fast", ("root",), (2.3, _HL)),
)
_LENGTHS = {_HL: HUMERUS, _SW: SHOULDER_WIDTH, _HW: HIP_WIDTH}


def _check_joints(joints: np.ndarray, min_frames: int) -> np.ndarray:
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"expected joints (T, {NUM_JOINTS}, 3), got {joints.shape}")
    if joints.shape[0] < min_frames:
        raise ValueError(f"need at least {min_frames} frames, got {joints.shape[0]}")
    return joints


def zero_start(joints: np.ndarray) -> np.ndarray:
    """Translate a sequence so the frame-0 root sits at the origin (Bailando's `calc_and_save_feats`)."""
    joints = np.asarray(joints, dtype=np.float64)
    return joints - joints[:1, PELVIS : PELVIS + 1, :]


def canonical_pose(joints: np.ndarray) -> np.ndarray:
    """Root-relative joints (..., 24, 3) turned about y so each frame faces +z (heading 0)."""
    rel = joints - joints[..., PELVIS : PELVIS + 1, :]
    return rotate_y(rel, -heading(joints))


def frame_acceleration(joints: np.ndarray, fps: float = 60.0, *, bugged_accel: bool = False) -> np.ndarray:
    """Acceleration (T-2, 24, 3) at frames 1..T-2 by second differences, in m/s^2.

    a[k] = (v2 - v1) / dt with v2 = (p[k+1] - p[k]) / dt and v1 = (p[k] - p[k-1]) / dt.
    With ``bugged_accel`` v1 is AIST++/Bailando's ``p[k] - p[k-1] / dt`` instead.
    """
    p = _check_joints(joints, 3)
    dt = 1.0 / fps
    v2 = (p[2:] - p[1:-1]) / dt
    v1 = p[1:-1] - p[:-2] / dt if bugged_accel else (p[1:-1] - p[:-2]) / dt
    return (v2 - v1) / dt


def _window_mean(values: np.ndarray, first: int, n_frames: int, sliding_window: int) -> np.ndarray:
    """For frames i = 1..T-1, the mean of values over frames [i - w, i + w] that exist.

    ``values[m]`` belongs to frame ``first + m``; an empty window gives zero (Bailando
    would divide by zero there, which only happens with w = 0).
    """
    n = len(values)
    frames = np.arange(1, n_frames)
    lo = np.clip(np.maximum(first, frames - sliding_window) - first, 0, n)
    hi = np.clip(np.minimum(first + n - 1, frames + sliding_window) - first + 1, 0, n)
    size = np.maximum(hi - lo, 0)
    prefix = np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(values, axis=0)])
    sums = prefix[np.maximum(hi, lo)] - prefix[lo]
    return sums / np.maximum(size, 1).reshape((-1,) + (1,) * (values.ndim - 1))


def kinetic_features(
    joints: np.ndarray,
    fps: float = 60.0,
    *,
    sliding_window: int = 2,
    bugged_accel: bool = False,
) -> np.ndarray:
    """AIST++/Bailando kinetic features (72,): per joint [horizontal KE, vertical KE, energy expenditure].

    For each frame i = 1..T-1, v_i is the mean velocity (finite differences,
    m/s at ``fps``) over the differences p[k] - p[k-1], k in [i-w, i+w] ∩ [1, T-1],
    and a_i the mean of `frame_acceleration` over k in [i-w, i+w] ∩ [1, T-2].
    Per joint: horizontal KE = mean_i |v_i,xz|^2, vertical KE = mean_i v_i,y^2,
    energy expenditure = mean_i |a_i|, each a sum over i divided by T - 1.
    The sequence is first moved so its frame-0 root is at the origin, as Bailando
    does; that only changes the result with ``bugged_accel`` (see module doc).
    Output order: joint-major, [h, v, e] per joint, float32 as in AIST++.
    """
    p = zero_start(_check_joints(joints, 3))
    n_frames = len(p)
    dt = 1.0 / fps
    vel = _window_mean(p[1:] - p[:-1], 1, n_frames, sliding_window) / dt  # (T-1, J, 3)
    acc = _window_mean(frame_acceleration(p, fps, bugged_accel=bugged_accel), 1, n_frames, sliding_window)
    horizontal = (vel[..., 0] ** 2 + vel[..., 2] ** 2).sum(axis=0) / (n_frames - 1.0)
    vertical = (vel[..., 1] ** 2).sum(axis=0) / (n_frames - 1.0)
    expenditure = np.linalg.norm(acc, axis=-1).sum(axis=0) / (n_frames - 1.0)
    return np.stack([horizontal, vertical, expenditure], axis=-1).reshape(-1).astype(np.float32)


def _points(p: np.ndarray, name: str) -> np.ndarray:
    """Positions (F, 3) of a named joint or of AIST++'s virtual points, for frames p (F, 24, 3)."""
    if name == "zero":
        return np.zeros((len(p), 3))
    if name == "y_unit":
        return np.tile([0.0, 1.0, 0.0], (len(p), 1))
    if name == "minus_y_unit":
        return np.tile([0.0, -1.0, 0.0], (len(p), 1))
    if name == "y_min":
        # The lowest joint of the frame stands in for the floor.
        return np.stack([np.zeros(len(p)), p[..., 1].min(axis=1), np.zeros(len(p))], axis=-1)
    return p[:, _J[name]]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("fc,fc->f", a, b)


def _relation(kind: str, names: tuple[str, ...], arg: tuple, cur: np.ndarray, prev: np.ndarray, dt: float):
    """One AIST++ boolean relation over frames 1..T-1 (cur = frames 1.., prev = frames ..T-2)."""
    now = [_points(cur, n) for n in names]
    if kind == "angle":
        u, w = now[1] - now[0], now[3] - now[2]
        cos = _dot(u, w) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(w, axis=-1))
        angle = np.degrees(np.arccos(cos))
        return (angle > arg[0]) & (angle < arg[1])
    threshold = arg[0] * _LENGTHS[arg[1]]
    if kind == "fast":
        return np.linalg.norm(now[0] - _points(prev, names[0]), axis=-1) / dt > threshold
    if kind == "plane":
        # signed distance of the 4th point from the plane through the first three
        normal = np.cross(now[2] - now[0], now[1] - now[0])
        return _dot(normal, now[3] - now[0]) / np.linalg.norm(normal, axis=-1) > threshold
    if kind == "nplane":
        # signed distance of the 4th point from the plane through the 3rd, normal 1st -> 2nd
        normal = now[1] - now[0]
        return _dot(normal, now[3] - now[2]) / np.linalg.norm(normal, axis=-1) > threshold
    j1_prev = _points(prev, names[0])
    if kind == "move":
        moving, direction = now[2], now[1] - now[0]
        moving_prev = _points(prev, names[2])
    else:  # "nmove": along the normal of the plane (j1, j2, j3)
        moving, direction = now[3], np.cross(now[2] - now[0], now[1] - now[0])
        moving_prev = _points(prev, names[3])
    velocity = (moving - now[0]) - (moving_prev - j1_prev)
    return _dot(velocity, direction) / np.linalg.norm(direction, axis=-1) / dt > threshold


def geometric_features(joints: np.ndarray, fps: float = 60.0) -> np.ndarray:
    """AIST++/Bailando geometric ("manual") features (32,): share of frames where each relation holds.

    The 32 boolean relations of Mueller et al. as AIST++ `extract_manual_features`
    lists them (`_RELATIONS`), evaluated at frames 1..T-1 and averaged over those
    frames. Thresholds are multiples of the SMPL template's humerus length,
    shoulder width or hip width; velocity relations use dt = 1/fps. AIST++ and
    Bailando use dt = 1/120 on 60 fps data: pass ``fps=120`` to match them.
    Degenerate geometry (zero-length directions) counts as false, as NaN does there.
    """
    p = _check_joints(joints, 2)
    cur, prev = p[1:], p[:-1]
    with np.errstate(invalid="ignore", divide="ignore"):
        rows = [_relation(kind, names, arg, cur, prev, 1.0 / fps) for kind, names, arg in _RELATIONS]
    return np.stack(rows, axis=-1).mean(axis=0).astype(np.float32)
