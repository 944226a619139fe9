"""BVH reading and writing: hierarchy, forward kinematics, units, mapping a skeleton to SMPL-24.

Position channels, on the root or on any joint, are the joint's local translation: where
a joint has them they replace its OFFSET (as Blender's importer reads them; files with
position channels on every joint, such as Bandai-Namco's and many MotionBuilder exports,
repeat the offset there). The rest pose (`rest_positions`, `rest_height`) is built from
the OFFSETs alone.

`write_bvh` writes SMPL-24 joints as a BVH that Blender and this reader take: one
skeleton per file (`write_bvh_pair` writes a couple as two files in one world frame).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dany.engine.errors import MotionFormatError
from dany.engine.motion.rigs import JointMap, SkeletonMatch, match_skeleton
from dany.engine.motion.rotations import (
    FORWARD,
    UP,
    RestSkeleton,
    axis_rotation,
    matrix_to_euler,
    solve_rotations,
)
from dany.engine.motion.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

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
                local_rot = local_rot @ axis_rotation(axis, values)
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
# Rigs whose files are rescaled to a standard stature whatever their height: CMU's (its "scaled"
# BVH files are ~1.2 units tall; dany has always read CMU files this way).
KNOWN_RESCALED = ("CMU",)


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
    with a notice. Rigs in KNOWN_RESCALED (CMU, by naming) are always rescaled, silently.
    """
    stature = rest_height(bvh)
    if stature <= 0:
        raise MotionFormatError(f"{source}: the rest pose has no height (all OFFSETs level)")
    if naming in KNOWN_RESCALED:
        return BvhUnits(stature_m / stature, "rescaled", stature)
    for unit, metres, low, high in UNIT_STATURES:
        if low <= stature <= high:
            return BvhUnits(metres, unit, stature)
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


# Writing. A unit of the file -> metres per unit.
WRITE_UNITS = {"cm": 0.01, "m": 1.0}
# End Sites of the leaves, in the rest pose, as a multiple of the leaf's own bone: the top of
# the head (so that the rest pose's height is a person's and the reader tells the unit), the
# finger tips and the toe tips.
END_SITES = {"head": (UP, 1.5), "left_hand": (None, 0.5), "right_hand": (None, 0.5)}
END_SITES |= {"left_foot": (FORWARD, 0.5), "right_foot": (FORWARD, 0.5)}


def write_bvh(
    path: str | Path,
    joints: np.ndarray,
    fps: float,
    names: tuple[str, ...] | list[str] = JOINT_NAMES,
    *,
    rest: RestSkeleton | None = None,
    order: str = "ZXY",
    unit: str = "cm",
) -> Path:
    """Write SMPL-24 joints (T,24,3) (metres, y up) as a BVH file; returns the path.

    The hierarchy is SMPL-24's, joints named by names (default the SMPL-24 names, which
    this reader recognises without a map), in the T-pose rest of `rotations` (OFFSETs are
    the rest bones: measured from the joints unless rest is given), in centimetres (or
    unit="m"), y up. The root (pelvis) has 6 channels (Xposition Yposition Zposition and
    the rotations) and OFFSET 0 0 0, so its position channels are its world position in
    both readings of BVH; every other joint has 3 rotation channels in the given order
    (ZXY: R = Rz Rx Ry). The leaves (head, hands, feet) are joints too, each closed by an
    End Site (END_SITES). Frame Time is 1/fps. Reading the file back
    (`files.read_bvh`) gives the joints back within the bones' stretch against the rest
    (under 1 cm on real takes); the unit is told from the rest pose's height, which for a
    dancer under about 1.45 m falls outside the centimetre range (the reader would then
    rescale, with a warning). In Blender: File > Import > Motion Capture (.bvh) with
    Scale 0.01 for centimetres (1.0 for unit="m").
    """
    path = Path(path)
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3) or len(joints) == 0:
        raise ValueError(f"joints have shape {joints.shape}, expected (T, 24, 3) with T > 0")
    if not np.isfinite(joints).all():
        raise ValueError("joints hold NaN or Inf")
    names = tuple(names)
    if (
        len(names) != NUM_JOINTS
        or len(set(names)) != NUM_JOINTS
        or any(not n or n.split() != [n] for n in names)
    ):
        raise ValueError("names must be 24 different joint names without spaces")
    if unit not in WRITE_UNITS:
        raise ValueError(f"unit {unit!r} is not one of {', '.join(WRITE_UNITS)}")
    if not fps > 0:
        raise ValueError(f"fps {fps} is not positive")
    if sorted(order.upper()) != ["X", "Y", "Z"]:
        raise ValueError(f"rotation order {order!r} is not a permutation of XYZ")
    scale = 1.0 / WRITE_UNITS[unit]
    rotations = solve_rotations(joints, rest)
    euler = matrix_to_euler(rotations.local, order)  # (T, 24, 3) degrees
    offsets = rotations.rest.offsets * scale
    rot_channels = " ".join(f"{axis}rotation" for axis in order.upper())
    children = {j: [c for c in range(NUM_JOINTS) if PARENTS[c] == j] for j in range(NUM_JOINTS)}
    lines = ["HIERARCHY"]
    dfs: list[int] = []

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        dfs.append(j)
        off = np.zeros(3) if j == 0 else offsets[j]
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {names[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        if j == 0:
            lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {rot_channels}")
        else:
            lines.append(f"{pad}\tCHANNELS 3 {rot_channels}")
        for c in children[j]:
            emit(c, depth + 1)
        if not children[j]:
            direction, times = END_SITES[JOINT_NAMES[j]]
            length = np.linalg.norm(offsets[j])
            if direction is None:
                direction = offsets[j] / length if length > 0 else np.zeros(3)
            end = np.asarray(direction) * times * length
            lines.extend(
                [f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {end[0]:.6f} {end[1]:.6f} {end[2]:.6f}"]
            )
            lines.append(f"{pad}\t}}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    values = np.concatenate([rotations.root[:, None] * scale, euler[:, dfs]], axis=1).reshape(len(joints), -1)
    lines += ["MOTION", f"Frames: {len(joints)}", f"Frame Time: {1.0 / fps:.8f}"]
    lines += [" ".join(f"{v:.5f}" for v in row) for row in values]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


def bvh_pair_paths(path: str | Path) -> tuple[Path, Path]:
    """Where `write_bvh_pair` puts a couple: <stem>_lead.bvh and <stem>_partner.bvh beside path."""
    path = Path(path)
    stem = path.stem if path.suffix.lower() == ".bvh" else path.name
    return path.with_name(f"{stem}_lead.bvh"), path.with_name(f"{stem}_partner.bvh")


def write_bvh_pair(
    path: str | Path, lead: np.ndarray, partner: np.ndarray, fps: float, **options
) -> tuple[Path, Path]:
    """Write a couple as two BVH files (`bvh_pair_paths`), one skeleton each, in one world frame.

    BVH has one ROOT per file as Blender (and most tools) read it; two files imported into
    one scene stand where the dancers stood, each with its own rest skeleton. options go
    to `write_bvh`.
    """
    lead_path, partner_path = bvh_pair_paths(path)
    return write_bvh(lead_path, lead, fps, **options), write_bvh(partner_path, partner, fps, **options)
