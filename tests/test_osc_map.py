"""Other OSC layouts through a map file: the two shipped maps with byte-level datagrams, bad maps in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import osc_bundle, osc_message

from dany.engine.errors import UserError
from dany.engine.motion.landmarks import standing_mediapipe
from dany.engine.motion.skeleton import JOINT_NAMES, heading
from dany.live.osc_in import Control, LeadFrame, Rejected
from dany.live.osc_map import OscMapDecoder, load_osc_map, parse_osc_map
from dany.live.osc_out import encode_joints

MAPS = Path(__file__).resolve().parent.parent / "docs" / "osc-maps"
J = {n: k for k, n in enumerate(JOINT_NAMES)}
SRC = ("127.0.0.1", 40000)


def assert_standing(joints: np.ndarray, height: float = 1.7) -> None:
    """Upright, facing +z, the left on +x, about as tall as the body sent."""
    assert joints[J["head"], 1] > joints[J["neck"], 1] > joints[J["pelvis"], 1] > joints[J["left_knee"], 1]
    assert joints[J["left_shoulder"], 0] > 0 > joints[J["right_shoulder"], 0]
    assert joints[J["left_hip"], 0] > 0 > joints[J["right_hip"], 0]
    assert abs(np.degrees(heading(joints[None]))[0]) < 5.0
    tall = joints[J["head"], 1] - min(joints[J["left_foot"], 1], joints[J["left_ankle"], 1])
    assert 0.75 * height < tall + 0.1 < 1.1 * height


def test_mediapipe_33_map_reads_one_message_per_frame():
    decoder = OscMapDecoder(load_osc_map(MAPS / "mediapipe-33.toml"))
    world, _ = standing_mediapipe()
    frames = []
    for k in range(3):
        coords = [float(v) for v in (world + [0.0, 0.0, 0.01 * k]).ravel()]
        out = decoder(osc_message("/mediapipe/pose", 100 + k, 0.5 + k / 30, *coords), 1.0, SRC)
        assert len(out) == 1 and isinstance(out[0], LeadFrame), out
        frames.append(out[0])
    assert [f.frame for f in frames] == [100, 101, 102]
    np.testing.assert_allclose([f.time for f in frames], [0.5, 0.5 + 1 / 30, 0.5 + 2 / 30], rtol=1e-6)
    assert frames[0].joints.dtype == np.float32 and frames[0].joints.shape == (24, 3)
    assert_standing(frames[0].joints)
    np.testing.assert_allclose(frames[0].joints[J["pelvis"]], 0.0, atol=1e-6)  # hip-centred, as sent
    # away from the camera in MediaPipe (+z) is backwards for a dancer facing the camera: -z in dany
    assert frames[2].joints[J["pelvis"], 2] == pytest.approx(-0.02, abs=1e-6)


def ni_mate_frame(points: dict[str, tuple[float, float, float]]) -> list[bytes]:
    return [osc_message(f"/{name}", *map(float, p)) for name, p in points.items()]


def kinect_standing(x0: float = 0.0) -> dict[str, tuple[float, float, float]]:
    """A person 2.5 m in front of a Kinect, facing it: Kinect camera space (x to the sensor's left,
    y up, z out of the sensor), metres. Their left is on the sensor's right: -x."""
    body = {
        "Head": (0.0, 0.65, 0.0),
        "Neck": (0.0, 0.5, 0.0),
        "Torso": (0.0, 0.25, 0.0),
        "Left_Shoulder": (-0.18, 0.45, 0.0),
        "Left_Elbow": (-0.2, 0.18, 0.0),
        "Left_Hand": (-0.21, -0.05, 0.0),
        "Right_Shoulder": (0.18, 0.45, 0.0),
        "Right_Elbow": (0.2, 0.18, 0.0),
        "Right_Hand": (0.21, -0.05, 0.0),
        "Left_Hip": (-0.1, 0.0, 0.0),
        "Left_Knee": (-0.1, -0.43, -0.02),
        "Left_Foot": (-0.1, -0.84, 0.0),
        "Right_Hip": (0.1, 0.0, 0.0),
        "Right_Knee": (0.1, -0.43, -0.02),
        "Right_Foot": (0.1, -0.84, 0.0),
    }
    return {k: (x + x0, y + 0.9, z + 2.5) for k, (x, y, z) in body.items()}


def test_ni_mate_map_gathers_one_message_per_joint_into_frames():
    decoder = OscMapDecoder(load_osc_map(MAPS / "ni-mate.toml"))
    out = []
    for k in range(4):
        for m in ni_mate_frame(kinect_standing(0.01 * k)):
            out += decoder(m, 10.0 + k / 30, SRC)
    assert all(isinstance(r, LeadFrame) for r in out), out
    assert len(out) == 4  # complete when every joint has come
    assert [f.frame for f in out] == [0, 1, 2, 3]
    np.testing.assert_allclose([f.time for f in out], 10.0 + np.arange(4) / 30, rtol=1e-9)
    assert_standing(out[0].joints)
    # the sensor's +x is the performer's right: dany's -x
    assert out[3].joints[J["pelvis"], 0] == pytest.approx(out[0].joints[J["pelvis"], 0] - 0.03, abs=1e-5)
    # the dancer faces the sensor: towards -z of the sensor, +z in dany; 2.5 m out is z = -2.5
    assert out[0].joints[J["pelvis"], 2] == pytest.approx(-2.5, abs=1e-5)


