"""BVH parsing, forward kinematics and the SMPL-24 mapping, against hand-computed joints."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from dany.engine.errors import MotionFormatError
from dany.engine.motion.bvh import (
    bvh_pair_paths,
    bvh_units,
    forward_kinematics,
    match_bvh,
    parse_bvh,
    rest_height,
    rest_positions,
    write_bvh_pair,
)
from dany.engine.motion.bvh import write_bvh as write_bvh_file
from dany.engine.motion.files import STATURE_M, load_pair, read_bvh, read_npz
from dany.engine.motion.rotations import solve_rotations
from dany.engine.motion.skeleton import BONES, FEET, HEAD, JOINT_NAMES

ROOT = Path(__file__).resolve().parents[1]
TAKE_10 = ROOT / "data" / "cmu_salsa" / "take_10.npz"
DATA = Path(__file__).resolve().parent / "data"
LEAD_EXCERPT = DATA / "60_10_excerpt.bvh"  # CMU 60_10_scaled.bvh, first 160 frames (tests/data/README.md)
FOLLOW_EXCERPT = DATA / "61_10_excerpt.bvh"

# hip (root, 6 channels) -> spine -> arm -> End Site; rotations in ZXY order.
TINY_HIERARCHY = """HIERARCHY
ROOT hip
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT arm
    {
      OFFSET 1 0 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 0 1
      }
    }
  }
}
"""

# Per frame: hip tx ty tz rz rx ry | spine rz rx ry | arm rz rx ry (degrees).
TINY_MOTION = np.array(
    [
        [1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0],  # rest pose, translated
        [0, 0, 0, 90, 0, 0, 0, 0, 0, 0, 0, 0],  # root turned 90 deg about z
        [0, 0, 0, 90, 90, 0, 0, 0, 0, 0, 0, 0],  # z then x: the order matters
        [0, 0, 0, 0, 0, 0, 0, 0, 90, 0, 0, 0],  # spine turned 90 deg about y
        [0.5, -1, 2, 30, -20, 45, 10, 60, -35, -70, 15, 25],  # generic angles
    ],
    dtype=float,
)

# World positions (hip, spine, arm, arm end site) worked out by hand for frames 0-3.
HAND_EXPECTED = np.array(
    [
        [[1, 2, 3], [1, 3, 3], [2, 3, 3], [2, 3, 4]],
        [[0, 0, 0], [-1, 0, 0], [-1, 1, 0], [-1, 1, 1]],
        [[0, 0, 0], [0, 0, 1], [0, 1, 1], [1, 1, 1]],
        [[0, 0, 0], [0, 1, 0], [0, 1, -1], [1, 1, -1]],
    ],
    dtype=float,
)


def rot(axis: str, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def zxy(z: float, x: float, y: float) -> np.ndarray:
    return rot("z", z) @ rot("x", x) @ rot("y", y)


def expected_generic(row: np.ndarray) -> np.ndarray:
    r_hip = zxy(*row[3:6])
    r_spine = r_hip @ zxy(*row[6:9])
    r_arm = r_spine @ zxy(*row[9:12])
    hip = row[:3]
    spine = hip + r_hip @ np.array([0, 1, 0])
    arm = spine + r_spine @ np.array([1, 0, 0])
    end = arm + r_arm @ np.array([0, 0, 1])
    return np.stack([hip, spine, arm, end])


def write_bvh(path: Path, motion: np.ndarray, frame_time: float = 1 / 30, hierarchy: str = TINY_HIERARCHY):
    rows = "\n".join(" ".join(f"{v:.6f}" for v in r) for r in motion)
    path.write_text(f"{hierarchy}MOTION\nFrames: {len(motion)}\nFrame Time: {frame_time:.6f}\n{rows}\n")
    return path


def full_map(**overrides: str | list[str]) -> dict[str, str | list[str]]:
    mapping: dict[str, str | list[str]] = {name: "hip" for name in JOINT_NAMES}
    mapping.update(overrides)
    return mapping


def test_parse_reads_hierarchy_and_frame_rate(tmp_path):
    bvh = parse_bvh(write_bvh(tmp_path / "tiny.bvh", TINY_MOTION))
    assert bvh.names == ["hip", "spine", "arm", "arm.end"]
    assert [j.parent for j in bvh.joints] == [-1, 0, 1, 2]
    assert bvh.motion.shape == (5, 12)
    assert bvh.fps == 30.0


def test_forward_kinematics_matches_hand_computed_joints(tmp_path):
    world = forward_kinematics(parse_bvh(write_bvh(tmp_path / "tiny.bvh", TINY_MOTION)))
    assert world.shape == (5, 4, 3)
    np.testing.assert_allclose(world[:4], HAND_EXPECTED, atol=1e-5)
    np.testing.assert_allclose(world[4], expected_generic(TINY_MOTION[4]), atol=1e-5)


def test_rotation_order_follows_channel_order(tmp_path):
    hierarchy = TINY_HIERARCHY.replace("Zrotation Xrotation Yrotation", "Xrotation Zrotation Yrotation", 1)
    motion = TINY_MOTION[[2]][:, [0, 1, 2, 4, 3, 5, 6, 7, 8, 9, 10, 11]]  # same angles, X channel first
    world = forward_kinematics(parse_bvh(write_bvh(tmp_path / "xzy.bvh", motion, hierarchy=hierarchy)))
    r = rot("x", 90) @ rot("z", 90)
    np.testing.assert_allclose(world[0, 1], r @ [0, 1, 0], atol=1e-5)
    assert not np.allclose(world[0, 1], HAND_EXPECTED[2, 1], atol=1e-3)


def test_rest_height_is_vertical_extent_of_rest_pose(tmp_path):
    assert rest_height(parse_bvh(write_bvh(tmp_path / "tiny.bvh", TINY_MOTION))) == pytest.approx(1.0)


def test_read_bvh_with_joint_map_gives_smpl_joints_in_metres(tmp_path):
    path = write_bvh(tmp_path / "tiny.bvh", TINY_MOTION)
    jmap = tmp_path / "map.json"
    jmap.write_text(json.dumps(full_map(head="arm.end", left_wrist="arm", spine3=["spine", "arm"])))
    joints, fps = read_bvh(path, joint_map=jmap, scale=1.0)
    assert fps == 30.0 and joints.shape == (5, 24, 3) and joints.dtype == np.float32
    np.testing.assert_allclose(joints[:4, JOINT_NAMES.index("head")], HAND_EXPECTED[:, 3], atol=1e-5)
    np.testing.assert_allclose(joints[:4, JOINT_NAMES.index("left_wrist")], HAND_EXPECTED[:, 2], atol=1e-5)
    np.testing.assert_allclose(joints[:4, 0], HAND_EXPECTED[:, 0], atol=1e-5)
    mean = 0.5 * (HAND_EXPECTED[:, 1] + HAND_EXPECTED[:, 2])
    np.testing.assert_allclose(joints[:4, JOINT_NAMES.index("spine3")], mean, atol=1e-5)
    # Default scale maps the rest stature (1 file unit here: no unit) to STATURE_M, with a warning.
    with pytest.warns(UserWarning, match="tiny.bvh: the rest pose is 1 units tall.*rescaled to 1.7 m"):
        scaled, _ = read_bvh(path, joint_map=jmap)
    np.testing.assert_allclose(scaled, joints * STATURE_M, atol=1e-5)


# Bandai-Namco / MotionBuilder style: 6 channels on every joint, the position values repeating
# the OFFSETs (the joints' local translations), in centimetres.
SIX_CHANNEL_HIERARCHY = """HIERARCHY
ROOT Hips
{
  OFFSET 0 95 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 12 -1
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 50 2
      CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 20 0
      }
    }
  }
  JOINT LeftUpLeg
  {
    OFFSET 9 -5 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -42 1
      CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
      JOINT LeftFoot
      {
        OFFSET 0 -40 -2
        CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 -6 12
        }
      }
    }
  }
}
"""
SIX_OFFSETS = np.array(
    [[0, 95, 0], [0, 12, -1], [0, 50, 2], [9, -5, 0], [0, -42, 1], [0, -40, -2]], dtype=float
)


def test_position_channels_are_the_local_translation_on_every_joint(tmp_path):
    """Each joint's position channels replace its OFFSET (not add to it): bones keep their length."""
    rotations = np.array(
        [[0, 0, 0] * 6, [10, -20, 30, 5, 15, -25, 0, 40, 0, -30, 0, 10, 0, 60, 0, 20, -10, 0]], float
    )
    motion = np.zeros((2, 36))
    for j in range(6):
        motion[:, 6 * j : 6 * j + 3] = SIX_OFFSETS[j]
        motion[:, 6 * j + 3 : 6 * j + 6] = rotations[:, 3 * j : 3 * j + 3]
    motion[1, :3] = [30, 90, -20]  # the root moves: its channels are where it is
    bvh = parse_bvh(write_bvh(tmp_path / "bandai.bvh", motion, hierarchy=SIX_CHANNEL_HIERARCHY))
    world = forward_kinematics(bvh)
    names = bvh.names  # Hips Spine Head Head.end LeftUpLeg LeftLeg LeftFoot LeftFoot.end
    # The rest frame: the pelvis 95 cm up (not 190), the foot 8 cm above the floor.
    np.testing.assert_allclose(world[0, 0], [0, 95, 0])
    np.testing.assert_allclose(world[0, names.index("LeftFoot")], [9, 8, -1])
    np.testing.assert_allclose(world[1, 0], [30, 90, -20])
    bones = [("Spine", "Hips"), ("Head", "Spine"), ("LeftUpLeg", "Hips"), ("LeftLeg", "LeftUpLeg")]
    for k, (child, parent) in enumerate([*bones, ("LeftFoot", "LeftLeg")], start=1):
        lengths = np.linalg.norm(world[:, names.index(child)] - world[:, names.index(parent)], axis=1)
        np.testing.assert_allclose(lengths, np.linalg.norm(SIX_OFFSETS[k]), rtol=1e-9)
    # The rest pose is the OFFSETs alone, whatever the channels hold: toe tip 2 cm, head top 177 cm.
    np.testing.assert_allclose(rest_positions(bvh)[names.index("Head")], [0, 157, 1])
    assert rest_height(bvh) == pytest.approx(175.0)
    units = bvh_units(bvh, STATURE_M)
    assert (units.unit, units.scale, units.notice) == ("centimetres", 0.01, None)


