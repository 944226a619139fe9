"""Rotations from joint positions and back: the T-pose rest, real takes, twists, conversions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dany.engine.motion.files import read_bvh, read_npz
from dany.engine.motion.rotations import (
    CHILD,
    RestSkeleton,
    RotationSolver,
    axis_rotation,
    euler_to_matrix,
    forward_kinematics,
    matrix_to_euler,
    matrix_to_quaternion,
    quaternion_to_matrix,
    reflect_x_points,
    reflect_x_rotations,
    rest_skeleton,
    solve_rotations,
)
from dany.engine.motion.skeleton import JOINT_NAMES, PARENTS

ROOT = Path(__file__).resolve().parents[1]
TAKE_10 = ROOT / "data" / "cmu_salsa" / "take_10.npz"
LEAD_EXCERPT = Path(__file__).resolve().parent / "data" / "60_10_excerpt.bvh"
J = {name: k for k, name in enumerate(JOINT_NAMES)}
needs_take = pytest.mark.skipif(not TAKE_10.exists(), reason="CMU takes not converted")


def cmu_rest() -> RestSkeleton:
    lead, _ = read_bvh(LEAD_EXCERPT)
    return rest_skeleton(lead.astype(np.float64))


def random_rotations(rng: np.random.Generator, shape: tuple[int, ...], max_deg: float) -> np.ndarray:
    axis = rng.normal(size=(*shape, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.radians(rng.uniform(0, max_deg, size=shape))
    q = np.concatenate([np.cos(angle / 2)[..., None], np.sin(angle / 2)[..., None] * axis], axis=-1)
    return quaternion_to_matrix(q)


def bone_stretch(joints: np.ndarray, rest: RestSkeleton) -> np.ndarray:
    """(T,24) how much each bone of the joints is longer or shorter than the rest bone."""
    lengths = np.stack(
        [np.linalg.norm(joints[:, j] - joints[:, PARENTS[j]], axis=-1) for j in range(1, 24)], 1
    )
    return np.concatenate([np.zeros((len(joints), 1)), np.abs(lengths - rest.lengths[1:])], axis=1)


def test_rest_tpose_is_all_identity():
    rest = cmu_rest()
    pose = rest.positions(np.array([0.3, 0.95, -1.0]))
    # The T-pose: arms along +x (left) and -x (right), legs straight down, feet forward, spine up.
    for side, sign in (("left", 1.0), ("right", -1.0)):
        arm = pose[[J[f"{side}_{p}"] for p in ("collar", "shoulder", "elbow", "wrist", "hand")]]
        assert (
            np.all(sign * np.diff(arm[:, 0]) > 0.0)
            and np.ptp(arm[:, 1]) < 1e-12
            and np.ptp(arm[:, 2]) < 1e-12
        )
        leg = pose[[J[f"{side}_{p}"] for p in ("hip", "knee", "ankle")]]
        assert np.all(np.diff(leg[:, 1]) < 0.0) and np.ptp(leg[:, 0]) < 1e-12 and np.ptp(leg[:, 2]) < 1e-12
        foot = pose[J[f"{side}_foot"]] - pose[J[f"{side}_ankle"]]
        assert foot[2] > 0.05 and abs(foot[0]) < 1e-12 and abs(foot[1]) < 1e-12
    spine = pose[[J[n] for n in ("spine1", "spine2", "spine3")]]
    assert np.all(np.diff(spine[:, 1]) > 0.0) and np.ptp(spine[:, 0]) < 1e-12 and np.ptp(spine[:, 2]) < 1e-12
    assert pose[J["head"], 1] > pose[J["neck"], 1] > pose[J["spine3"], 1]
    for given in (rest, None):  # with its own rest, or measuring the rest from the pose itself
        rot = solve_rotations(pose[None], given)
        np.testing.assert_allclose(rot.local[0], np.broadcast_to(np.eye(3), (24, 3, 3)), atol=1e-9)
        np.testing.assert_allclose(rot.root[0], pose[0])
        np.testing.assert_allclose(rot.quaternions()[0], np.tile([1.0, 0, 0, 0], (24, 1)), atol=1e-9)


def test_raw_cmu_bvh_round_trips_exactly():
    """Joints from a rigid skeleton (the CMU excerpt at its own 120 fps) come back to the micrometre."""
    lead, _ = read_bvh(LEAD_EXCERPT)
    lead = lead.astype(np.float64)
    rot = solve_rotations(lead)
    err = np.linalg.norm(rot.joints() - lead, axis=-1)
    assert err.max() < 1e-5


@needs_take
@pytest.mark.parametrize("who", ["lead", "partner"])
def test_cmu_take_round_trips_within_a_centimetre(who):
    """take_10 (resampled to 30 fps: a few frames' bones stretch) through solver and forward kinematics.

    Measured: lead max 47.7 mm, median 0.03 mm; partner max 23.4 mm, median 0.05 mm. Every
    frame whose bones are within 3 mm of the rest lengths is within 3.2 mm; the others
    are off by no more than their bones' stretch down the chain.
    """
    joints = getattr(read_npz(TAKE_10), who).astype(np.float64)
    rot = solve_rotations(joints)
    err = np.linalg.norm(rot.joints() - joints, axis=-1)
    stretch = bone_stretch(joints, rot.rest)
    rigid = stretch.max(axis=1) < 0.003
    assert rigid.mean() > 0.9
    assert err[rigid].max() < 0.01
    assert np.median(err) < 0.0005
    chain = stretch.copy()  # stretch summed from the pelvis down to each joint
    for j in range(1, 24):
        chain[:, j] += chain[:, PARENTS[j]]
    assert np.all(err <= chain + 0.005)
    assert np.isfinite(rot.local).all()
    eye = np.broadcast_to(np.eye(3), rot.local.shape)
    np.testing.assert_allclose(rot.local @ np.swapaxes(rot.local, -1, -2), eye, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rot.local), 1.0, atol=1e-9)


def test_any_rotations_of_the_rest_skeleton_are_reproduced():
    """Joints made by posing the rest skeleton come back exactly, whatever the twists."""
    rest = cmu_rest()
    rng = np.random.default_rng(0)
    local = random_rotations(rng, (50, 24), 70.0)
    root = rng.normal(size=(50, 3))
    joints = forward_kinematics(rest, local, root)
    rot = solve_rotations(joints, rest)
    np.testing.assert_allclose(rot.joints(), joints, atol=1e-9)
    np.testing.assert_allclose(rot.root, root)
    # The pelvis and the bones' directions are determined by the joints: those rotations agree.
    np.testing.assert_allclose(rot.local[:, 0], local[:, 0], atol=1e-9)


def test_a_straight_arm_keeps_the_twist_it_had_when_bent():
    """The forearm bends down (the upper arm twisted 90 deg), then straightens: the twist is held."""
    rest = cmu_rest()
    n_bent, n_straight = 10, 10
    bend = np.concatenate([np.linspace(90.0, 0.0, n_bent), np.zeros(n_straight)])
    local = np.broadcast_to(np.eye(3), (len(bend), 24, 3, 3)).copy()
    local[:, J["left_shoulder"]] = axis_rotation("X", 90.0)  # twist about the arm's own axis
    local[:, J["left_elbow"]] = axis_rotation("Y", -bend)  # bend in the twisted frame
    joints = forward_kinematics(rest, local, np.zeros((len(bend), 3)))
    rot = solve_rotations(joints, rest)
    np.testing.assert_allclose(rot.joints(), joints, atol=1e-9)
    np.testing.assert_allclose(rot.local[:, J["left_shoulder"]], local[:, J["left_shoulder"]], atol=1e-6)
    np.testing.assert_allclose(rot.local[:, J["left_elbow"]], local[:, J["left_elbow"]], atol=1e-6)
    # Without the bent frames before it, a straight arm has no twist to hold: the rest's.
    fresh = solve_rotations(joints[n_bent:], rest)
    np.testing.assert_allclose(
        fresh.local[:, J["left_shoulder"]], np.broadcast_to(np.eye(3), (n_straight, 3, 3)), atol=1e-6
    )


def test_elbows_and_knees_are_hinges():
    rest = cmu_rest()
    angles = np.linspace(5.0, 120.0, 12)
    local = np.broadcast_to(np.eye(3), (len(angles), 24, 3, 3)).copy()
    local[:, J["right_elbow"]] = axis_rotation("Y", angles)  # the right forearm bends forward (+z)
    local[:, J["left_knee"]] = axis_rotation("X", angles)  # the shin bends back
    local[:, J["left_hip"]] = axis_rotation("X", -angles)  # the thigh lifts forward
    joints = forward_kinematics(rest, local, np.zeros((len(angles), 3)))
    rot = solve_rotations(joints, rest)
    for name in ("right_elbow", "left_knee", "left_hip"):
        np.testing.assert_allclose(rot.local[:, J[name]], local[:, J[name]], atol=1e-6, err_msg=name)


@needs_take
def test_a_stream_solved_frame_by_frame_equals_the_take_solved_at_once():
    joints = read_npz(TAKE_10).lead[:60].astype(np.float64)
    whole = solve_rotations(joints)
    solver = RotationSolver(whole.rest)
    frames = np.concatenate([solver(joints[t : t + 1]).local for t in range(len(joints))])
    np.testing.assert_array_equal(frames, whole.local)
    solver.reset()
    np.testing.assert_array_equal(solver(joints).local, whole.local)


def test_zero_length_bones_give_finite_rotations():
    rest = cmu_rest()
    pose = rest.positions()[None].repeat(3, axis=0)
    pose[:, J["left_hand"]] = pose[:, J["left_wrist"]]  # a hand on its wrist
    pose[1, J["right_elbow"]] = pose[1, J["right_shoulder"]]  # an elbow in its shoulder
    for given in (rest, None):
        rot = solve_rotations(pose, given)
        assert np.isfinite(rot.local).all() and np.isfinite(rot.joints()).all()


def test_quaternions_round_trip():
    rng = np.random.default_rng(1)
    m = random_rotations(rng, (200,), 180.0)
    q = matrix_to_quaternion(m)
    assert np.all(q[:, 0] >= 0) and np.allclose(np.linalg.norm(q, axis=-1), 1.0)
    np.testing.assert_allclose(quaternion_to_matrix(q), m, atol=1e-12)
    # 90 deg about z is (cos 45, 0, 0, sin 45).
    np.testing.assert_allclose(
        matrix_to_quaternion(axis_rotation("Z", 90.0)), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)]
    )


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "XZY", "YXZ", "YZX", "ZYX"])
def test_euler_angles_round_trip_in_every_order(order):
    rng = np.random.default_rng(2)
    m = random_rotations(rng, (300,), 180.0)
    angles = matrix_to_euler(m, order, unwrap=False)
    np.testing.assert_allclose(euler_to_matrix(angles, order), m, atol=1e-9)
    # Gimbal lock: the middle axis at +-90 deg.
    locked = np.array([[30.0, 90.0, 0.0], [-45.0, -90.0, 10.0]])
    m = euler_to_matrix(locked, order)
    np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(m, order, unwrap=False), order), m, atol=1e-6)


def test_euler_angles_follow_the_bvh_channel_order():
    # ZXY channels (z, x, y) compose as Rz @ Rx @ Ry.
    want = axis_rotation("Z", 30.0) @ axis_rotation("X", -20.0) @ axis_rotation("Y", 45.0)
    np.testing.assert_allclose(euler_to_matrix([30.0, -20.0, 45.0], "ZXY"), want)
    np.testing.assert_allclose(matrix_to_euler(want, "ZXY"), [30.0, -20.0, 45.0], atol=1e-9)


def test_unwrapped_euler_angles_do_not_jump():
    turn = axis_rotation("Y", np.linspace(0.0, 720.0, 145))  # two full turns, 5 deg a frame
    angles = matrix_to_euler(turn, "ZXY")
    assert np.abs(np.diff(angles, axis=0)).max() < 5.0 + 1e-6
    assert angles[-1, 2] == pytest.approx(720.0)


@needs_take
def test_observed_aim_turns_each_bone_along_the_data():
    """aim='observed': every bone of the posed rest points where the data's bone points, stretched or not."""
    joints = read_npz(TAKE_10).lead.astype(np.float64)
    rot = solve_rotations(joints, aim="observed")
    world = rot.world
    for j, c in CHILD.items():
        if rot.rest.lengths[c] == 0:
            continue
        bone = joints[:, c] - joints[:, j]
        posed = world[:, j] @ rot.rest.offsets[c]
        cos = np.sum(bone * posed, axis=-1) / np.linalg.norm(bone, axis=-1) / np.linalg.norm(posed, axis=-1)
        np.testing.assert_allclose(cos, 1.0, atol=1e-9, err_msg=JOINT_NAMES[j])
    # On a rigid skeleton both aims agree.
    lead, _ = read_bvh(LEAD_EXCERPT)
    lead = lead.astype(np.float64)
    np.testing.assert_allclose(
        solve_rotations(lead, aim="observed").local, solve_rotations(lead).local, atol=1e-6
    )
    with pytest.raises(ValueError, match="aim"):
        solve_rotations(lead, aim="nearest")


def test_reflecting_x_turns_the_pose_into_a_left_handed_frame():
    """Reflected offsets posed by reflected rotations at the reflected root are the reflected joints."""
    rest = cmu_rest()
    rng = np.random.default_rng(3)
    local = random_rotations(rng, (20, 24), 60.0)
    root = rng.normal(size=(20, 3))
    joints = forward_kinematics(rest, local, root)
    mirrored_rest = RestSkeleton(reflect_x_points(rest.offsets))
    back = forward_kinematics(mirrored_rest, reflect_x_rotations(local), reflect_x_points(root))
    np.testing.assert_allclose(back, reflect_x_points(joints), atol=1e-12)
    q, qr = matrix_to_quaternion(local), matrix_to_quaternion(reflect_x_rotations(local))
    np.testing.assert_allclose(qr, q * [1.0, 1.0, -1.0, -1.0], atol=1e-12)
    assert reflect_x_points(rest.positions())[J["left_wrist"], 0] < 0  # the left hand on -x, as in Unity
