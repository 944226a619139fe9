"""Common rigs read without a joint map: each naming as a small T-pose BVH written here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dany.engine.errors import MotionFormatError
from dany.engine.motion.bvh import CMU_TO_SMPL, bvh_units, match_bvh, parse_bvh
from dany.engine.motion.files import load_pair, read_bvh
from dany.engine.motion.rigs import common_prefix, normalise
from dany.engine.motion.skeleton import JOINT_NAMES

DATA = Path(__file__).resolve().parent / "data"
J = {name: k for k, name in enumerate(JOINT_NAMES)}

# A T-pose in metres facing +z (left on +x), feet on the floor; positions by role.
LEG = {
    "upleg": (0.09, 0.90, 0.0),
    "leg": (0.09, 0.50, 0.01),
    "foot": (0.09, 0.08, -0.02),
    "toe": (0.09, 0.02, 0.12),
}
ARM = {
    "collar": (0.03, 1.42, 0.0),
    "arm": (0.17, 1.42, 0.0),
    "forearm": (0.45, 1.42, 0.0),
    "hand": (0.70, 1.42, 0.0),
    "finger": (0.79, 1.42, 0.0),
}
PELVIS, NECK, HEAD = (0.0, 0.95, 0.0), (0.0, 1.48, 0.0), (0.0, 1.58, 0.02)
LEG_ORDER = ("upleg", "leg", "foot", "toe")
ARM_ORDER = ("collar", "arm", "forearm", "hand", "finger")


def rig(
    names: dict[str, str], spine: list[str], prefix: str = "", extras: tuple[str, ...] = ()
) -> list[tuple[str, str | None, tuple[float, float, float]]]:
    """(name, parent, world position) of a T-pose; names maps roles ('{S}' = Left/Right etc.) to names.

    Roles left out of `names` are left out of the rig (their children hang from the parent).
    """

    def side_name(role: str, side: str) -> str | None:
        t = names.get(role)
        if t is None:
            return None
        return prefix + t.format(Side=side, S=side[0], s=side[0].lower())

    out: list[tuple[str, str | None, tuple[float, float, float]]] = [(prefix + names["pelvis"], None, PELVIS)]
    parent = prefix + names["pelvis"]
    for k, s in enumerate(spine):
        y = 1.0 + 0.35 * k / max(1, len(spine) - 1) if len(spine) > 1 else 1.1
        out.append((prefix + s, parent, (0.0, y, 0.0)))
        parent = prefix + s
    chest = parent
    out.append((prefix + names["neck"], chest, NECK))
    out.append((prefix + names["head"], prefix + names["neck"], HEAD))
    if "headtop" in extras:
        out.append((prefix + "HeadTop_End", prefix + names["head"], (0.0, 1.75, 0.02)))
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        parent = prefix + names["pelvis"]
        for role in LEG_ORDER:
            name = side_name(role, side)
            if name:
                x, y, z = LEG[role]
                out.append((name, parent, (sign * x, y, z)))
                parent = name
        parent = chest
        for role in ARM_ORDER:
            name = side_name(role, side)
            if name:
                x, y, z = ARM[role]
                out.append((name, parent, (sign * x, y, z)))
                parent = name
    return out


def bvh_text(joints, scale: float = 1.0, six: bool = False, frames: np.ndarray | None = None) -> str:
    """A BVH of the rig (OFFSETs in file units = metres * scale), End Sites on the leaves."""
    world = {n: np.array(p) * scale for n, _, p in joints}
    kids: dict[str | None, list[str]] = {}
    for n, parent, _ in joints:
        kids.setdefault(parent, []).append(n)
    lines = ["HIERARCHY"]
    n_channels = 0
    translations: dict[int, np.ndarray] = {}  # first channel of each joint's position channels -> offset

    def emit(name: str, parent: str | None, depth: int) -> None:
        nonlocal n_channels
        pad = "  " * depth
        off = world[name] - (world[parent] if parent else 0.0)
        translations[n_channels] = off
        lines.append(f"{pad}{'ROOT' if parent is None else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        if parent is None or six:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
            n_channels += 6
        else:
            lines.append(f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation")
            n_channels += 3
        for child in kids.get(name, []):
            emit(child, name, depth + 1)
        if not kids.get(name):
            end = 0.05 * scale * (off / (np.linalg.norm(off) or 1.0))
            if normalise(name).endswith("foot"):  # a foot without toes ends at the toes
                end = scale * np.array([0.0, -0.06, 0.12])
            lines.extend(
                [
                    f"{pad}  End Site",
                    pad + "  {",
                    f"{pad}    OFFSET {end[0]:.6f} {end[1]:.6f} {end[2]:.6f}",
                ]
            )
            lines.append(pad + "  }")
        lines.append(pad + "}")

    emit(joints[0][0], None, 0)
    if frames is None:
        frames = np.zeros((2, n_channels))
        for col, off in translations.items():  # position channels are the joints' translations
            if col == 0 or six:
                frames[:, col : col + 3] = off
        frames[1, 5] = 30.0  # the second frame turns the whole body 30 degrees about y
    lines += ["MOTION", f"Frames: {len(frames)}", "Frame Time: 0.033333"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in frames]
    return "\n".join(lines) + "\n"


MIXAMO = {
    "pelvis": "Hips",
    "neck": "Neck",
    "head": "Head",
    "upleg": "{Side}UpLeg",
    "leg": "{Side}Leg",
    "foot": "{Side}Foot",
    "toe": "{Side}ToeBase",
    "collar": "{Side}Shoulder",
    "arm": "{Side}Arm",
    "forearm": "{Side}ForeArm",
    "hand": "{Side}Hand",
    "finger": "{Side}HandMiddle1",
}
UNDERSCORE = {
    "pelvis": "Hips",
    "neck": "Neck",
    "head": "Head",
    "upleg": "UpperLeg_{S}",
    "leg": "LowerLeg_{S}",
    "foot": "Foot_{S}",
    "toe": "Toes_{S}",
    "collar": "Shoulder_{S}",
    "arm": "UpperArm_{S}",
    "forearm": "LowerArm_{S}",
    "hand": "Hand_{S}",
}
LAFAN = {k: v for k, v in MIXAMO.items() if k != "finger"} | {"toe": "{Side}Toe"}
AXIS_NEURON = {k: v for k, v in MIXAMO.items() if k not in ("finger", "toe")}
ROKOKO = {k: v for k, v in LAFAN.items()} | {"upleg": "{Side}Thigh", "leg": "{Side}Shin", "toe": "{Side}Toe"}
UNITY = {
    "pelvis": "Hips",
    "neck": "Neck",
    "head": "Head",
    "upleg": "{Side}UpperLeg",
    "leg": "{Side}LowerLeg",
    "foot": "{Side}Foot",
    "toe": "{Side}Toes",
    "collar": "{Side}Shoulder",
    "arm": "{Side}UpperArm",
    "forearm": "{Side}LowerArm",
    "hand": "{Side}Hand",
    "finger": "{Side}MiddleProximal",
}

# (label, rig, metres per file unit, the naming match_bvh should report, spine1-3 as mapped)
RIGS = [
    (
        "mixamo",
        rig(MIXAMO, ["Spine", "Spine1", "Spine2"], "mixamorig:", ("headtop",)),
        0.01,
        "Mixamo",
        ("mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2"),
    ),
    (
        "humanik",
        rig(MIXAMO, ["Spine", "Spine1", "Spine2"], "Character1_"),
        0.01,
        "LAFAN1 / Motorica / Axis Neuron",
        ("Character1_Spine", "Character1_Spine1", "Character1_Spine2"),
    ),
    ("underscore", rig(UNDERSCORE, ["Spine", "Chest"]), 1.0, "_L/_R", ("Spine", "Chest", ["Chest", "Neck"])),
    (
        "lafan1",
        rig(LAFAN, ["Spine", "Spine1", "Spine2"]),
        0.01,
        "LAFAN1 / Motorica / Axis Neuron",
        ("Spine", "Spine1", "Spine2"),
    ),
    (
        "axis_neuron",
        rig(AXIS_NEURON, ["Spine", "Spine1", "Spine2", "Spine3"]),
        0.0254,
        "LAFAN1 / Motorica / Axis Neuron",
        ("Spine", "Spine1", "Spine2"),
    ),
    (
        "rokoko",
        rig(ROKOKO, ["Spine1", "Spine2", "Spine3", "Spine4"]),
        0.01,
        "Rokoko",
        ("Spine1", "Spine2", "Spine3"),
    ),
    (
        "unity",
        rig(UNITY, ["Spine", "Chest", "UpperChest"]),
        1.0,
        "Unity (HumanBodyBones)",
        ("Spine", "Chest", "UpperChest"),
    ),
]


def expected_smpl(joints, mapping_spine=None) -> np.ndarray:
    """The SMPL-24 positions (metres) the rest T-pose above should give."""
    roles = {"pelvis": PELVIS, "neck": NECK, "head": HEAD}
    out = np.zeros((24, 3))
    out[J["pelvis"]], out[J["neck"]], out[J["head"]] = roles["pelvis"], roles["neck"], roles["head"]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        m = np.array([sign, 1.0, 1.0])
        out[J[f"{side}_hip"]] = m * LEG["upleg"]
        out[J[f"{side}_knee"]] = m * LEG["leg"]
        out[J[f"{side}_ankle"]] = m * LEG["foot"]
        out[J[f"{side}_collar"]] = m * ARM["collar"]
        out[J[f"{side}_shoulder"]] = m * ARM["arm"]
        out[J[f"{side}_elbow"]] = m * ARM["forearm"]
        out[J[f"{side}_wrist"]] = m * ARM["hand"]
    return out


@pytest.mark.parametrize(("label", "joints", "unit", "naming", "spine"), RIGS, ids=[r[0] for r in RIGS])
def test_common_rig_loads_without_a_map(tmp_path, label, joints, unit, naming, spine):
    path = tmp_path / f"{label}.bvh"
    path.write_text(bvh_text(joints, scale=1.0 / unit))
    bvh = parse_bvh(path)
    match = match_bvh(bvh, str(path))
    assert match.naming == naming
    assert (match.joint_map["spine1"], match.joint_map["spine2"], match.joint_map["spine3"]) == spine
    units = bvh_units(bvh, 1.7, naming)
    assert units.scale == pytest.approx(unit) and units.notice is None

    smpl, fps = read_bvh(path)
    assert smpl.shape == (2, 24, 3) and fps == pytest.approx(30.0, abs=0.01)
    rest = smpl[0]
    want = expected_smpl(joints)
    named = [J[n] for n in ("pelvis", "neck", "head")]
    named += [
        J[f"{s}_{p}"]
        for s in ("left", "right")
        for p in ("hip", "knee", "ankle", "collar", "shoulder", "elbow", "wrist")
    ]
    np.testing.assert_allclose(rest[named], want[named], atol=1e-4)
    # Feet on the floor, head on top, left on +x (the rig faces +z).
    feet = rest[[J["left_ankle"], J["right_ankle"], J["left_foot"], J["right_foot"]], 1]
    assert feet.min() == pytest.approx(0.02, abs=0.01) and feet.max() < 0.1
    assert rest[:, 1].argmax() == J["head"]
    for part in ("hip", "knee", "foot", "collar", "shoulder", "wrist", "hand"):
        assert rest[J[f"left_{part}"], 0] > 0.0 > rest[J[f"right_{part}"], 0]
    assert rest[J["left_foot"], 2] > rest[J["left_ankle"], 2] + 0.05  # toes forward
    hand = rest[J["left_hand"]] - rest[J["left_wrist"]]
    assert 0.04 < hand[0] < 0.15 and abs(hand[1]) < 1e-4  # beyond the wrist along the arm
    spine = rest[[J["pelvis"], J["spine1"], J["spine2"], J["spine3"], J["neck"]], 1]
    assert np.all(np.diff(spine) > 0)
    # The second frame turns the body 30 degrees about y: the pelvis stays, the hands move.
    np.testing.assert_allclose(smpl[1, 0], rest[0], atol=1e-5)
    assert smpl[1, J["left_wrist"], 2] < rest[J["left_wrist"], 2] - 0.2


def test_bandai_style_rig_with_six_channels_everywhere_stands_on_the_floor(tmp_path):
    """_L/_R names (Bandai-Namco's), centimetres, position channels on every joint repeating the OFFSETs."""
    path = tmp_path / "bandai.bvh"
    path.write_text(bvh_text(rig(UNDERSCORE, ["Spine", "Chest"]), scale=100.0, six=True))
    smpl, _ = read_bvh(path)
    assert smpl[0, J["pelvis"], 1] == pytest.approx(0.95, abs=1e-4)  # not 1.9 m
    np.testing.assert_allclose(smpl[0, J["left_ankle"]], LEG["foot"], atol=1e-4)
    np.testing.assert_allclose(smpl[0, J["head"]], HEAD, atol=1e-4)


def test_mixamo_without_forearms_names_what_it_lacks(tmp_path):
    names = {k: v for k, v in MIXAMO.items() if k != "forearm"}
    path = tmp_path / "partial.bvh"
    path.write_text(bvh_text(rig(names, ["Spine", "Spine1", "Spine2"], "mixamorig:"), scale=100.0))
    with pytest.raises(MotionFormatError) as err:
        read_bvh(path)
    msg = str(err.value)
    assert "partial.bvh" in msg and "looks like Mixamo" in msg and "--joint-map" in msg
    assert "lacks LeftForeArm, RightForeArm" in msg


def test_hand_without_fingers_or_end_site_extends_the_forearm(tmp_path):
    """A wrist with two unnamed children: left_hand is the forearm line extended."""
    joints = rig(LAFAN, ["Spine", "Spine1", "Spine2"])
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        joints.append((f"{side}HandThumb1", f"{side}Hand", (sign * 0.72, 1.40, 0.04)))
        joints.append((f"{side}HandPinky1", f"{side}Hand", (sign * 0.76, 1.42, -0.04)))
    path = tmp_path / "fingers.bvh"
    path.write_text(bvh_text(joints, scale=100.0))
    match = match_bvh(parse_bvh(path))
    assert match.joint_map["left_hand"] == {"LeftHand": 1.38, "LeftForeArm": -0.38}
    smpl, _ = read_bvh(path)
    np.testing.assert_allclose(smpl[0, J["left_hand"]], [0.70 + 0.38 * 0.25, 1.42, 0.0], atol=1e-4)


def test_rig_without_collars_puts_them_between_neck_and_arm(tmp_path):
    names = {k: v for k, v in UNITY.items() if k != "collar"}
    path = tmp_path / "nocollar.bvh"
    path.write_text(bvh_text(rig(names, ["Spine", "Chest", "UpperChest"])))
    assert match_bvh(parse_bvh(path)).joint_map["left_collar"] == ["Neck", "LeftUpperArm"]


def test_cmu_skeleton_maps_as_before():
    match = match_bvh(parse_bvh(DATA / "60_10_excerpt.bvh"))
    assert match.naming == "CMU"
    assert match.joint_map == CMU_TO_SMPL


def test_unrecognised_rig_says_so(tmp_path):
    path = tmp_path / "robot.bvh"
    path.write_text(
        bvh_text([("base", None, (0, 0, 0)), ("link1", "base", (0, 1, 0)), ("link2", "link1", (1, 1, 0))])
    )
    with pytest.raises(MotionFormatError, match="robot.bvh: skeleton not recognised.*joint map"):
        read_bvh(path)


@pytest.mark.parametrize(
    ("name", "normal"),
    [
        ("mixamorig:LeftUpLeg", "leftupleg"),
        ("UpperLeg_L", "leftupperleg"),
        ("Foot.R", "rightfoot"),
        ("lThigh", "leftthigh"),
        ("rShldr", "rightshldr"),
        ("HipLeft", "lefthip"),
        ("left_hip", "lefthip"),
        ("L Thigh", "leftthigh"),
        ("LowerLeg_L", "leftlowerleg"),
        ("Spine1", "spine1"),
        ("Hips", "hips"),
        ("RightHandMiddle1", "righthandmiddle1"),
    ],
)
def test_normalise_writes_the_side_as_a_prefix(name, normal):
    assert normalise(name) == normal


def test_common_prefix_is_a_namespace():
    assert common_prefix(["Character1_Hips", "Character1_Spine", "Character1_LeftUpLeg"]) == "Character1_"
    assert (
        common_prefix(["Bip01", "Bip01 Pelvis", "Bip01 Spine", "Bip01 L Thigh", "Bip01 R Thigh"]) == "Bip01"
    )
    assert common_prefix(["hip", "abdomen", "chest"]) == ""
    assert common_prefix(["mixamorig:Hips", "mixamorig:Spine"]) == ""  # the namespace goes with the ':'


def test_a_bvh_pair_in_centimetres_keeps_its_true_size(tmp_path):
    """load_pair tells the unit as read_bvh does: a Mixamo couple in cm is not rescaled to 1.70 m."""
    label, joints, unit, _, _ = RIGS[0]
    lead, partner = tmp_path / "a_lead.bvh", tmp_path / "a_partner.bvh"
    lead.write_text(bvh_text(joints, scale=1.0 / unit))
    partner.write_text(bvh_text(joints, scale=1.0 / unit))
    pair = load_pair("a", lead, partner, 30.0)
    alone, _ = read_bvh(lead, 30.0)
    np.testing.assert_allclose(pair.lead, alone, atol=1e-6)
    assert unit == 0.01 and pair.lead[0, J["head"], 1] == pytest.approx(
        expected_smpl(joints)[J["head"], 1], abs=1e-3
    )