def test_position_channels_on_some_axes_keep_the_offset_on_the_others(tmp_path):
    hierarchy = TINY_HIERARCHY.replace(
        "OFFSET 0 1 0\n    CHANNELS 3 Zrotation", "OFFSET 0 1 0\n    CHANNELS 4 Yposition Zrotation"
    )
    motion = np.insert(TINY_MOTION[[0]], 6, 2.5, axis=1)  # the spine's Yposition: 2.5
    world = forward_kinematics(parse_bvh(write_bvh(tmp_path / "ypos.bvh", motion, hierarchy=hierarchy)))
    np.testing.assert_allclose(world[0, 1], [1, 4.5, 3])


@pytest.mark.parametrize(
    ("factor", "unit", "scale"),
    [
        (1.7, "metres", 1.0),
        (170.0, "centimetres", 0.01),
        (67.0, "inches", 0.0254),
        (1700.0, "millimetres", 0.001),
    ],
)
def test_units_are_told_from_the_stature(tmp_path, factor, unit, scale):
    hierarchy = TINY_HIERARCHY.replace("OFFSET 0 1 0", f"OFFSET 0 {factor} 0")
    bvh = parse_bvh(write_bvh(tmp_path / "tall.bvh", TINY_MOTION, hierarchy=hierarchy))
    units = bvh_units(bvh, STATURE_M)
    assert (units.unit, units.scale, units.notice) == (unit, scale, None)
    assert units.stature == pytest.approx(factor)


