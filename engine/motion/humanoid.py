"""Unity's humanoid bones (HumanBodyBones, the names VMC sends) and SMPL-24, both ways.

Unity's frame is left-handed with y up: a humanoid facing +z has its left on -x. dany's
frame is the same with x negated (`rotations.reflect_x_points`, `reflect_x_rotations`; a
quaternion (x, y, z, w) becomes (x, -y, -z, w)). A bone's transform is local to its
parent's, as VMC sends it: a position in the parent's frame (metres) and a rotation.

In (`humanoid_joints`): forward kinematics of the local transforms that arrived, down
Unity's humanoid tree (BONE_PARENTS). A rig may lack the optional bones (Chest,
UpperChest, Neck, the shoulders, the toes, the fingers): a bone's parent is then its
nearest ancestor that arrived, as Unity's own humanoids skip them. SMPL-24 joints are
the bones' positions (SMPL_FROM_BONES); a missing spine joint is filled in from the
chain that is there (as `rigs` maps a BVH spine), a missing toe lies ahead of the ankle
along the foot's rotation (FOOT_REST, FOOT_LENGTH shin lengths), a missing hand end past
the wrist along the hand's rotation (HAND_EXTENSION forearm lengths; the middle finger's
base where it arrived), and the neck and collars by `landmarks.complete_joints`. The
directions assume a VRM-normalised rig, whose bones all have identity rotations in a
T-pose facing +z: what VMC senders send.

Out (`humanoid_pose`): the local transforms that put such a rig in the pose of SMPL-24
joints, from `RotationSolver` rotations: the hips at the pelvis, every other bone at its
rest offset, every rotation local to the parent's (POSE_BONES: 19 body bones, UpperChest
for spine3 and the toes).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from dany.engine.motion.landmarks import FOOT_LENGTH, complete_joints
from dany.engine.motion.rigs import HAND_EXTENSION
from dany.engine.motion.rotations import (
    FORWARD,
    LEFT,
    RIGHT,
    JointRotations,
    matrix_to_quaternion,
    quaternion_to_matrix,
    reflect_x_points,
    reflect_x_rotations,
)
from dany.engine.motion.skeleton import JOINT_NAMES

# Each bone's parent in Unity's humanoid tree, parents first.
BONE_PARENTS: dict[str, str | None] = {
    "Hips": None,
    "Spine": "Hips",
    "Chest": "Spine",
    "UpperChest": "Chest",
    "Neck": "UpperChest",
    "Head": "Neck",
}
for _side in ("Left", "Right"):
    BONE_PARENTS.update(
        {
            f"{_side}UpperLeg": "Hips",
            f"{_side}LowerLeg": f"{_side}UpperLeg",
            f"{_side}Foot": f"{_side}LowerLeg",
            f"{_side}Toes": f"{_side}Foot",
            f"{_side}Shoulder": "UpperChest",
            f"{_side}UpperArm": f"{_side}Shoulder",
            f"{_side}LowerArm": f"{_side}UpperArm",
            f"{_side}Hand": f"{_side}LowerArm",
            f"{_side}MiddleProximal": f"{_side}Hand",
        }
    )
BONES = tuple(BONE_PARENTS)
# The bones Unity's humanoids must have (the others are optional).
REQUIRED_BONES = ("Hips", "Spine", "Head") + tuple(
    f"{s}{b}"
    for s in ("Left", "Right")
    for b in ("UpperLeg", "LowerLeg", "Foot", "UpperArm", "LowerArm", "Hand")
)
# The SMPL-24 joint at each bone's position (the spine and the hand ends are worked out).
SMPL_FROM_BONES: dict[str, str] = {
    "pelvis": "Hips",
    "neck": "Neck",
    "head": "Head",
}
for _side, _s in (("Left", "left"), ("Right", "right")):
    SMPL_FROM_BONES.update(
        {
            f"{_s}_hip": f"{_side}UpperLeg",
            f"{_s}_knee": f"{_side}LowerLeg",
            f"{_s}_ankle": f"{_side}Foot",
            f"{_s}_foot": f"{_side}Toes",
            f"{_s}_collar": f"{_side}Shoulder",
            f"{_s}_shoulder": f"{_side}UpperArm",
            f"{_s}_elbow": f"{_side}LowerArm",
            f"{_s}_wrist": f"{_side}Hand",
            f"{_s}_hand": f"{_side}MiddleProximal",
        }
    )
# The bones dany sends, each with the SMPL-24 joint whose rotation it takes.
POSE_BONES: dict[str, str] = {
    "Hips": "pelvis",
    "Spine": "spine1",
    "Chest": "spine2",
    "UpperChest": "spine3",
    "Neck": "neck",
    "Head": "head",
}
for _side, _s in (("Left", "left"), ("Right", "right")):
    POSE_BONES.update(
        {
            f"{_side}Shoulder": f"{_s}_collar",
            f"{_side}UpperArm": f"{_s}_shoulder",
            f"{_side}LowerArm": f"{_s}_elbow",
            f"{_side}Hand": f"{_s}_wrist",
            f"{_side}UpperLeg": f"{_s}_hip",
            f"{_side}LowerLeg": f"{_s}_knee",
            f"{_side}Foot": f"{_s}_ankle",
            f"{_side}Toes": f"{_s}_foot",
        }
    )
FOOT_REST = FORWARD - np.array([0.0, 0.3, 0.0])  # the toe's direction from the ankle in the rest pose
FOOT_REST = FOOT_REST / np.linalg.norm(FOOT_REST)
_J = {name: k for k, name in enumerate(JOINT_NAMES)}


def xyzw_to_matrix(q) -> np.ndarray:
    """A rotation matrix from a quaternion (x, y, z, w) (any length but zero)."""
    x, y, z, w = (float(v) for v in q)
    return quaternion_to_matrix(np.array([w, x, y, z]))


def matrix_to_xyzw(m: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) as (x, y, z, w), w >= 0, from rotation matrices (..., 3, 3)."""
    q = matrix_to_quaternion(m)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def parent_present(bone: str, present) -> str | None:
    """The bone's nearest ancestor among present (None: the root)."""
    p = BONE_PARENTS[bone]
    while p is not None and p not in present:
        p = BONE_PARENTS[p]
    return p


