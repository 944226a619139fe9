"""BVH reading: hierarchy, forward kinematics, and mapping a skeleton to SMPL-24."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dany.engine.errors import MotionFormatError
from dany.engine.motion.skeleton import JOINT_NAMES

# CMU salsa skeleton (subjects 60/61) -> SMPL-24. A value names a BVH joint, "<joint>.end"
# its end site, or a list of names whose positions are averaged.
CMU_TO_SMPL: dict[str, str | list[str]] = {
    "pelvis": "hip",
    "left_hip": "lThigh",
    "right_hip": "rThigh",
    "spine1": "abdomen",
    "left_knee": "lShin",
    "right_knee": "rShin",
    "spine2": "chest",
    "left_ankle": "lFoot",
    "right_ankle": "rFoot",
    "spine3": ["chest", "neck"],
    "left_foot": "lFoot.end",
    "right_foot": "rFoot.end",
    "neck": "neck",
    "left_collar": "lCollar",
    "right_collar": "rCollar",
    "head": "head",
    "left_shoulder": "lShldr",
    "right_shoulder": "rShldr",
    "left_elbow": "lForeArm",
    "right_elbow": "rForeArm",
    "left_wrist": "lHand",
    "right_wrist": "rHand",
    "left_hand": "lMid1",
    "right_hand": "rMid1",
}


@dataclass
class BvhJoint:
    name: str
    parent: int
    offset: np.ndarray  # (3,)
    channels: list[str] = field(default_factory=list)


@dataclass
class Bvh:
    """A parsed BVH: joints (end sites included as '<parent>.end'), frame time, channel values."""

    joints: list[BvhJoint]
    frame_time: float
    motion: np.ndarray  # (T, n_channels)

    @property
    def fps(self) -> float:
        fps = 1.0 / self.frame_time
        return float(round(fps)) if abs(fps - round(fps)) < 0.01 else fps

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]


def parse_bvh(path: str | Path) -> Bvh:
    """Parse a BVH file; a truncated or malformed file raises MotionFormatError naming it."""
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise MotionFormatError(f"{path}: cannot read ({exc.strerror})") from exc
    try:
        return _parse(text)
    except (ValueError, IndexError) as exc:
        raise MotionFormatError(f"{path}: not a valid BVH file ({exc})") from exc


def _parse(text: str) -> Bvh:
    head, sep, motion_text = text.partition("MOTION")
    if not sep:
        raise ValueError("no MOTION section")
    tokens = head.split()
    if not tokens or tokens[0] != "HIERARCHY":
        raise ValueError("no HIERARCHY section")
    joints: list[BvhJoint] = []
    stack: list[int] = []
    i = 1
    pending: BvhJoint | None = None
    while i < len(tokens):
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            pending = BvhJoint(tokens[i + 1], stack[-1] if stack else -1, np.zeros(3))
            i += 2
        elif tok == "End":
            parent = stack[-1]
            pending = BvhJoint(joints[parent].name + ".end", parent, np.zeros(3))
            i += 2
        elif tok == "{":
            if pending is None:
                raise ValueError("'{' without a joint")
            joints.append(pending)
            stack.append(len(joints) - 1)
            pending = None
            i += 1
        elif tok == "}":
            stack.pop()
            i += 1
        elif tok == "OFFSET":
            joints[stack[-1]].offset = np.array([float(t) for t in tokens[i + 1 : i + 4]])
            i += 4
        elif tok == "CHANNELS":
            n = int(tokens[i + 1])
            joints[stack[-1]].channels = tokens[i + 2 : i + 2 + n]
            i += 2 + n
        else:
            raise ValueError(f"unexpected token {tok!r} in HIERARCHY")
    if stack or not joints:
        raise ValueError("unbalanced braces in HIERARCHY")

    lines = motion_text.strip().splitlines()
    if len(lines) < 2:
        raise ValueError("MOTION section is truncated")
    n_frames = int(lines[0].split(":")[1])
    frame_time = float(lines[1].split(":")[1])
    if frame_time <= 0:
        raise ValueError(f"frame time {frame_time} is not positive")
    n_channels = sum(len(j.channels) for j in joints)
    rows = [line.split() for line in lines[2 : 2 + n_frames] if line.strip()]
    if len(rows) < n_frames:
        raise ValueError(f"truncated: header says {n_frames} frames, file has {len(rows)}")
    if any(len(r) != n_channels for r in rows):
        bad = next(k for k, r in enumerate(rows) if len(r) != n_channels)
        raise ValueError(f"frame {bad} has {len(rows[bad])} values, expected {n_channels}")
    motion = np.array(rows, dtype=np.float64)
    if not np.isfinite(motion).all():
        raise ValueError("motion holds NaN or Inf values")
    return Bvh(joints, frame_time, motion)


def _axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices (T,3,3) about x, y or z."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    if axis == "X":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == "Y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def forward_kinematics(bvh: Bvh) -> np.ndarray:
    """World positions (T, n_joints, 3) of every joint and end site, in file units."""
    n_frames = bvh.motion.shape[0]
    rot = np.zeros((len(bvh.joints), n_frames, 3, 3))
    pos = np.zeros((len(bvh.joints), n_frames, 3))
    col = 0
    for j, joint in enumerate(bvh.joints):
        local_rot = np.broadcast_to(np.eye(3), (n_frames, 3, 3)).copy()
        local_pos = np.broadcast_to(joint.offset, (n_frames, 3)).copy()
        for ch in joint.channels:
            values = bvh.motion[:, col]
            col += 1
            axis, kind = ch[0].upper(), ch[1:].lower()
            if kind == "position":
                local_pos[:, "XYZ".index(axis)] += values
            elif kind == "rotation":
                # BVH channel order is the order rotations compose (intrinsic).
                local_rot = local_rot @ _axis_rotation(axis, values)
            else:
                raise MotionFormatError(f"unknown BVH channel {ch!r} on joint {joint.name}")
        if joint.parent < 0:
            rot[j], pos[j] = local_rot, local_pos
        else:
            p = joint.parent
            pos[j] = pos[p] + np.einsum("tij,tj->ti", rot[p], local_pos)
            rot[j] = rot[p] @ local_rot
    return pos.transpose(1, 0, 2)


def rest_height(bvh: Bvh) -> float:
    """Stature of the rest pose (all rotations zero) in file units."""
    rest = Bvh(bvh.joints, bvh.frame_time, np.zeros((1, bvh.motion.shape[1])))
    pts = forward_kinematics(rest)[0]
    return float(pts[:, 1].max() - pts[:, 1].min())


def load_joint_map(path: str | Path) -> dict[str, str | list[str]]:
    """A joint-map file: JSON object from SMPL-24 joint name to BVH joint name(s)."""
    path = Path(path)
    try:
        mapping = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MotionFormatError(f"{path}: not a readable JSON joint map ({exc})") from exc
    if not isinstance(mapping, dict):
        raise MotionFormatError(f"{path}: a joint map must be a JSON object")
    unknown = sorted(set(mapping) - set(JOINT_NAMES))
    if unknown:
        raise MotionFormatError(f"{path}: not SMPL-24 joint names: {', '.join(unknown)}")
    return mapping


def guess_joint_map(bvh: Bvh) -> dict[str, str | list[str]] | None:
    """The built-in map whose joint names the file has (the CMU skeleton), else None."""
    names = set(bvh.names)
    needed = {n for v in CMU_TO_SMPL.values() for n in ([v] if isinstance(v, str) else v)}
    return CMU_TO_SMPL if needed <= names else None


def to_smpl(bvh: Bvh, joint_map: dict[str, str | list[str]], source: str = "BVH") -> np.ndarray:
    """SMPL-24 joint positions (T,24,3) in file units; unmapped joints are named in the error."""
    missing = [n for n in JOINT_NAMES if n not in joint_map]
    if missing:
        raise MotionFormatError(f"{source}: joint map leaves SMPL joints unmapped: {', '.join(missing)}")
    index = {name: k for k, name in enumerate(bvh.names)}
    absent = sorted(
        {n for v in joint_map.values() for n in ([v] if isinstance(v, str) else v) if n not in index}
    )
    if absent:
        raise MotionFormatError(f"{source}: joints not in the file: {', '.join(absent)}")
    world = forward_kinematics(bvh)
    out = np.empty((world.shape[0], len(JOINT_NAMES), 3))
    for j, name in enumerate(JOINT_NAMES):
        src = joint_map[name]
        cols = [index[src]] if isinstance(src, str) else [index[s] for s in src]
        out[:, j] = world[:, cols].mean(axis=1)
    return out