def test_cmu_units_rescale_silently():
    bvh = parse_bvh(LEAD_EXCERPT)
    units = bvh_units(bvh, STATURE_M, "CMU")
    assert units.unit == "rescaled" and units.notice is None
    assert units.scale == pytest.approx(STATURE_M / units.stature)
    assert bvh_units(bvh, STATURE_M).notice is not None  # another rig would be told
    # A CMU rig rescales whatever its height, even one that would read as inches.
    for joint in bvh.joints:
        joint.offset = joint.offset * (68.0 / units.stature)
    assert bvh_units(bvh, STATURE_M, "CMU").scale == pytest.approx(STATURE_M / 68.0)
    assert bvh_units(bvh, STATURE_M).unit == "inches"


def test_read_bvh_resamples_to_requested_rate(tmp_path):
    t = np.arange(61) / 60.0
    motion = np.zeros((61, 12))
    motion[:, 0] = t  # root moves 1 unit/s along x
    path = write_bvh(tmp_path / "slide.bvh", motion, frame_time=1 / 60)
    jmap = tmp_path / "map.json"
    jmap.write_text(json.dumps(full_map()))
    joints, fps = read_bvh(path, fps=30.0, joint_map=jmap, scale=1.0)
    assert fps == 30.0 and len(joints) == 31
    np.testing.assert_allclose(joints[:, 0, 0], np.arange(31) / 30.0, atol=1e-3)


