"""SMPL-24 from other layouts: joint maps, filled-in joints, MediaPipe's 33 landmarks, the webcam's root."""

from __future__ import annotations

import numpy as np
import pytest

from dany.engine.motion.landmarks import (
    MEDIAPIPE_AXES,
    MEDIAPIPE_MAP,
    MEDIAPIPE_NAMES,
    REQUIRED,
    RootTracker,
    camera_position,
    check_joint_map,
    complete_joints,
    focal_length,
    map_points,
    smpl_from_mediapipe,
    standing_mediapipe,
)
from dany.engine.motion.skeleton import BONES, JOINT_NAMES, heading

J = {n: k for k, n in enumerate(JOINT_NAMES)}


def test_a_standing_person_in_mediapipes_convention_comes_out_upright_facing_z_left_on_x():
    world, _ = standing_mediapipe(1.7)
    assert world[MEDIAPIPE_NAMES.index("nose"), 1] < 0  # MediaPipe: y down, the head above has y < 0
    joints = smpl_from_mediapipe(world)
    assert joints.shape == (24, 3)
    np.testing.assert_allclose(joints[J["pelvis"]], 0.0, atol=1e-9)  # hip-centred
    assert joints[J["head"], 1] > joints[J["neck"], 1] > joints[J["spine3"], 1] > joints[J["spine1"], 1] > 0
    for side, sign in (("left", 1.0), ("right", -1.0)):
        for part in ("hip", "shoulder", "elbow", "wrist", "hand", "knee", "ankle", "foot", "collar"):
            assert sign * joints[J[f"{side}_{part}"], 0] > 0, (side, part)
    assert abs(np.degrees(heading(joints[None]))[0]) < 1.0  # faces +z, towards the camera
    for side in ("left", "right"):
        assert joints[J[f"{side}_foot"], 2] > joints[J[f"{side}_ankle"], 2]  # toes forward
        assert joints[J[f"{side}_foot"], 1] < joints[J[f"{side}_ankle"], 1] < joints[J[f"{side}_knee"], 1]
    # plausible bones for a 1.7 m person: 5 cm to 60 cm, the arms and legs symmetric
    lengths = {JOINT_NAMES[c]: float(np.linalg.norm(joints[c] - joints[p])) for c, p in BONES}
    assert all(0.03 < v < 0.6 for v in lengths.values()), lengths
    for part in ("knee", "ankle", "elbow", "wrist", "hand", "foot"):
        assert lengths[f"left_{part}"] == pytest.approx(lengths[f"right_{part}"], rel=0.05)
    assert 0.3 < lengths["left_knee"] < 0.5 and 0.2 < lengths["left_elbow"] < 0.4


def test_mediapipe_axes_are_a_rotation_not_a_mirror():
    assert np.linalg.det(MEDIAPIPE_AXES) == pytest.approx(1.0)


def test_the_mediapipe_map_uses_landmark_names_only_and_maps_the_required_joints():
    assert check_joint_map(MEDIAPIPE_MAP, MEDIAPIPE_NAMES) == []


def test_check_joint_map_names_what_is_wrong():
    problems = check_joint_map(
        {"pelvis": "hips", "spine9": "x", "left_knee": {"a": 0.3, "b": 0.3}}, ["hips", "a"]
    )
    text = "\n".join(problems)
    assert "spine9: not an SMPL-24 joint name" in text
    assert "left_knee: weights sum to 0.6" in text
    assert "left_knee: 'b' is not one of the sender's names" in text
    assert "lacks head" in text


def test_map_points_averages_and_weighs():
    pts = {"a": np.array([0.0, 0.0, 0.0]), "b": np.array([1.0, 2.0, 3.0])}
    out = map_points(pts, {"pelvis": "b", "neck": ["a", "b"], "head": {"a": 0.25, "b": 0.75}})
    np.testing.assert_allclose(out["pelvis"], [1, 2, 3])
    np.testing.assert_allclose(out["neck"], [0.5, 1, 1.5])
    np.testing.assert_allclose(out["head"], [0.75, 1.5, 2.25])


def test_complete_joints_fills_in_along_the_body_and_names_what_it_cannot():
    world, _ = standing_mediapipe()
    full = smpl_from_mediapipe(world)
    known = {name: full[J[name]] for name in REQUIRED}
    filled = complete_joints(known)
    np.testing.assert_allclose(filled[J["pelvis"]], 0.5 * (full[J["left_hip"]] + full[J["right_hip"]]))
    spine = filled[[J["pelvis"], J["spine1"], J["spine2"], J["spine3"], J["neck"]], 1]
    assert np.all(np.diff(spine) > 0)
    assert filled[J["left_hand"], 0] > filled[J["left_wrist"], 0]
    with pytest.raises(ValueError, match="lacks left_knee"):
        complete_joints({k: v for k, v in known.items() if k != "left_knee"})


def test_complete_joints_works_on_many_frames_at_once():
    world, _ = standing_mediapipe()
    batch = np.stack([world, world + 0.01])
    out = smpl_from_mediapipe(batch)
    assert out.shape == (2, 24, 3)
    np.testing.assert_allclose(out[0], smpl_from_mediapipe(world))


def test_the_distance_comes_from_the_bodys_size_in_the_picture():
    world, image = standing_mediapipe()
    cam = camera_position(image, world, focal_length(640, 60.0), (320, 240))
    assert cam[2] == pytest.approx(3.0, abs=0.05)
    assert abs(cam[0]) < 0.01
    # twice as far: half as large in the picture
    far = [320, 240] + (image - [320, 240]) * 0.5
    assert camera_position(far, world, focal_length(640, 60.0), (320, 240))[2] == pytest.approx(6.0, abs=0.1)
    # nothing visible: no position
    assert camera_position(image, world, 500.0, (320, 240), np.zeros(33)) is None


def test_the_root_moves_on_the_floor_and_the_feet_stay_on_it():
    world, image = standing_mediapipe()
    joints = smpl_from_mediapipe(world)
    f = focal_length(640, 60.0)
    tracker = RootTracker()
    first = tracker.place(joints, camera_position(image, world, f, (320, 240)), 0.0)
    assert min(first[[7, 8, 10, 11], 1]) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(first[0, [0, 2]], 0.0, atol=1e-9)  # where they first stood
    # the performer steps 1 m to their left (the picture's right): the hips move right in the picture
    shifted = image + [f * 1.0 / 3.0, 0.0]
    for k in range(1, 60):
        placed = tracker.place(joints, camera_position(shifted, world, f, (320, 240)), k / 30.0)
    assert placed[0, 0] == pytest.approx(1.0, abs=0.05)  # dany's +x is the performer's left
    assert abs(placed[0, 2]) < 0.05
    assert min(placed[[7, 8, 10, 11], 1]) == pytest.approx(0.0, abs=0.01)
    # and back towards the camera: bigger in the picture, closer, so +z (they face the camera)
    closer = [320, 240] + (image - [320, 240]) * 1.5
    for k in range(60, 150):
        placed = tracker.place(joints, camera_position(closer, world, f, (320, 240)), k / 30.0)
    assert placed[0, 2] == pytest.approx(1.0, abs=0.05)
