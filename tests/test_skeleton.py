"""SMPL-24 layout, mirror, heading and the model pose representation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dany.engine.motion.files import read_npz
from dany.engine.motion.pose import MODEL_ROWS, ROOT_MOTION, body, root_xz, to_model, to_world, turn, velocity
from dany.engine.motion.skeleton import (
    BONES,
    JOINT_NAMES,
    LOWER_BODY,
    MIRROR,
    PARENTS,
    UPPER_BODY,
    heading,
    mirror,
    root_relative,
    rotate_y,
)

TAKE_10 = Path(__file__).resolve().parents[1] / "data" / "cmu_salsa" / "take_10.npz"


@pytest.fixture(scope="module")
def dance() -> np.ndarray:
    if TAKE_10.exists():
        return read_npz(TAKE_10).lead[:120]
    rng = np.random.default_rng(0)
    return (t_pose()[None] + 0.05 * rng.normal(size=(120, 24, 3))).astype(np.float32)


def t_pose() -> np.ndarray:
    """A T-pose facing +z (left side on +x), pelvis 0.9 m above the floor."""
    side = {"left": 1.0, "right": -1.0}
    place = {
        "pelvis": (0, 0.9),
        "hip": (0.1, 0.85),
        "knee": (0.1, 0.5),
        "ankle": (0.1, 0.1),
        "foot": (0.1, 0.0),
        "spine1": (0, 1.0),
        "spine2": (0, 1.15),
        "spine3": (0, 1.3),
        "neck": (0, 1.45),
        "head": (0, 1.6),
        "collar": (0.08, 1.4),
        "shoulder": (0.18, 1.4),
        "elbow": (0.45, 1.4),
        "wrist": (0.7, 1.4),
        "hand": (0.78, 1.4),
    }
    pose = np.zeros((24, 3), dtype=np.float32)
    for j, name in enumerate(JOINT_NAMES):
        s, _, part = name.partition("_")
        x, y = place[part] if part else place[name]
        pose[j] = (side.get(s, 0.0) * x, y, 0.04 if part == "foot" else 0.0)
    return pose


def counterpart(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


def test_mirror_table_pairs_left_and_right_by_name():
    assert tuple(JOINT_NAMES.index(counterpart(n)) for n in JOINT_NAMES) == MIRROR
    assert sum(n.startswith("left_") for n in JOINT_NAMES) == 9


def test_mirror_twice_is_identity(dance):
    assert np.array_equal(mirror(mirror(dance)), dance)


def test_mirror_swaps_sides_and_negates_x(dance):
    m = mirror(dance)
    assert m.shape == dance.shape
    for j, name in enumerate(JOINT_NAMES):
        k = JOINT_NAMES.index(counterpart(name))
        np.testing.assert_array_equal(m[:, j, 0], -dance[:, k, 0])
        np.testing.assert_array_equal(m[:, j, 1:], dance[:, k, 1:])
    lw, rw = JOINT_NAMES.index("left_wrist"), JOINT_NAMES.index("right_wrist")
    assert not np.allclose(m[:, lw], dance[:, lw])
    np.testing.assert_allclose(m[:, rw, 0], -dance[:, lw, 0])


def test_mirrored_t_pose_is_itself():
    pose = t_pose()
    np.testing.assert_allclose(mirror(pose), pose, atol=1e-7)


def test_mirror_does_not_change_the_input(dance):
    before = dance.copy()
    mirror(dance)
    assert np.array_equal(dance, before)


def test_t_pose_facing_plus_z_has_heading_zero():
    assert heading(t_pose()) == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("angle", [0.3, -1.2, np.pi / 2, 2.5])
def test_heading_of_rotated_pose_grows_by_the_angle(dance, angle):
    before = heading(dance)
    after = heading(rotate_y(dance, angle))
    diff = np.angle(np.exp(1j * (after - before)))  # wrapped to (-pi, pi]
    np.testing.assert_allclose(diff, angle, atol=1e-4)


def test_rotate_y_quarter_turn_maps_plus_z_to_plus_x():
    p = np.array([[0.0, 1.0, 1.0]])
    np.testing.assert_allclose(rotate_y(p, np.pi / 2), [[1.0, 1.0, 0.0]], atol=1e-12)


def test_rotate_y_per_frame_angles_keep_lengths_and_height(dance):
    angles = np.linspace(0, 2 * np.pi, len(dance))
    r = rotate_y(dance, angles)
    assert r.dtype == dance.dtype
    np.testing.assert_allclose(r[..., 1], dance[..., 1])
    np.testing.assert_allclose(
        np.hypot(r[..., 0], r[..., 2]), np.hypot(dance[..., 0], dance[..., 2]), rtol=1e-5
    )
    np.testing.assert_allclose(heading(r[5]), heading(rotate_y(dance[5], angles[5])), atol=1e-6)


def test_heading_of_mirror_image_is_negated(dance):
    np.testing.assert_allclose(np.sin(heading(mirror(dance))), -np.sin(heading(dance)), atol=1e-5)


def test_upper_lower_split_is_15_and_9_disjoint_and_covers_all_joints():
    assert len(UPPER_BODY) == 15 and len(LOWER_BODY) == 9
    assert not set(UPPER_BODY) & set(LOWER_BODY)
    assert set(UPPER_BODY) | set(LOWER_BODY) == set(range(24))
    upper = {JOINT_NAMES[j] for j in UPPER_BODY}
    lower = {JOINT_NAMES[j] for j in LOWER_BODY}
    assert {"head", "left_hand", "right_hand", "spine1", "neck"} <= upper
    assert {"pelvis", "left_foot", "right_foot", "left_knee", "right_hip"} <= lower
    assert {MIRROR[j] for j in UPPER_BODY} == set(UPPER_BODY)  # the mirror keeps each half whole


def test_parents_form_a_tree_rooted_at_the_pelvis():
    assert PARENTS[0] == -1 and all(0 <= p < j for j, p in enumerate(PARENTS) if j)
    assert all(PARENTS[MIRROR[j]] == MIRROR[p] for j, p in enumerate(PARENTS) if p >= 0)
    assert len(BONES) == 23
    named = {(JOINT_NAMES[c], JOINT_NAMES[p]) for c, p in BONES}
    assert {("left_knee", "left_hip"), ("head", "neck"), ("right_hand", "right_wrist")} <= named


def test_root_relative_puts_the_pelvis_at_the_origin(dance):
    rel = root_relative(dance)
    assert np.abs(rel[:, 0]).max() == 0
    np.testing.assert_allclose(rel[:, 15] - rel[:, 7], dance[:, 15] - dance[:, 7], atol=1e-6)


def test_model_frame_keeps_pelvis_height_and_drops_floor_position_and_heading(dance):
    frames = to_model(dance)
    assert frames.shape == (len(dance), MODEL_ROWS, 3)
    np.testing.assert_array_equal(frames[:, 0, [0, 2]], 0.0)
    np.testing.assert_array_equal(frames[:, 0, 1], dance[:, 0, 1])
    # the body in the dancer's own heading frame: it faces +z on every frame
    np.testing.assert_allclose(heading(body(frames)), 0.0, atol=1e-5)
    span = np.linalg.norm(body(frames)[:, 15] - body(frames)[:, 7], axis=-1)  # head to ankle
    np.testing.assert_allclose(span, np.linalg.norm(dance[:, 15] - dance[:, 7], axis=-1), atol=1e-5)
    # where the couple stands and which way it faces change nothing but the first frame's step
    moved = rotate_y(dance, 1.1) + np.array([3.0, 0.0, -2.0], dtype=np.float32)
    np.testing.assert_allclose(to_model(moved)[1:], frames[1:], atol=1e-4)
    assert not np.allclose(to_model(dance + np.array([0, 0.5, 0], dtype=np.float32)), frames)


def test_root_motion_row_is_the_step_in_the_heading_frame_and_the_turn(dance):
    fps = 30.0
    frames = to_model(dance, fps)
    np.testing.assert_array_equal(frames[0, ROOT_MOTION], 0.0)
    step = dance[5, 0, [0, 2]] - dance[4, 0, [0, 2]]
    np.testing.assert_allclose(np.hypot(*velocity(frames[5], fps)), np.hypot(*step), atol=1e-6)
    h = np.unwrap(heading(dance))
    np.testing.assert_allclose(np.cumsum(turn(frames, fps)), h - h[0], atol=1e-4)


def test_to_world_inverts_to_model(dance):
    world = to_world(to_model(dance), root_xz(dance), heading(dance))
    np.testing.assert_allclose(world, dance, atol=1e-5)


def test_to_world_places_the_pose_at_the_given_floor_point(dance):
    world = to_world(to_model(dance), np.tile([[1.5, -0.5]], (len(dance), 1)), np.zeros(len(dance)))
    np.testing.assert_allclose(world[:, 0, [0, 2]], np.tile([[1.5, -0.5]], (len(dance), 1)), atol=1e-6)
    np.testing.assert_allclose(world[..., 1], dance[..., 1], atol=1e-5)
    np.testing.assert_allclose(heading(world), 0.0, atol=1e-5)