def test_truncated_bvh_names_the_file(tmp_path):
    path = write_bvh(tmp_path / "short.bvh", TINY_MOTION)
    text = path.read_text().replace("Frames: 5", "Frames: 9")
    path.write_text(text)
    with pytest.raises(MotionFormatError, match="short.bvh.*truncated"):
        parse_bvh(path)


def test_frame_with_missing_values_is_rejected(tmp_path):
    path = write_bvh(tmp_path / "ragged.bvh", TINY_MOTION)
    lines = path.read_text().splitlines()
    lines[-1] = " ".join(lines[-1].split()[:-3])
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MotionFormatError, match="ragged.bvh.*frame 4 has 9 values, expected 12"):
        parse_bvh(path)


@pytest.mark.parametrize(
    "text",
    [
        "not a bvh at all\n",
        TINY_HIERARCHY + "Frames: 1\nFrame Time: 0.03\n" + " ".join(["0"] * 12),  # no MOTION
        TINY_HIERARCHY.replace("  }\n}\n", "  }\n") + "MOTION\nFrames: 0\nFrame Time: 0.03\n",  # braces
        TINY_HIERARCHY.replace("OFFSET 0 1 0", "OFFSET 0 one 0") + "MOTION\nFrames: 0\nFrame Time: 0.03\n",
        TINY_HIERARCHY + "MOTION\nFrames: 1\nFrame Time: 0\n" + " ".join(["0"] * 12),  # zero frame time
        TINY_HIERARCHY + "MOTION\n",
    ],
)
def test_malformed_bvh_names_the_file(tmp_path, text):
    path = tmp_path / "broken.bvh"
    path.write_text(text)
    with pytest.raises(MotionFormatError, match="broken.bvh"):
        parse_bvh(path)