def test_ni_mate_frames_end_at_a_bundle_end_or_when_a_joint_comes_again():
    decoder = OscMapDecoder(load_osc_map(MAPS / "ni-mate.toml"))
    full = ni_mate_frame(kinect_standing())
    assert all(isinstance(r, LeadFrame) for r in decoder(osc_bundle(*full), 0.0, SRC))
    # a bundle with some joints: the others keep their last place, the frame ends with the bundle
    out = decoder(osc_bundle(*full[:5]), 0.1, SRC)
    assert len(out) == 1 and isinstance(out[0], LeadFrame)
    # loose joints, then the first comes again: the frame before it is complete
    loose = [r for m in full[:6] + full[:1] for r in decoder(m, 0.2, SRC)]
    assert len(loose) == 1 and isinstance(loose[0], LeadFrame)


def test_a_map_leaves_dany_s_own_addresses_working():
    decoder = OscMapDecoder(load_osc_map(MAPS / "ni-mate.toml"))
    joints = np.zeros((24, 3), np.float32)
    out = decoder(encode_joints("/lead/joints", 3, 0.1, joints), 0.0, SRC)
    assert isinstance(out[0], LeadFrame) and out[0].frame == 3
    out = decoder(osc_message("/ctl/lambda", 0.7), 0.0, SRC)
    assert isinstance(out[0], Control) and out[0].value == pytest.approx(0.7)
    assert decoder(osc_message("/elsewhere", 1.0), 0.0, SRC)[0].reason == "unknown_address"


@pytest.mark.parametrize(
    "dgram, reason",
    [
        (osc_message("/Left_Hand", 0.1, 0.2), "arity"),
        (osc_message("/Left_Hand", "a", 0.2, 0.3), "types"),
        (osc_message("/Left_Hand", float("inf"), 0.2, 0.3), "non_finite"),
        (osc_message("/Left_Hand", 40.0, 0.2, 0.3), "out_of_range"),
        (osc_message("/Left_Hand", 0.1, 0.2, 0.3)[:-3], "undecodable"),
        (b"\x00\x01garbage", "undecodable"),
    ],
)
def test_bad_messages_are_counted_under_one_reason(dgram, reason):
    decoder = OscMapDecoder(load_osc_map(MAPS / "ni-mate.toml"))
    out = decoder(dgram, 0.0, SRC)
    assert [r.reason for r in out if isinstance(r, Rejected)] == [reason]


def test_a_frame_message_with_the_wrong_count_is_arity():
    decoder = OscMapDecoder(load_osc_map(MAPS / "mediapipe-33.toml"))
    out = decoder(osc_message("/mediapipe/pose", 1, 0.0, *([0.1] * 98)), 0.0, SRC)
    assert out[0].reason == "arity" and "101" in out[0].detail


def test_units_and_axes_convert():
    points = ["a", "b"]
    base = {
        "address": "/p",
        "points": points,
        "units": "cm",
        "axes": ["-z", "y", "x"],
        "joints": {
            j: "a"
            for j in (
                "head",
                *[
                    f"{s}_{p}"
                    for s in ("left", "right")
                    for p in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")
                ],
            )
        },
    }
    base["joints"]["pelvis"] = "b"
    decoder = OscMapDecoder(parse_osc_map(base))
    out = decoder(osc_message("/p", 0.0, 0.0, 0.0, 100.0, 50.0, 20.0), 0.0, SRC)
    np.testing.assert_allclose(out[0].joints[J["pelvis"]], [-0.2, 0.5, 1.0], atol=1e-6)


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"colour": "red"}, "unknown key colour"),
        ({"layout": "stream"}, "layout = 'stream'"),
        ({"address": "pose"}, "address = 'pose' is not an OSC address"),
        ({"units": "inch"}, "units = 'inch'"),
        ({"axes": ["x", "x", "z"]}, "axes = ['x', 'x', 'z']"),
        ({"order": "xy"}, "order = 'xy'"),
        ({"skip": -1}, "skip = -1"),
        ({"time_arg": 5}, "time_arg = 5"),
        ({"points": []}, "points"),
        ({"joints": {"head": "nose"}}, "joints: lacks"),
        ({"joints": {"pelvis": "elbow"}}, "joints: pelvis: 'elbow' is not one of the sender's names"),
        ({"skip": "2"}, "skip = '2' is not a valid value"),
    ],
)
def test_a_bad_map_is_one_line_naming_the_key(change, needle):
    import tomllib

    data = tomllib.loads((MAPS / "mediapipe-33.toml").read_text())
    data.update(change)
    with pytest.raises(UserError) as err:
        parse_osc_map(data, "--osc-map m.toml")
    text = str(err.value)
    assert needle in text and "\n" not in text and text.startswith("--osc-map m.toml: ")


def test_a_missing_or_broken_map_file_is_one_line(tmp_path):
    with pytest.raises(UserError, match="no such file"):
        load_osc_map(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("layout = [\n")
    with pytest.raises(UserError, match="not a readable TOML file"):
        load_osc_map(bad)
    missing = tmp_path / "m.toml"
    missing.write_text('layout = "frame"\n')
    with pytest.raises(UserError, match="missing key address"):
        load_osc_map(missing)