def humanoid_world(
    bones: Mapping[str, tuple[np.ndarray, np.ndarray]],
    root: tuple[np.ndarray, np.ndarray] | None = None,
    scale: float = 1.0,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World (position, rotation matrix) of each bone in BONES that arrived, in Unity's frame.

    bones: name -> (local position (3,), local rotation (3, 3)); root: the avatar root's
    (position, rotation) in the world (default the origin); scale: the root's (uniform)
    scale, which scales every local position below it.
    Bones not in BONES (eyes, jaw, other fingers) are ignored.
    """
    root_pos = np.zeros(3) if root is None else np.asarray(root[0], dtype=np.float64)
    root_rot = np.eye(3) if root is None else np.asarray(root[1], dtype=np.float64)
    world: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name in BONES:
        if name not in bones:
            continue
        pos, rot = bones[name]
        parent = parent_present(name, bones)
        p_pos, p_rot = (root_pos, root_rot) if parent is None else world[parent]
        world[name] = (p_pos + p_rot @ (scale * np.asarray(pos, dtype=np.float64)), p_rot @ rot)
    return world


class MissingBones(ValueError):
    """A pose lacks bones SMPL-24 cannot do without."""


def humanoid_joints(
    bones: Mapping[str, tuple[np.ndarray, np.ndarray]],
    root: tuple[np.ndarray, np.ndarray] | None = None,
    scale: float = 1.0,
) -> np.ndarray:
    """SMPL-24 joints (24, 3) in dany's frame from local bone transforms in Unity's (see the module doc).

    Raises MissingBones naming the REQUIRED_BONES that did not arrive.
    """
    missing = [b for b in REQUIRED_BONES if b not in bones]
    if missing:
        raise MissingBones(f"lacks {', '.join(missing)}")
    world = humanoid_world(bones, root, scale)
    pos = {k: reflect_x_points(v[0]) for k, v in world.items()}
    rot = {k: reflect_x_rotations(v[1]) for k, v in world.items()}
    known = {joint: pos[bone] for joint, bone in SMPL_FROM_BONES.items() if bone in pos}
    neck = pos.get("Neck")
    chain = [b for b in ("Spine", "Chest", "UpperChest") if b in pos]
    if neck is None:  # no neck: the spine's top is what the arms hang from
        known.update(zip(("spine1", "spine2", "spine3"), (pos[b] for b in chain), strict=False))
    elif len(chain) == 3:
        known.update(spine1=pos["Spine"], spine2=pos["Chest"], spine3=pos["UpperChest"])
    elif len(chain) == 2:
        known.update(spine1=pos[chain[0]], spine2=pos[chain[1]], spine3=0.5 * (pos[chain[1]] + neck))
    else:
        c0 = pos[chain[0]]
        known.update(spine1=c0, spine2=0.5 * (c0 + neck), spine3=0.35 * c0 + 0.65 * neck)
    for side, s, out in (("Left", "left", LEFT), ("Right", "right", RIGHT)):
        if f"{s}_foot" not in known:
            shin = np.linalg.norm(pos[f"{side}Foot"] - pos[f"{side}LowerLeg"])
            known[f"{s}_foot"] = pos[f"{side}Foot"] + rot[f"{side}Foot"] @ FOOT_REST * (FOOT_LENGTH * shin)
        if f"{s}_hand" not in known:
            forearm = np.linalg.norm(pos[f"{side}Hand"] - pos[f"{side}LowerArm"])
            known[f"{s}_hand"] = pos[f"{side}Hand"] + rot[f"{side}Hand"] @ out * (HAND_EXTENSION * forearm)
    return complete_joints(known)


def humanoid_pose(rotations: JointRotations) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Local bone transforms in Unity's frame that pose a VRM-normalised rig as the joints.

    rotations: SMPL-24 rotations against a T-pose rest facing +z (`RotationSolver`, best
    with aim="observed"). Returns (bone names (POSE_BONES), positions (T, B, 3) in metres,
    quaternions (T, B, 4) as (x, y, z, w)): the Hips at the pelvis (local to an avatar root
    at the origin), each other bone at its rest offset from its parent.
    """
    names = list(POSE_BONES)
    idx = [_J[POSE_BONES[b]] for b in names]
    n = len(rotations)
    offsets = np.broadcast_to(rotations.rest.offsets[idx], (n, len(idx), 3)).copy()
    offsets[:, 0] = rotations.root
    local = reflect_x_rotations(rotations.local[:, idx])
    return names, reflect_x_points(offsets), matrix_to_xyzw(local)