def test_missing_bvh_names_the_file(tmp_path):
    with pytest.raises(MotionFormatError, match="nowhere.bvh"):
        parse_bvh(tmp_path / "nowhere.bvh")


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_non_finite_motion_is_rejected(tmp_path, bad):
    path = write_bvh(tmp_path / "nan.bvh", TINY_MOTION)
    lines = path.read_text().splitlines()
    values = lines[-2].split()
    values[4] = bad
    lines[-2] = " ".join(values)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MotionFormatError, match="nan.bvh.*NaN"):
        parse_bvh(path)


def test_unknown_skeleton_without_joint_map_asks_for_one(tmp_path):
    path = write_bvh(tmp_path / "robot.bvh", TINY_MOTION)
    with pytest.raises(MotionFormatError, match="robot.bvh.*not recognised.*joint map"):
        read_bvh(path)


def test_joint_map_missing_joints_names_the_unmapped_smpl_joints(tmp_path):
    path = write_bvh(tmp_path / "robot.bvh", TINY_MOTION)
    mapping = full_map()
    for name in ("left_hand", "right_hand", "head"):
        del mapping[name]
    jmap = tmp_path / "partial.json"
    jmap.write_text(json.dumps(mapping))
    with pytest.raises(MotionFormatError) as err:
        read_bvh(path, joint_map=jmap)
    msg = str(err.value)
    assert "robot.bvh" in msg and "unmapped" in msg
    for name in ("head", "left_hand", "right_hand"):
        assert name in msg
    assert "pelvis" not in msg


def test_joint_map_naming_absent_bvh_joints_names_them(tmp_path):
    path = write_bvh(tmp_path / "robot.bvh", TINY_MOTION)
    jmap = tmp_path / "typo.json"
    jmap.write_text(json.dumps(full_map(head="heda", neck=["spine", "nek"])))
    with pytest.raises(MotionFormatError, match="robot.bvh.*not in the file: heda, nek"):
        read_bvh(path, joint_map=jmap)


@pytest.mark.parametrize(
    ("content", "problem"),
    [("{not json", "not a readable JSON"), ("[1, 2]", "JSON object"), ('{"toes": "hip"}', "toes")],
)
def test_bad_joint_map_file_names_it(tmp_path, content, problem):
    path = write_bvh(tmp_path / "robot.bvh", TINY_MOTION)
    jmap = tmp_path / "bad_map.json"
    jmap.write_text(content)
    with pytest.raises(MotionFormatError, match=f"bad_map.json.*{problem}"):
        read_bvh(path, joint_map=jmap)


def check_cmu_body(joints: np.ndarray) -> None:
    """Human-sized (head 1.4-1.8 m above the lowest foot), feet on the floor, finite."""
    assert joints.shape[1:] == (24, 3) and np.isfinite(joints).all()
    feet = joints[:, list(FEET), 1].min(axis=1)
    head_height = joints[:, HEAD, 1] - feet
    assert 1.4 < np.median(head_height) < 1.8
    assert -0.05 < np.median(feet) < 0.12
    assert np.percentile(feet, 95) < 0.3


@pytest.mark.skipif(not TAKE_10.exists(), reason="CMU takes not converted")
def test_converted_cmu_take_is_a_human_couple_at_30_fps():
    take = read_npz(TAKE_10)
    assert take.fps == 30.0
    assert take.partner is not None and take.lead.shape == take.partner.shape
    assert take.lead.shape == (300, 24, 3)
    for joints in (take.lead, take.partner):
        check_cmu_body(joints)
    gap = np.linalg.norm(take.lead[:, 0, [0, 2]] - take.partner[:, 0, [0, 2]], axis=1)
    assert 0.2 < np.median(gap) < 2.0  # a salsa couple stands within arm's reach


