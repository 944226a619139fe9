"""Joint rotations from SMPL-24 joint positions, and forward kinematics back.

The rest pose is a T-pose facing +z with y up and the dancer's left on +x, in which every
local rotation is the identity: the spine and neck straight up, arms horizontal along
+x (left) and -x (right), legs straight down, feet pointing forward (+z). A
`RestSkeleton` holds each joint's offset from its parent in that pose: bone lengths are
measured from the data (the median over frames) and laid along the T-pose directions
(REST_DIRECTIONS); the joints that branch (the pelvis: hips and spine; spine3: neck and
collars) keep the shape their children make in the data, measured in the branching
joint's own frame.

`solve_rotations` gives each joint a rotation (local to its parent, as BVH and VMC want
them) such that `forward_kinematics` of the rest skeleton reproduces the joints:

- a joint with one child turns its rest bone onto the observed one, aimed from where
  forward kinematics puts the joint (so errors do not pile up along a chain; what is left
  is each bone's length against the rest one), or along the data's own bone with
  aim="observed" (to drive another character);
- the twist about the bone comes from the neighbours: the pelvis and spine3 are the best
  fit of their three child bones (the hip line and the spine, the collar line and the
  neck); spine1 and spine2 share the twist between them; an upper arm's twist is its
  elbow's bend plane (the forearm bends towards rest +z), a thigh's the knee's (the knee
  points towards rest +z) blended with the foot's direction; elbows and knees are hinges
  about their parent's axis; the neck, collars, wrists and ankles take the smallest turn
  from their parent (no twist of their own);
- where a limb is straight its bend plane says nothing: the twist is held from the
  previous frame (TWIST_BLEND), so it stays put instead of spinning; the first frame
  starts from the parent's forward axis.
- the leaves (head, hands, feet) have no child to aim: their local rotation is identity.

Rotations are (..., 3, 3) matrices acting on column vectors; `matrix_to_quaternion` gives
(w, x, y, z) quaternions, `matrix_to_euler` BVH Euler angles, `reflect_x_rotations` and
`reflect_x_points` the same pose in a left-handed frame such as Unity's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dany.engine.motion.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

J = {name: k for k, name in enumerate(JOINT_NAMES)}
UP, DOWN, FORWARD = np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
LEFT, RIGHT = np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])  # the dancer's left is +x

# The rest (T-pose) direction of each joint's offset from its parent, where it is not measured.
REST_DIRECTIONS: dict[str, np.ndarray] = {
    "spine2": UP,
    "spine3": UP,
    "head": UP,
    "left_knee": DOWN,
    "right_knee": DOWN,
    "left_ankle": DOWN,
    "right_ankle": DOWN,
    "left_foot": FORWARD,
    "right_foot": FORWARD,
    "left_shoulder": LEFT,
    "left_elbow": LEFT,
    "left_wrist": LEFT,
    "left_hand": LEFT,
    "right_shoulder": RIGHT,
    "right_elbow": RIGHT,
    "right_wrist": RIGHT,
    "right_hand": RIGHT,
}
# Children of the two branching joints: their rest offsets are measured in the parent's frame.
BRANCHES: dict[int, tuple[int, int, int]] = {
    J["pelvis"]: (J["left_hip"], J["right_hip"], J["spine1"]),  # (left, right, up)
    J["spine3"]: (J["left_collar"], J["right_collar"], J["neck"]),
}
# A bend plane as strong as sin(bend) >= 0.3 (17 deg) sets a limb's twist; under 0.1 (6 deg) the
# previous frame's twist is held; in between the two blend.
TWIST_BLEND = (0.1, 0.3)
FOOT_TWIST = 0.5  # weight of the foot's direction in a thigh's twist (the knee's bend has sin(bend))
_EPS = 1e-9


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along the last axis and the norms; zero vectors stay zero."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > _EPS, v / np.maximum(n, _EPS), 0.0), n[..., 0]


def _reject(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """v without its component along the unit vectors axis."""
    return v - np.sum(v * axis, axis=-1, keepdims=True) * axis


def _basis(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Orthonormal frames (..., 3, 3): columns primary, secondary made orthogonal to it, their cross."""
    e1, _ = _unit(primary)
    e2, _ = _unit(_reject(secondary, e1))
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def swing(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotations (..., 3, 3) turning unit vectors u onto unit vectors v."""
    u, v = np.broadcast_arrays(u, v)
    w = np.cross(u, v)
    c = np.sum(u * v, axis=-1)
    k = np.zeros((*w.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    out = np.eye(3) + k + (k @ k) / np.maximum(1.0 + c, _EPS)[..., None, None]
    flip = c < -1.0 + 1e-9  # opposite: half a turn about any axis perpendicular to u
    if np.any(flip):
        uf = u[flip]
        axis, _ = _unit(np.cross(uf, np.where(np.abs(uf[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])))
        out[flip] = 2.0 * axis[:, :, None] * axis[:, None, :] - np.eye(3)
    return out


def best_rotation(rest: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Rotations (T,3,3) R minimising sum_k |R rest_k - observed_k|^2 (rest (K,3), observed (T,K,3))."""
    m = np.einsum("tki,kj->tij", observed, rest)
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= np.where(d == 0, 1.0, d)[..., None]
    return u @ vt


def _branch_frame(joints: np.ndarray, parent: int) -> np.ndarray:
    """The frame (T,3,3) of a branching joint from its children: x along right->left, y towards 'up'."""
    left, right, up = BRANCHES[parent]
    return _basis(joints[:, left] - joints[:, right], joints[:, up] - joints[:, parent])


@dataclass(frozen=True)
class RestSkeleton:
    """The T-pose all rotations are relative to: each joint's offset from its parent (metres)."""

    offsets: np.ndarray  # (24, 3); offsets[0] (the pelvis) is zero

    @classmethod
    def from_joints(cls, joints: np.ndarray) -> RestSkeleton:
        """Bone lengths (median over frames) along REST_DIRECTIONS; the branching joints' shapes measured.

        joints: (T, 24, 3) SMPL-24 positions in metres, y up (frames with NaNs are skipped).
        """
        joints = np.asarray(joints, dtype=np.float64).reshape(-1, NUM_JOINTS, 3)
        ok = np.isfinite(joints).all(axis=(1, 2))
        joints = joints[ok] if ok.any() else np.zeros((1, NUM_JOINTS, 3))
        offsets = np.zeros((NUM_JOINTS, 3))
        for j in range(1, NUM_JOINTS):
            p = PARENTS[j]
            if p in BRANCHES:
                continue
            length = np.median(np.linalg.norm(joints[:, j] - joints[:, p], axis=-1))
            offsets[j] = length * REST_DIRECTIONS[JOINT_NAMES[j]]
        for parent, children in BRANCHES.items():
            frame = _branch_frame(joints, parent)
            for c in children:
                local = np.einsum("tji,tj->ti", frame, joints[:, c] - joints[:, parent])
                offsets[c] = np.median(local, axis=0)
        return cls(offsets)

    @property
    def lengths(self) -> np.ndarray:
        """(24,) each joint's distance from its parent; 0 for the pelvis."""
        return np.linalg.norm(self.offsets, axis=-1)

    def positions(self, root: np.ndarray | None = None) -> np.ndarray:
        """The rest pose's joints (24, 3), the pelvis at root (default: the origin)."""
        out = np.zeros((NUM_JOINTS, 3))
        out[0] = 0.0 if root is None else root
        for j in range(1, NUM_JOINTS):
            out[j] = out[PARENTS[j]] + self.offsets[j]
        return out


@dataclass
class JointRotations:
    """Per-frame local rotations of the 24 joints and the pelvis position, against a rest skeleton."""

    rest: RestSkeleton
    local: np.ndarray  # (T, 24, 3, 3) rotation of each joint relative to its parent's frame
    root: np.ndarray  # (T, 3) pelvis position, metres

    def __len__(self) -> int:
        return int(self.local.shape[0])

    @property
    def world(self) -> np.ndarray:
        """(T, 24, 3, 3) each joint's rotation in the world frame."""
        return world_rotations(self.local)

    def quaternions(self) -> np.ndarray:
        """(T, 24, 4) local rotations as (w, x, y, z) quaternions, w >= 0."""
        return matrix_to_quaternion(self.local)

    def joints(self) -> np.ndarray:
        """(T, 24, 3) the joints these rotations put the rest skeleton in."""
        return forward_kinematics(self.rest, self.local, self.root)


def world_rotations(local: np.ndarray) -> np.ndarray:
    """World rotations (T, 24, 3, 3) from local ones, down the SMPL-24 tree."""
    world = np.empty_like(local)
    world[:, 0] = local[:, 0]
    for j in range(1, NUM_JOINTS):
        world[:, j] = world[:, PARENTS[j]] @ local[:, j]
    return world


def forward_kinematics(rest: RestSkeleton, local: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Joints (T, 24, 3): the rest skeleton posed by local rotations (T,24,3,3), the pelvis at root (T,3)."""
    local = np.asarray(local, dtype=np.float64)
    world = np.empty_like(local)
    pos = np.empty((local.shape[0], NUM_JOINTS, 3))
    world[:, 0], pos[:, 0] = local[:, 0], root
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        world[:, j] = world[:, p] @ local[:, j]
        pos[:, j] = pos[:, p] + world[:, p] @ rest.offsets[j]
    return pos


# The one child of each joint that has one (the branching joints and the leaves have not).
CHILD: dict[int, int] = {
    j: kids[0] for j in range(NUM_JOINTS) if len(kids := [c for c, p in enumerate(PARENTS) if p == j]) == 1
}
# The joints whose twist comes from a reference vector, and the rest axis that vector stands for.
TWIST_AXES: dict[int, np.ndarray] = {J["spine1"]: LEFT, J["spine2"]: LEFT}
for _side in ("left", "right"):
    TWIST_AXES[J[f"{_side}_shoulder"]] = FORWARD  # the forearm bends towards +z
    TWIST_AXES[J[f"{_side}_hip"]] = FORWARD  # the knee points towards +z
    TWIST_AXES[J[f"{_side}_elbow"]] = UP  # the elbow's hinge axis
    TWIST_AXES[J[f"{_side}_knee"]] = LEFT  # the knee's hinge axis
AIMS = ("fk", "observed")


class RotationSolver:
    """Rotations from joint positions, one call per block of frames (a whole take or one live frame).

    Holds the twist of straight limbs between calls, so a stream solved frame by frame
    gives what the whole take solved at once gives.

    aim: "fk" (default) turns each bone from where forward kinematics of the rest skeleton
    puts its joint towards the observed child, which reproduces the joints best (for BVH
    export); "observed" turns it along the observed bone, child minus joint, which gives
    each rotation the data's own bone direction whatever the rest's bone lengths (for
    driving another character, such as a VMC avatar).
    """

    def __init__(self, rest: RestSkeleton, aim: str = "fk") -> None:
        if aim not in AIMS:
            raise ValueError(f"aim {aim!r} is not one of {', '.join(AIMS)}")
        self.rest = rest
        self.aim = aim
        self._held: dict[int, np.ndarray] = {}  # joint -> last twist reference (world)
        self._rest_basis = {
            j: _basis(REST_DIRECTIONS[JOINT_NAMES[CHILD[j]]], s) for j, s in TWIST_AXES.items()
        }

    def reset(self) -> None:
        """Forget the held twists (a new take)."""
        self._held.clear()

    def __call__(self, joints: np.ndarray) -> JointRotations:
        """Local rotations of joints (T, 24, 3) (metres, y up) and the pelvis positions."""
        obs = np.asarray(joints, dtype=np.float64).reshape(-1, NUM_JOINTS, 3)
        n = obs.shape[0]
        world = np.broadcast_to(np.eye(3), (n, NUM_JOINTS, 3, 3)).copy()
        pos = np.zeros((n, NUM_JOINTS, 3))  # forward kinematics of the rest skeleton so far
        pos[:, 0] = obs[:, 0]
        origin = pos if self.aim == "fk" else obs  # where each bone is aimed from
        offsets = self.rest.offsets
        collar_line = obs[:, J["left_collar"]] - obs[:, J["right_collar"]]
        identity = np.broadcast_to(np.eye(3), (n, 3, 3))
        for j in range(NUM_JOINTS):
            parent_rot = world[:, PARENTS[j]] if j > 0 else identity
            child = CHILD.get(j)
            if j in BRANCHES:
                kids = list(BRANCHES[j])
                world[:, j] = best_rotation(offsets[kids], obs[:, kids] - origin[:, j : j + 1])
            elif child is None or self.rest.lengths[child] < _EPS:
                world[:, j] = parent_rot  # a leaf, or a zero-length bone: no turn of its own
            else:
                rest_dir = REST_DIRECTIONS[JOINT_NAMES[child]]
                aim, norm = _unit(obs[:, child] - origin[:, j])
                aim = np.where(norm[:, None] > _EPS, aim, parent_rot @ rest_dir)
                if j in TWIST_AXES:
                    ref = self._reference(j, obs, world, aim, collar_line)
                    turned = _basis(aim, ref) @ self._rest_basis[j].T
                    bad = np.linalg.norm(_reject(ref, aim), axis=-1) < 1e-6
                    if np.any(bad):  # the reference along the bone: no twist of its own there
                        turned[bad] = swing(parent_rot[bad] @ rest_dir, aim[bad]) @ parent_rot[bad]
                    world[:, j] = turned
                else:
                    world[:, j] = swing(parent_rot @ rest_dir, aim) @ parent_rot
            for c in (k for k, p in enumerate(PARENTS) if p == j):
                pos[:, c] = pos[:, j] + world[:, j] @ offsets[c]
        local = world.copy()
        for j in range(1, NUM_JOINTS):
            local[:, j] = np.swapaxes(world[:, PARENTS[j]], -1, -2) @ world[:, j]
        return JointRotations(self.rest, local, obs[:, 0].copy())

    def _reference(
        self, j: int, obs: np.ndarray, world: np.ndarray, aim: np.ndarray, collar_line: np.ndarray
    ) -> np.ndarray:
        """The world vector (T,3) standing for joint j's rest twist axis (TWIST_AXES)."""
        name = JOINT_NAMES[j]
        parent_rot = world[:, PARENTS[j]]
        if name in ("spine1", "spine2"):
            hips = world[:, 0, :, 0]  # the pelvis frame's x: the hip line
            chest, _ = _unit(collar_line)
            w = 1.0 / 3.0 if name == "spine1" else 2.0 / 3.0
            return (1.0 - w) * hips + w * chest
        if name.endswith(("elbow", "knee")):  # hinges about the parent's axis
            return parent_rot @ TWIST_AXES[j]
        side = name.split("_")[0]
        if name.endswith("shoulder"):
            forearm, _ = _unit(obs[:, J[f"{side}_wrist"]] - obs[:, J[f"{side}_elbow"]])
            raw = _reject(forearm, aim)  # the bend direction, as long as sin(bend)
        else:  # a thigh: the knee points against the shin's bend, and the way the foot points
            shin, _ = _unit(obs[:, J[f"{side}_ankle"]] - obs[:, J[f"{side}_knee"]])
            foot, _ = _unit(obs[:, J[f"{side}_foot"]] - obs[:, J[f"{side}_ankle"]])
            raw = -_reject(shin, aim) + FOOT_TWIST * _reject(foot, aim)
        return self._hold(j, raw, aim, parent_rot[:, :, 2])  # starting from the parent's forward axis

    def _hold(self, j: int, raw: np.ndarray, aim: np.ndarray, start: np.ndarray) -> np.ndarray:
        """Per frame: the raw reference where it is strong, the previous frame's where it is weak.

        A raw reference of length TWIST_BLEND[1] or more is used as it is, one under
        TWIST_BLEND[0] not at all (the previous twist, made perpendicular to the bone, is
        held); in between they blend.
        """
        out = np.empty_like(raw)
        held = self._held.get(j)
        lo, hi = TWIST_BLEND
        for t in range(len(raw)):
            a = aim[t]
            prev = start[t] if held is None else held
            prev = prev - np.dot(prev, a) * a
            prev_norm = np.linalg.norm(prev)
            if prev_norm < 1e-6:  # the bone turned onto the held axis: start over from the parent's
                prev = start[t] - np.dot(start[t], a) * a
                prev_norm = np.linalg.norm(prev)
            prev = prev / max(prev_norm, _EPS)
            strength = float(np.linalg.norm(raw[t]))
            w = min(1.0, max(0.0, (strength - lo) / (hi - lo)))
            w = w * w * (3.0 - 2.0 * w)
            ref = w * raw[t] / max(strength, _EPS) + (1.0 - w) * prev
            norm = np.linalg.norm(ref)
            held = ref / norm if norm > 1e-6 else prev
            out[t] = held
        self._held[j] = held
        return out


def rest_skeleton(joints: np.ndarray) -> RestSkeleton:
    """The rest skeleton measured from joints (T, 24, 3): `RestSkeleton.from_joints`."""
    return RestSkeleton.from_joints(joints)


def solve_rotations(joints: np.ndarray, rest: RestSkeleton | None = None, aim: str = "fk") -> JointRotations:
    """Local rotations and pelvis positions of joints (T, 24, 3) in metres, y up.

    rest: the skeleton to pose (default: measured from these joints); aim: see
    RotationSolver. Forward kinematics of the result (`JointRotations.joints`) gives the
    joints back up to the bones' stretch against the rest lengths.
    """
    joints = np.asarray(joints, dtype=np.float64)
    return RotationSolver(rest if rest is not None else rest_skeleton(joints), aim)(joints)


def matrix_to_quaternion(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) as (w, x, y, z), w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    t = np.stack(
        [
            1.0 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2],
            1.0 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            1.0 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            1.0 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ],
        axis=-1,
    )
    k = np.argmax(t, axis=-1)  # the best-conditioned of the four (Shepperd)
    q = np.empty((*m.shape[:-2], 4))
    cands = [
        [t[..., 0], m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        [m[..., 2, 1] - m[..., 1, 2], t[..., 1], m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]],
        [m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], t[..., 2], m[..., 1, 2] + m[..., 2, 1]],
        [m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], t[..., 3]],
    ]
    for i in range(4):
        sel = k == i
        q[sel] = np.stack([c[sel] for c in cands[i]], axis=-1)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) as (w, x, y, z) -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) about the x, y or z axis by angles in degrees (right-handed)."""
    a = np.radians(np.asarray(degrees, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    rows = {
        "X": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        "Y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        "Z": [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis.upper()]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def euler_to_matrix(degrees: np.ndarray, order: str = "ZXY") -> np.ndarray:
    """Rotations from Euler angles (..., 3) in degrees, one per axis of order, composed in that order.

    As BVH channels: order "ZXY" with angles (z, x, y) is Rz @ Rx @ Ry.
    """
    degrees = np.asarray(degrees, dtype=np.float64)
    out = axis_rotation(order[0], degrees[..., 0])
    for k in (1, 2):
        out = out @ axis_rotation(order[k], degrees[..., k])
    return out


def matrix_to_euler(m: np.ndarray, order: str = "ZXY", unwrap: bool = True) -> np.ndarray:
    """Euler angles (..., 3) in degrees, one per axis of order, with euler_to_matrix(angles, order) == m.

    order is a permutation of XYZ (BVH channel order). With unwrap, angles along the first
    axis (time) are kept continuous (no jumps of 360 degrees).
    """
    a, b, c = ("XYZ".index(ch) for ch in order.upper())
    if sorted((a, b, c)) != [0, 1, 2]:
        raise ValueError(f"rotation order {order!r} is not a permutation of XYZ")
    sign = 1.0 if (a, b, c) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    m = np.asarray(m, dtype=np.float64)
    sb = np.clip(sign * m[..., a, c], -1.0, 1.0)
    beta = np.arcsin(sb)
    alpha = np.arctan2(-sign * m[..., b, c], m[..., c, c])
    gamma = np.arctan2(-sign * m[..., a, b], m[..., a, a])
    lock = np.abs(sb) > 1.0 - 1e-12  # gimbal lock: put the whole turn on the first axis
    if np.any(lock):
        alpha = np.where(lock, np.arctan2(sign * m[..., c, b], m[..., b, b]), alpha)
        gamma = np.where(lock, 0.0, gamma)
    out = np.stack([alpha, beta, gamma], axis=-1)
    if unwrap and out.ndim >= 2 and out.shape[0] > 1:
        out = np.unwrap(out, axis=0)
    return np.degrees(out)


# Reflecting x: dany's frame (right-handed, y up, a dancer facing +z has their left on +x)
# in a left-handed y-up frame such as Unity's (and so VMC's), where the same dancer has
# their left on -x.
REFLECT_X = np.diag([-1.0, 1.0, 1.0])


def reflect_x_points(points: np.ndarray) -> np.ndarray:
    """Points (..., 3) with x negated: positions in the x-reflected frame."""
    return np.asarray(points, dtype=np.float64) * np.array([-1.0, 1.0, 1.0])


def reflect_x_rotations(m: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) as seen in the x-reflected frame: S R S with S = diag(-1, 1, 1).

    Local and world rotations alike; as quaternions (w, x, y, z) -> (w, x, -y, -z).
    Forward kinematics of reflected offsets with reflected rotations gives the reflected joints.
    """
    return REFLECT_X @ np.asarray(m, dtype=np.float64) @ REFLECT_X
