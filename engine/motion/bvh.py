"""BVH reading: hierarchy, forward kinematics, units, and mapping a skeleton to SMPL-24.

Position channels, on the root or on any joint, are the joint's local translation: where
a joint has them they replace its OFFSET (as Blender's importer reads them; files with
position channels on every joint, such as Bandai-Namco's and many MotionBuilder exports,
repeat the offset there). The rest pose (`rest_positions`, `rest_height`) is built from
the OFFSETs alone.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dany.engine.errors import MotionFormatError
from dany.engine.motion.rigs import JointMap, SkeletonMatch, match_skeleton
from dany.engine.motion.skeleton import JOINT_NAMES

# CMU salsa skeleton (subjects 60/61) -> SMPL-24, as `match_skeleton` finds it. A value names
# a BVH joint, "<joint>.end" its end site, or a list of names whose positions are averaged.
CMU_TO_SMPL: JointMap = {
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
    """World positions (T, n_joints, 3) of every joint and end site, in file units.

    A joint's local translation is its OFFSET, but along each axis it has a position
    channel for, the channel's value; its rotation channels compose in the order listed.
    """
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
                local_pos[:, "XYZ".index(axis)] = values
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


def rest_positions(bvh: Bvh) -> np.ndarray:
    """Positions (n_joints, 3) of the rest pose: OFFSETs only, no rotations, no channel values."""
    pos = np.zeros((len(bvh.joints), 3))
    for j, joint in enumerate(bvh.joints):
        pos[j] = joint.offset if joint.parent < 0 else pos[joint.parent] + joint.offset
    return pos


def rest_height(bvh: Bvh) -> float:
    """Stature of the rest pose (OFFSETs only) in file units: its vertical extent."""
    pts = rest_positions(bvh)
    return float(pts[:, 1].max() - pts[:, 1].min())


# (unit, metres per file unit, the rest stature range in file units that says the file is in it)
UNIT_STATURES: tuple[tuple[str, float, float, float], ...] = (
    ("metres", 1.0, 1.4, 2.1),
    ("centimetres", 0.01, 140.0, 210.0),
    ("inches", 0.0254, 55.0, 83.0),
    ("millimetres", 0.001, 1400.0, 2100.0),
)
KNOWN_RESCALED = ("CMU",)  # rigs whose files come in their own units (CMU's "scaled" BVH, stature ~1.2)


@dataclass(frozen=True)
class BvhUnits:
    """How a BVH's units become metres (`bvh_units`)."""

    scale: float  # metres per file unit
    unit: str  # a unit of UNIT_STATURES, or "rescaled" (the stature mapped to a standard one)
    stature: float  # the rest pose's stature in file units
    notice: str | None = None  # one line to warn with when the file was rescaled for want of a unit


def bvh_units(bvh: Bvh, stature_m: float, naming: str | None = None, source: str = "BVH") -> BvhUnits:
    """The file's unit, told from the rest pose's stature; else a rescale to stature_m.

    A stature of 1.4-2.1 file units is metres, 140-210 centimetres, 55-83 inches,
    1400-2100 millimetres. Any other is rescaled so that the rest pose is stature_m tall,
    with a notice, except for rigs in KNOWN_RESCALED (CMU), whose units are known not to be
    any of these.
    """
    stature = rest_height(bvh)
    for unit, metres, low, high in UNIT_STATURES:
        if low <= stature <= high:
            return BvhUnits(metres, unit, stature)
    if stature <= 0:
        raise MotionFormatError(f"{source}: the rest pose has no height (all OFFSETs level)")
    notice = None
    if naming not in KNOWN_RESCALED:
        notice = (
            f"{source}: the rest pose is {stature:.4g} units tall, no person's height in metres, "
            f"centimetres or inches; rescaled to {stature_m} m (give a scale to override)"
        )
    return BvhUnits(stature_m / stature, "rescaled", stature, notice)


def load_joint_map(path: str | Path) -> JointMap:
    """A joint-map file: JSON object from SMPL-24 joint name to BVH joint name(s).

    A value is a joint name (`"<joint>.end"` for its End Site), a list of names whose
    positions are averaged, or an object of names and weights (summing to 1).
    """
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
    for joint, src in mapping.items():
        ok = isinstance(src, str) or (isinstance(src, list) and src and all(isinstance(n, str) for n in src))
        ok = ok or (
            isinstance(src, dict)
            and src
            and all(isinstance(w, (int, float)) and not isinstance(w, bool) for w in src.values())
        )
        if not ok:
            raise MotionFormatError(
                f"{path}: {joint} maps to {src!r}; give a joint name, a list of names or {{name: weight}}"
            )
    return mapping


def match_bvh(bvh: Bvh, source: str = "BVH") -> SkeletonMatch:
    """The SMPL-24 map of a known rig, found by joint names (`rigs.match_skeleton`).

    Raises MotionFormatError naming source when the skeleton is not, or only partly,
    recognised (the message asks for a joint map).
    """
    parents = [j.parent for j in bvh.joints]
    ends = [j.name.endswith(".end") and not j.channels for j in bvh.joints]
    return match_skeleton(bvh.names, parents, rest_positions(bvh), ends, source)


def guess_joint_map(bvh: Bvh) -> JointMap | None:
    """The SMPL-24 map of a recognised rig (CMU, Mixamo, ...; see rigs.py), else None.

    A skeleton that looks like a known rig but lacks joints raises MotionFormatError.
    """
    try:
        return match_bvh(bvh).joint_map
    except MotionFormatError as exc:
        if "not recognised" in str(exc):
            return None
        raise


def _sources(src: object) -> list[str]:
    return [src] if isinstance(src, str) else list(src)  # a list, or a dict's keys


def to_smpl(bvh: Bvh, joint_map: JointMap, source: str = "BVH") -> np.ndarray:
    """SMPL-24 joint positions (T,24,3) in file units; unmapped joints are named in the error.

    A map value is a joint name, a list of names (their mean) or {name: weight} (a weighted sum).
    """
    missing = [n for n in JOINT_NAMES if n not in joint_map]
    if missing:
        raise MotionFormatError(f"{source}: joint map leaves SMPL joints unmapped: {', '.join(missing)}")
    index = {name: k for k, name in enumerate(bvh.names)}
    absent = sorted({n for v in joint_map.values() for n in _sources(v) if n not in index})
    if absent:
        raise MotionFormatError(f"{source}: joints not in the file: {', '.join(absent)}")
    world = forward_kinematics(bvh)
    out = np.empty((world.shape[0], len(JOINT_NAMES), 3))
    for j, name in enumerate(JOINT_NAMES):
        src = joint_map[name]
        if isinstance(src, dict):
            out[:, j] = sum(float(w) * world[:, index[s]] for s, w in src.items())
        else:
            cols = [index[s] for s in _sources(src)]
            out[:, j] = world[:, cols].mean(axis=1)
    return out