def test_raw_cmu_bvh_is_recognised_and_matches_the_converted_take():
    lead, fps = read_bvh(LEAD_EXCERPT, fps=30.0)
    assert fps == 30.0
    assert parse_bvh(LEAD_EXCERPT).fps == 120.0
    assert len(lead) == 160 * 30 // 120
    check_cmu_body(lead)
    pair = load_pair("take_10", LEAD_EXCERPT, FOLLOW_EXCERPT, 30.0)
    converted = read_npz(TAKE_10)
    # Resampling pads both ends along a line fitted to the whole signal: a short excerpt differs
    # from the whole take for ~10 frames at each end (measured up to 1.7 mm), and agrees between.
    inner = slice(10, 30)
    np.testing.assert_allclose(pair.lead[inner], converted.lead[inner], atol=1e-5)
    np.testing.assert_allclose(pair.partner[inner], converted.partner[inner], atol=1e-5)


# Writing BVH: what Blender's importer reads, line by line.
_NUMBER = r"-?\d+(\.\d+)?(e-?\d+)?"


def check_blender_grammar(text: str) -> tuple[list[str], int]:
    """The joint names and frame count of a BVH written as Blender's importer parses it, else AssertionError."""
    lines = [line.split() for line in text.splitlines()]
    assert lines[0] == ["HIERARCHY"]
    names: list[str] = []
    depth, k, n_channels, roots = 0, 1, 0, 0
    while lines[k] != ["MOTION"]:
        words = lines[k]
        if words[0] in ("ROOT", "JOINT"):
            assert len(words) == 2 and (words[0] == "ROOT") == (depth == 0)
            roots += words[0] == "ROOT"
            names.append(words[1])
            assert lines[k + 1] == ["{"] and lines[k + 2][0] == "OFFSET" and lines[k + 3][0] == "CHANNELS"
            assert len(lines[k + 2]) == 4 and all(re.fullmatch(_NUMBER, w) for w in lines[k + 2][1:])
            count = int(lines[k + 3][1])
            channels = lines[k + 3][2:]
            assert len(channels) == count == (6 if words[0] == "ROOT" else 3)
            assert all(re.fullmatch("[XYZ](position|rotation)", c) for c in channels)
            assert sorted(c[0] for c in channels if c.endswith("rotation")) == ["X", "Y", "Z"]
            n_channels += count
            depth += 1
            k += 4
        elif words == ["End", "Site"]:
            assert lines[k + 1] == ["{"] and lines[k + 2][0] == "OFFSET" and lines[k + 3] == ["}"]
            k += 4
        else:
            assert words == ["}"], words
            depth -= 1
            k += 1
    assert depth == 0 and roots == 1
    assert lines[k + 1][0] == "Frames:" and lines[k + 2][:2] == ["Frame", "Time:"]
    n_frames = int(lines[k + 1][1])
    rows = lines[k + 3 :]
    assert len(rows) == n_frames and all(len(r) == n_channels for r in rows)
    assert all(re.fullmatch(_NUMBER, v) for r in rows for v in r)
    return names, n_frames


@pytest.mark.skipif(not TAKE_10.exists(), reason="CMU takes not converted")
def test_written_bvh_reads_back_as_the_joints(tmp_path):
    """Write, parse, forward kinematics: the joints within a centimetre (bar the take's stretched frames)."""
    take = read_npz(TAKE_10)
    lead = take.lead.astype(np.float64)
    path = write_bvh_file(tmp_path / "out" / "lead.bvh", lead, take.fps)
    text = path.read_text()
    names, n_frames = check_blender_grammar(text)
    assert sorted(names) == sorted(JOINT_NAMES) and names[0] == "pelvis" and n_frames == len(lead)
    assert "Frame Time: 0.03333333" in text
    bvh = parse_bvh(path)
    assert match_bvh(bvh).naming == "dany (SMPL-24)"
    units = bvh_units(bvh, STATURE_M, "dany (SMPL-24)")
    assert units.unit == "centimetres" and 150 < units.stature < 190
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no rescaling surprise
        back, fps = read_bvh(path)
    assert fps == 30.0 and back.shape == lead.shape
    err = np.linalg.norm(back - lead, axis=-1)
    rest = solve_rotations(lead).rest
    stretch = np.stack(
        [np.abs(np.linalg.norm(lead[:, j] - lead[:, p], axis=-1) - rest.lengths[j]) for j, p in BONES], 1
    )
    rigid = stretch.max(axis=1) < 0.003
    assert rigid.mean() > 0.9 and err[rigid].max() < 0.01
    assert np.median(err) < 0.001
    # The T-pose rest in the file: the left arm's bones along +x, the legs' straight down.
    offsets = {j.name: j.offset for j in bvh.joints}
    for name in ("left_elbow", "left_wrist", "left_hand"):
        assert offsets[name][0] > 0 and np.allclose(offsets[name][1:], 0)
    for name in ("left_knee", "left_ankle"):
        assert offsets[name][1] < 0 and np.allclose(offsets[name][[0, 2]], 0)
    np.testing.assert_allclose(offsets["pelvis"], 0)


