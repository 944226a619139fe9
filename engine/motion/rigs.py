"""Recognising a performer's rig by its joint names, and mapping it to SMPL-24.

One table (CANDIDATES) lists, for each SMPL-24 joint, the names rigs give it, best
first, after normalisation (`normalise`): a namespace (`mixamorig:`, `Character1_`,
`Bip01 `) and separators are dropped, case is ignored and the side is written as a
`left`/`right` prefix, so `mixamorig:LeftUpLeg`, `UpperLeg_L`, `lThigh`, `HipLeft` and
`left_hip` become `leftupleg`, `leftupperleg`, `leftthigh`, `lefthip`, `lefthip`.
The joints are resolved in a fixed order and a rig joint taken by one SMPL joint is not
taken again, which settles the names rigs use for different joints: `LeftShoulder` is
the collar where the rig has an upper arm (`LeftArm`, `LeftUpperArm`), else the upper arm
(dany's own SMPL names); `LeftFoot` is the ankle unless the rig has `LeftAnkle`;
`LeftHand` the wrist unless it has `LeftWrist`.

Structural rules fill in the rest:

- spine1, spine2, spine3 come from the chain of joints between the pelvis and the neck
  (c0 lowest): 3 joints map one to one (Spine, Chest, UpperChest); 2 give c0, c1 and
  the midpoint of c1 and the neck (the CMU rule); 4 or more give c0, c[n-3], c[n-2] (the
  top one, an upper chest the collars hang from, is left out); 1 or 0 are filled in
  along the line to the neck.
- left_foot / right_foot: a toe joint, else the ankle's only child joint, else the
  ankle's End Site.
- left_hand / right_hand: a middle finger's base, else a child of the wrist named
  middle/mid, else the wrist's only child joint, else its End Site, else the forearm
  line extended by HAND_EXTENSION forearm lengths past the wrist.
- left_collar / right_collar without a collar or clavicle: halfway between the neck
  and the upper arm.

A skeleton with most of its joints recognised but some missing raises a
MotionFormatError naming the rig it looks like and the joints it lacks, in that rig's
spelling; a skeleton with few recognised joints is "not recognised". Either asks for a
joint map (`--joint-map`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dany.engine.errors import MotionFormatError
from dany.engine.motion.skeleton import JOINT_NAMES

# A joint map value: a rig joint name ("<joint>.end" for an End Site), a list of names
# whose positions are averaged, or names with weights (summing to 1) for a weighted sum.
JointSource = str | list[str] | dict[str, float]
JointMap = dict[str, JointSource]

SIDES = ("left", "right")
HAND_EXTENSION = 0.38  # SMPL's hand joint lies about 0.38 forearm lengths past the wrist
MIN_BONE = 0.02  # a child or End Site closer than this fraction of the stature is no bone
PARTIAL = 0.5  # recognising this fraction of the named joints makes a partial match

# For each SMPL-24 joint (sided ones with "{s}" for left/right), normalised rig names, best
# first. Resolved in this order, each side on its own: a name taken by an earlier joint is
# skipped (the upper arm before the collar, the ankle before the toe, the wrist before the hand).
CANDIDATES: dict[str, tuple[str, ...]] = {
    "pelvis": ("hips", "hip", "pelvis"),
    "neck": ("neck", "neck1", "neck01"),
    "head": ("head",),
    "{s}_hip": ("{s}upleg", "{s}upperleg", "{s}thigh", "{s}hip"),
    "{s}_knee": ("{s}leg", "{s}lowerleg", "{s}shin", "{s}knee", "{s}calf"),
    "{s}_ankle": ("{s}ankle", "{s}foot"),
    "{s}_foot": ("{s}toebase", "{s}toes", "{s}toe", "{s}toe0", "{s}foot"),
    "{s}_shoulder": ("{s}upperarm", "{s}arm", "{s}shldr", "{s}shoulder"),
    "{s}_collar": ("{s}collar", "{s}clavicle", "{s}shoulder"),
    "{s}_elbow": ("{s}forearm", "{s}lowerarm", "{s}elbow"),
    "{s}_wrist": ("{s}wrist", "{s}hand"),
    "{s}_hand": ("{s}handmiddle1", "{s}middleproximal", "{s}middle1", "{s}mid1", "{s}hand"),
}
# (SMPL-24 joint, its candidates) in resolution order, sides spelled out.
RESOLUTION: tuple[tuple[str, tuple[str, ...]], ...] = tuple(
    (key.replace("{s}", side), tuple(c.replace("{s}", side) for c in cands))
    for side in ("", *SIDES)
    for key, cands in CANDIDATES.items()
    if ("{s}" in key) == bool(side)
)

# The rigs dany knows, with how each spells the SMPL joints above (for recognising which
# rig a file looks like and naming what it lacks). {Side} is Left/Right, {s} l/r, {S} L/R.
_PARTS = (
    "pelvis",
    "neck",
    "head",
    "hip",
    "knee",
    "ankle",
    "foot",
    "collar",
    "shoulder",
    "elbow",
    "wrist",
    "hand",
)


def _spelled(names: str) -> dict[str, str]:
    return dict(zip(_PARTS, names.split(), strict=True))


NAMINGS: dict[str, dict[str, str]] = {
    "dany (SMPL-24)": _spelled(" ".join(p if k < 3 else "{side}_" + p for k, p in enumerate(_PARTS))),
    "CMU": _spelled(
        "hip neck head {s}Thigh {s}Shin {s}Foot {s}Foot.end {s}Collar {s}Shldr {s}ForeArm {s}Hand {s}Mid1"
    ),
    "LAFAN1 / Motorica / Axis Neuron": _spelled(
        "Hips Neck Head {Side}UpLeg {Side}Leg {Side}Foot {Side}ToeBase {Side}Shoulder {Side}Arm {Side}ForeArm "
        "{Side}Hand {Side}HandMiddle1"
    ),
    "Mixamo": _spelled(
        "Hips Neck Head {Side}UpLeg {Side}Leg {Side}Foot {Side}ToeBase {Side}Shoulder {Side}Arm {Side}ForeArm "
        "{Side}Hand {Side}HandMiddle1"
    ),
    "Unity (HumanBodyBones)": _spelled(
        "Hips Neck Head {Side}UpperLeg {Side}LowerLeg {Side}Foot {Side}Toes {Side}Shoulder {Side}UpperArm "
        "{Side}LowerArm {Side}Hand {Side}MiddleProximal"
    ),
    "Rokoko": _spelled(
        "Hips Neck Head {Side}Thigh {Side}Shin {Side}Foot {Side}Toe {Side}Shoulder {Side}Arm {Side}ForeArm "
        "{Side}Hand {Side}HandMiddle1"
    ),
    "_L/_R": _spelled(
        "Hips Neck Head UpperLeg_{S} LowerLeg_{S} Foot_{S} Toes_{S} Shoulder_{S} UpperArm_{S} LowerArm_{S} "
        "Hand_{S} Middle1_{S}"
    ),
}

_SEPARATORS = re.compile(r"[\s_\-.]+")
_NAMESPACE_END = ":|"
_SEPARATOR_CHARS = " _-."


@dataclass
class SkeletonMatch:
    """What `match_skeleton` found: the rig it looks like, the joint map, the fallbacks used."""

    naming: str  # a key of NAMINGS
    joint_map: JointMap  # every SMPL-24 joint -> rig joint name(s), as `to_smpl` takes it
    fallbacks: list[str] = field(default_factory=list)  # one line per SMPL joint filled in by a rule


def strip_namespace(name: str) -> str:
    """The name after its last ':' or '|' (`mixamorig:Hips` -> `Hips`)."""
    for ch in _NAMESPACE_END:
        name = name.rsplit(ch, 1)[-1]
    return name


def common_prefix(names: Sequence[str]) -> str:
    """A namespace all the names share (`Character1_`, `Bip01`), else ''.

    The longest common prefix, cut after its last separator; without a separator it
    counts only when at least 4 characters long and there are 5 or more names.
    """
    names = [strip_namespace(n) for n in names]
    if len(names) < 2:
        return ""
    prefix = os.path.commonprefix(names)
    cut = max(prefix.rfind(ch) for ch in _SEPARATOR_CHARS)
    if cut >= 0:
        return prefix[: cut + 1]
    return prefix if len(prefix) >= 4 and len(names) >= 5 else ""


def _split_side(name: str) -> tuple[str, str]:
    """('left' | 'right' | '', the rest of the name)."""
    m = re.match(r"(?i)(left|right)(.*)$", name)
    if m:
        return m.group(1).lower(), m.group(2)
    m = re.match(r"([lLrR])[\s_\-.](.*)$", name) or re.match(r"([lr])([A-Z].*)$", name)
    m = m or re.match(r"([LR])([A-Z][a-z].*)$", name)
    if m:
        return ("left" if m.group(1) in "lL" else "right"), m.group(2)
    m = re.match(r"(?i)(.*?)[\s_\-.](l|r|left|right)$", name) or re.match(r"(.*[a-z0-9])(Left|Right)$", name)
    if m:
        return ("left" if m.group(2).lower().startswith("l") else "right"), m.group(1)
    return "", name


def normalise(name: str, prefix: str = "") -> str:
    """The name as CANDIDATES spells it: `mixamorig:LeftUpLeg` -> `leftupleg`, `Foot_R` -> `rightfoot`."""
    name = strip_namespace(name)
    if prefix and name.startswith(prefix):
        name = name[len(prefix) :]
    name = name.strip(_SEPARATOR_CHARS)
    side, rest = _split_side(name)
    return side + _SEPARATORS.sub("", rest).lower()


def _spell(template: str, side: str) -> str:
    return template.format(side=side, Side=side.capitalize(), s=side[0], S=side[0].upper())


def _naming_name(naming: str, joint: str) -> str:
    """How `naming` spells SMPL `joint` (for messages)."""
    side, _, part = joint.partition("_") if joint.startswith(SIDES) else ("", "", joint)
    template = NAMINGS[naming].get(part if side else joint, joint)
    return _spell(template, side) if side else template


def _plain(name: str, prefix: str = "") -> str:
    """The name without namespace, separators or case, its side left where it is."""
    name = strip_namespace(name)
    name = name[len(prefix) :] if prefix and name.startswith(prefix) else name
    return _SEPARATORS.sub("", name).lower()


def _guess_naming(names: Sequence[str], prefix: str) -> str:
    """The naming of NAMINGS that spells most of the names as they are (side where it is written)."""
    present = {_plain(n, prefix) for n in names}
    scores = {}
    for naming, table in NAMINGS.items():
        spelled = {_plain(_spell(t, side)) for t in table.values() for side in SIDES}
        scores[naming] = len(spelled & present)
    best = max(scores, key=lambda k: scores[k])  # the first of equal scores: LAFAN1 before Mixamo
    if best == "LAFAN1 / Motorica / Axis Neuron" and any("mixamo" in n.lower() for n in [prefix, *names]):
        return "Mixamo"
    return best


def match_skeleton(
    names: Sequence[str],
    parents: Sequence[int],
    rest: np.ndarray,
    end_sites: Sequence[bool] | None = None,
    source: str = "BVH",
) -> SkeletonMatch:
    """Map a rig to SMPL-24 by its joint names.

    names, parents: the rig's joints (End Sites included, flagged in end_sites, named as
    the map should name them: `<joint>.end` for a BVH); rest: (J,3) rest-pose positions,
    used to tell a real bone from a zero-length one. Raises MotionFormatError naming
    source when the rig is not, or only partly, recognised.
    """
    names = list(names)
    rest = np.asarray(rest, dtype=np.float64)
    ends = list(end_sites) if end_sites is not None else [n.endswith(".end") for n in names]
    joints = [k for k in range(len(names)) if not ends[k]]
    prefix = common_prefix([names[k] for k in joints]) or common_prefix([names[k] for k in joints[1:]])
    normal: dict[str, int] = {}
    for k in joints:
        normal.setdefault(normalise(names[k], prefix), k)
    stature = float(np.ptp(rest[:, 1])) if len(rest) else 0.0
    min_bone = MIN_BONE * max(stature, 1e-9)
    children: dict[int, list[int]] = {}
    for k, p in enumerate(parents):
        children.setdefault(p, []).append(k)

    found: dict[str, int] = {}
    taken: set[int] = set()
    for joint, cands in RESOLUTION:
        for c in cands:
            k = normal.get(c)
            if k is not None and k not in taken:
                found[joint] = k
                taken.add(k)
                break

    mapping: JointMap = {}
    fallbacks: list[str] = []

    def bone_ok(a: int, b: int) -> bool:
        return float(np.linalg.norm(rest[a] - rest[b])) >= min_bone

    def only_child(k: int) -> int | None:
        kids = [c for c in children.get(k, []) if not ends[c]]
        return kids[0] if len(kids) == 1 and bone_ok(kids[0], k) else None

    def end_site(k: int) -> int | None:
        kids = [c for c in children.get(k, []) if ends[c] and bone_ok(c, k)]
        return kids[0] if kids else None

    for side in SIDES:
        foot, ankle = f"{side}_foot", found.get(f"{side}_ankle")
        if foot not in found and ankle is not None:
            k = only_child(ankle)
            k = k if k is not None else end_site(ankle)
            if k is not None:
                found[foot] = k
                fallbacks.append(f"{foot}: {names[k]} (below {names[ankle]})")
        hand, wrist = f"{side}_hand", found.get(f"{side}_wrist")
        if hand not in found and wrist is not None:
            kids = [c for c in children.get(wrist, []) if not ends[c]]
            mid = [c for c in kids if re.search("mid", normalise(names[c], prefix))]
            k = mid[0] if mid else only_child(wrist)
            k = k if k is not None else end_site(wrist)
            elbow = found.get(f"{side}_elbow")
            if k is not None:
                found[hand] = k
                fallbacks.append(f"{hand}: {names[k]} (below {names[wrist]})")
            elif elbow is not None:
                e = HAND_EXTENSION
                mapping[hand] = {names[wrist]: 1.0 + e, names[elbow]: -e}
                fallbacks.append(f"{hand}: the line {names[elbow]}-{names[wrist]} extended past the wrist")
        collar, upper, neck = f"{side}_collar", found.get(f"{side}_shoulder"), found.get("neck")
        if collar not in found and upper is not None and neck is not None:
            mapping[collar] = [names[neck], names[upper]]
            fallbacks.append(f"{collar}: halfway between {names[neck]} and {names[upper]}")

    missing = [j for j, _ in RESOLUTION if j not in found and j not in mapping]
    if "pelvis" in missing or len(missing) > (1 - PARTIAL) * len(RESOLUTION):
        shown = ", ".join(strip_namespace(names[k]) for k in joints[:6])
        raise MotionFormatError(
            f"{source}: skeleton not recognised (joints {shown}, ...); "
            "give a joint map file (--joint-map) from SMPL-24 names to this file's joints"
        )
    naming = _guess_naming([names[k] for k in joints], prefix)
    if missing:
        lacks = ", ".join(_naming_name(naming, j) for j in missing)
        raise MotionFormatError(
            f"{source}: skeleton looks like {naming} but lacks {lacks}; give a joint map (--joint-map)"
        )
    pelvis, neck = names[found["pelvis"]], names[found["neck"]]
    chain = _spine_chain(found["pelvis"], found["neck"], parents)
    if chain is None:
        raise MotionFormatError(
            f"{source}: skeleton looks like {naming} but its neck {neck} is not below its hips {pelvis}; "
            "give a joint map (--joint-map)"
        )
    for joint, k in found.items():
        mapping.setdefault(joint, names[k])
    mapping.update(_spine_map([names[k] for k in chain], pelvis, neck))
    return SkeletonMatch(naming, {j: mapping[j] for j in JOINT_NAMES}, fallbacks)


def _spine_chain(pelvis: int, neck: int, parents: Sequence[int]) -> list[int] | None:
    """Joints strictly between the pelvis and the neck, lowest first; None if the neck is not below it."""
    chain: list[int] = []
    k = parents[neck]
    while k >= 0 and k != pelvis:
        chain.append(k)
        k = parents[k]
    return chain[::-1] if k == pelvis else None


def _spine_map(chain: list[str], pelvis: str, neck: str) -> JointMap:
    n = len(chain)
    if n >= 4:
        return {"spine1": chain[0], "spine2": chain[n - 3], "spine3": chain[n - 2]}
    if n == 3:
        return dict(zip(("spine1", "spine2", "spine3"), chain, strict=True))
    if n == 2:
        return {"spine1": chain[0], "spine2": chain[1], "spine3": [chain[1], neck]}
    if n == 1:
        return {"spine1": chain[0], "spine2": [chain[0], neck], "spine3": {chain[0]: 0.35, neck: 0.65}}
    # SMPL's spine joints sit at about these fractions of the way from the pelvis to the neck.
    return {f"spine{i}": {pelvis: 1.0 - f, neck: f} for i, f in ((1, 0.21), (2, 0.49), (3, 0.58))}