def test_written_bvh_options_give_the_same_joints(tmp_path):
    lead, _ = read_bvh(LEAD_EXCERPT)
    lead = lead.astype(np.float64)
    cm, _ = read_bvh(write_bvh_file(tmp_path / "a.bvh", lead, 120.0))
    np.testing.assert_allclose(cm, lead, atol=1e-4)  # a rigid skeleton comes back to 0.1 mm
    for order, unit in (("XYZ", "m"), ("YXZ", "cm")):
        path = write_bvh_file(tmp_path / f"{order}.bvh", lead, 120.0, order=order, unit=unit)
        assert f"CHANNELS 3 {order[0]}rotation {order[1]}rotation {order[2]}rotation" in path.read_text()
        other, fps = read_bvh(path)
        assert fps == 120.0
        np.testing.assert_allclose(other, cm, atol=1e-4)
    names = [f"bone{k}" for k in range(24)]
    text = write_bvh_file(tmp_path / "named.bvh", lead[:2], 120.0, names).read_text()
    assert "ROOT bone0" in text and "JOINT bone23" in text


def test_a_couple_is_written_as_two_bvh_files_in_one_world(tmp_path):
    pair = load_pair("take_10", LEAD_EXCERPT, FOLLOW_EXCERPT, 30.0)
    lead_path, partner_path = write_bvh_pair(tmp_path / "take_10.bvh", pair.lead, pair.partner, pair.fps)
    assert (lead_path.name, partner_path.name) == ("take_10_lead.bvh", "take_10_partner.bvh")
    assert bvh_pair_paths(tmp_path / "take_10") == (lead_path, partner_path)
    for path, joints in ((lead_path, pair.lead), (partner_path, pair.partner)):
        assert check_blender_grammar(path.read_text())[0][0] == "pelvis"
        back, _ = read_bvh(path)
        np.testing.assert_allclose(back[10:30], joints[10:30], atol=0.01)
    lead, _ = read_bvh(lead_path)
    partner, _ = read_bvh(partner_path)
    gap = np.linalg.norm(lead[:, 0] - partner[:, 0], axis=-1)
    np.testing.assert_allclose(gap, np.linalg.norm(pair.lead[:, 0] - pair.partner[:, 0], axis=-1), atol=1e-4)


@pytest.mark.parametrize(
    ("kwargs", "problem"),
    [
        ({"joints": np.zeros((5, 23, 3))}, "shape"),
        ({"joints": np.full((5, 24, 3), np.nan)}, "NaN"),
        ({"names": ["a"] * 24}, "24 different"),
        ({"unit": "inch"}, "unit"),
        ({"fps": 0.0}, "fps"),
        ({"order": "XXY"}, "permutation"),
    ],
)
def test_write_bvh_refuses_bad_input(tmp_path, kwargs, problem):
    args = {"joints": np.zeros((5, 24, 3)), "fps": 30.0} | kwargs
    with pytest.raises(ValueError, match=problem):
        write_bvh_file(tmp_path / "bad.bvh", **args)
