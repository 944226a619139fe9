"""VMC in and out: forward kinematics of what performers send, the partner as a VMC performer, round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import osc_bundle, osc_message

from dany.engine.motion.files import load_take
from dany.engine.motion.humanoid import POSE_BONES, humanoid_joints, xyzw_to_matrix
from dany.engine.motion.rotations import rest_skeleton
from dany.engine.motion.skeleton import JOINT_NAMES
from dany.live.osc_in import LeadFrame, Rejected
from dany.live.vmc import VmcDecoder, VmcPose, VmcSink, encode_frame, parse_vmc_message

CMU = Path(__file__).resolve().parent.parent / "data" / "cmu_salsa"
J = {n: k for k, n in enumerate(JOINT_NAMES)}
SRC = ("127.0.0.1", 50000)


@pytest.fixture(scope="module")
def partner() -> np.ndarray:
    return load_take(CMU / "take_03.npz").partner[:120].astype(np.float64)


@pytest.fixture(scope="module")
def bones(partner):
    """The partner as VMC bones (names, positions (T, B, 3), quaternions (T, B, 4)), rest from the take."""
    return VmcPose(rest_skeleton(partner))(partner)


def frame_messages(names, pos, quat, k: int, skip=()) -> list[bytes]:
    out = [osc_message("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)]
    for i, n in enumerate(names):
        if n not in skip:
            out.append(osc_message("/VMC/Ext/Bone/Pos", n, *map(float, pos[k, i]), *map(float, quat[k, i])))
    return out


def t_msg(t: float) -> bytes:
    return osc_message("/VMC/Ext/T", float(t))


def ok_msg() -> bytes:
    return osc_message("/VMC/Ext/OK", 1)


def frames_of(results) -> list[LeadFrame]:
    results = list(results)
    bad = [r for r in results if isinstance(r, Rejected)]
    assert not bad, bad
    return [r for r in results if isinstance(r, LeadFrame)]


def test_our_vmc_out_decoded_by_our_vmc_in_gives_the_partner_back_within_3_cm(partner):
    sent: list[bytes] = []
    sink = VmcSink([], send=sent.append)  # the live sink: the rest skeleton measured as frames come
    for k, pose in enumerate(partner):
        sink.send_frame(k, k / 30.0, pose)
    decoder = VmcDecoder()
    frames = frames_of(r for d in sent for r in decoder(d, 0.0, SRC))
    assert [f.frame for f in frames] == list(range(len(partner)))
    np.testing.assert_allclose([f.time for f in frames], np.arange(len(partner)) / 30.0, atol=1e-5)
    joints = np.array([f.joints for f in frames])
    err = np.linalg.norm(joints - partner, axis=-1)
    assert err.max() < 0.03, err.max(axis=0)
    assert np.median(err) < 0.005


def test_the_bundle_holds_root_19_body_bones_upperchest_toes_time_and_ok(bones):
    names, pos, quat = bones
    dgram = encode_frame(names, pos[0], quat[0], 1.5)
    decoded = [parse_vmc_message(m) for m in _messages(dgram)]
    addresses = [type(d).__name__ for d in decoded]
    assert addresses[0] == "_Root" and addresses[-2:] == ["_Marker", "_Marker"]
    sent = [d.name for d in decoded if type(d).__name__ == "_Bone"]
    body = {"Hips", "Spine", "Chest", "Neck", "Head"} | {
        f"{s}{b}"
        for s in ("Left", "Right")
        for b in ("Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot")
    }
    assert len(body) == 19 and body <= set(sent)
    assert set(sent) == set(POSE_BONES) and "UpperChest" in sent and "LeftToes" in sent
    assert decoded[-2].value == pytest.approx(1.5) and decoded[-1].value == 1


def _messages(dgram: bytes) -> list[bytes]:
    from dany.live.osc_in import osc_messages

    return osc_messages(dgram)


def test_a_t_pose_is_identity_rotations_facing_z_with_the_left_arm_on_minus_x_in_unity(partner):
    rest = rest_skeleton(partner)
    t_pose = rest.positions(np.array([0.0, 0.95, 0.0]))[None]
    names, pos, quat = VmcPose(rest)(t_pose)
    np.testing.assert_allclose(quat[0], np.tile([0.0, 0.0, 0.0, 1.0], (len(names), 1)), atol=1e-6)
    i = names.index("LeftUpperArm")
    assert pos[0, i, 0] < 0  # Unity is left-handed: the left side is -x
    hips = names.index("Hips")
    np.testing.assert_allclose(pos[0, hips], [0.0, 0.95, 0.0], atol=1e-9)


def test_unity_to_dany_negates_x_and_turns_quaternions(partner):
    """A Unity rotation of 90 degrees about +y (x, y, z, w) = (0, s, 0, s) turns +z to +x in Unity
    (left-handed), which is -x in dany: dany's quaternion (0, -s, 0, s) does the same."""
    s = np.sqrt(0.5)
    r = xyzw_to_matrix([0.0, s, 0.0, s])
    np.testing.assert_allclose(r @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    d = xyzw_to_matrix([0.0, -s, 0.0, s])
    np.testing.assert_allclose(d @ [0, 0, 1], [-1, 0, 0], atol=1e-12)


def _decode_all(datagrams) -> list[LeadFrame]:
    decoder = VmcDecoder()
    return frames_of(r for d in datagrams for r in decoder(d, 0.0, SRC))


@pytest.mark.parametrize(
    "style",
    [
        "bundle_markers_last",
        "bundle_markers_first",
        "bundle_no_markers",
        "loose_ok_then_t",
        "loose_t_first",
        "loose_t_last",
        "loose_no_markers",
        "split_bundles",
    ],
)
def test_frames_are_found_however_a_sender_cuts_them(style, bones, partner):
    names, pos, quat = bones
    n = 20
    datagrams: list[bytes] = []
    for k in range(n):
        body = frame_messages(names, pos, quat, k)
        t = t_msg(k / 60.0)
        if style == "bundle_markers_last":
            datagrams.append(osc_bundle(*body, ok_msg(), t))
        elif style == "bundle_markers_first":
            datagrams.append(osc_bundle(t, ok_msg(), *body))
        elif style == "bundle_no_markers":
            datagrams.append(osc_bundle(*body))
        elif style == "loose_ok_then_t":
            datagrams += [*body, ok_msg(), t]
        elif style == "loose_t_first":
            datagrams += [t, ok_msg(), *body]
        elif style == "loose_t_last":
            datagrams += [*body, t]
        elif style == "loose_no_markers":
            datagrams += body
        else:  # a frame over three bundles, its markers in the first (senders keeping under an MTU)
            datagrams += [osc_bundle(ok_msg(), t, *body[:8]), osc_bundle(*body[8:16]), osc_bundle(*body[16:])]
    frames = _decode_all(datagrams)
    # a frame ends at its end or at the next frame's start: the last one may still be open
    assert n - 1 <= len(frames) <= n + 1
    tail = frames[-(n - 4) :] if style != "split_bundles" else frames[-(n - 4) :]
    for f in tail:
        k = int(round(f.time * 60)) if style not in ("bundle_no_markers", "loose_no_markers") else f.frame
        np.testing.assert_allclose(f.joints, partner[k], atol=0.03)
    if style not in ("bundle_no_markers", "loose_no_markers"):
        times = [f.time for f in tail]
        assert np.all(np.diff(times) > 0)


def test_a_rig_without_upperchest_toes_or_shoulders_is_filled_in(bones, partner):
    names, pos, quat = bones
    skip = ("UpperChest", "LeftToes", "RightToes", "LeftShoulder", "RightShoulder")
    frames = _decode_all(
        osc_bundle(*frame_messages(names, pos, quat, k, skip), t_msg(k / 30)) for k in range(5)
    )
    # without UpperChest the neck and shoulders' local transforms are relative to the chest: a rig that
    # lacks the bone would send them so (here they are not, so only look at what does not depend on it)
    got = frames[-1].joints
    want = partner[4]
    for joint in ("pelvis", "left_knee", "right_ankle", "spine1", "spine2"):
        np.testing.assert_allclose(got[J[joint]], want[J[joint]], atol=0.01)
    for side in ("left", "right"):  # the toes: ahead of the ankle along the foot's rotation
        foot = got[J[f"{side}_foot"]] - got[J[f"{side}_ankle"]]
        real = want[J[f"{side}_foot"]] - want[J[f"{side}_ankle"]]
        cos = foot @ real / np.linalg.norm(foot) / np.linalg.norm(real)
        assert cos > 0.9
        assert 0.05 < np.linalg.norm(foot) < 0.2


def test_a_frame_without_the_bones_smpl_needs_is_counted_not_used(bones):
    names, pos, quat = bones
    decoder = VmcDecoder()
    frames = [osc_bundle(*frame_messages(names, pos, quat, k, ("LeftLowerLeg",)), t_msg(k)) for k in range(3)]
    results = [r for d in frames for r in decoder(d, 0.0, SRC)]
    assert len(results) == 3 and all(isinstance(r, Rejected) for r in results)
    assert results[0].reason == "arity" and "LeftLowerLeg" in results[0].detail


@pytest.mark.parametrize(
    "dgram, reason",
    [
        (b"not osc at all", "undecodable"),
        (osc_message("/VMC/Ext/Bone/Pos", "Hips", 0.0, 1.0, 0.0), "arity"),
        (osc_message("/VMC/Ext/Bone/Pos", 3, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0), "types"),
        (osc_message("/VMC/Ext/Bone/Pos", "Hips", float("nan"), 1.0, 0.0, 0.0, 0.0, 0.0, 1.0), "non_finite"),
        (osc_message("/VMC/Ext/Bone/Pos", "Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0), "out_of_range"),
        (osc_message("/VMC/Ext/Bone/Pos", "Hips", 500.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0), "out_of_range"),
        (
            osc_message("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0, 1.0, 1.0),
            "out_of_range",
        ),
        (osc_message("/VMC/Ext/T"), "arity"),
        (osc_message("/VMC/Ext/T", "now"), "types"),
        (osc_message("/lead/joints", 1), "unknown_address"),
        (osc_message("/VMC/Ext/Bone/Pos", "Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)[:-2], "undecodable"),
    ],
)
def test_malformed_vmc_is_counted_under_one_reason_and_never_raises(dgram, reason):
    results = VmcDecoder()(dgram, 0.0, SRC)
    assert [r.reason for r in results] == [reason]


def test_other_vmc_traffic_is_ignored_without_a_count():
    decoder = VmcDecoder()
    for m in (
        osc_message("/VMC/Ext/Blend/Val", "A", 0.5),
        osc_message("/VMC/Ext/Blend/Apply"),
        osc_message("/VMC/Ext/Hmd/Pos", "h", *[0.0] * 7),
    ):
        assert decoder(m, 0.0, SRC) == []


def test_random_bytes_never_raise():
    rng = np.random.default_rng(0)
    decoder = VmcDecoder()
    base = osc_bundle(osc_message("/VMC/Ext/Bone/Pos", "Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0), t_msg(0.1))
    for _ in range(300):
        d = bytearray(base)
        for i in rng.integers(0, len(d), 4):
            d[i] = rng.integers(0, 256)
        out = decoder(bytes(d), 0.0, SRC)
        assert all(isinstance(r, LeadFrame | Rejected) for r in out)


def test_each_sender_has_its_own_frame(bones, partner):
    names, pos, quat = bones
    decoder = VmcDecoder()
    a, b = ("10.0.0.1", 1), ("10.0.0.2", 2)
    out = []
    for k in range(3):
        body = frame_messages(names, pos, quat, k)
        other = frame_messages(names, pos, quat, k + 50)
        for m1, m2 in zip(body, other, strict=True):  # interleaved loose messages
            out += decoder(m1, 0.0, a) + decoder(m2, 0.0, b)
        out += decoder(t_msg(k), 0.0, a) + decoder(t_msg(k), 0.0, b)
    frames = frames_of(out)
    by_source = {s: [f for f in frames if f.source == s] for s in (a, b)}
    assert len(by_source[a]) == len(by_source[b]) == 3
    np.testing.assert_allclose(by_source[b][2].joints, partner[52], atol=0.03)


def test_root_position_rotation_and_scale_move_the_whole_body(bones, partner):
    names, pos, quat = bones
    body = frame_messages(names, pos, quat, 0)[1:]
    s = np.sqrt(0.5)
    root = osc_message(
        "/VMC/Ext/Root/Pos", "root", 1.0, 0.0, 2.0, 0.0, s, 0.0, s, 2.0, 2.0, 2.0, 0.0, 0.0, 0.0
    )
    frame = _decode_all([osc_bundle(root, *body, t_msg(0))])[0]
    plain = humanoid_joints({n: (pos[0, i], xyzw_to_matrix(quat[0, i])) for i, n in enumerate(names)})
    # Unity: the root at (1, 0, 2) turned 90 degrees about y and scaled 2; in dany x is negated
    pelvis_unity = np.array([-plain[0, 0], plain[0, 1], plain[0, 2]])
    r = xyzw_to_matrix([0.0, s, 0.0, s])
    expect = np.array([1.0, 0.0, 2.0]) + r @ (2.0 * pelvis_unity)
    np.testing.assert_allclose(frame.joints[0], expect * [-1, 1, 1], atol=1e-5)


def test_the_partner_sender_sends_vmc_with_every_partner_frame_on_the_same_schedule(partner):
    from dany.engine.runtime.unit import UnitResult
    from dany.live.osc_in import parse_joints, read_header
    from dany.live.osc_out import PartnerSender

    class Clock:
        now = 0.0

    clock = Clock()
    osc: list[tuple[float, bytes]] = []
    vmc: list[tuple[float, bytes]] = []
    sink = VmcSink([], send=lambda d: vmc.append((clock.now, d)))
    sender = PartnerSender(
        None, 30.0, clock=lambda: clock.now, send=lambda d: osc.append((clock.now, d)), frame_sinks=[sink]
    )
    for k in range(len(partner) // 8):
        frames = np.arange(8 * k, 8 * k + 8)
        clock.now = (8 * k + 8) / 30.0
        sender.push(
            UnitResult(k, False, 1.0, lam=0.5, partner=partner[frames], frames=frames, times=frames / 30.0)
        )
        end = (8 * k + 16) / 30.0
        while clock.now < end:
            nxt = sender.poll(clock.now)
            if nxt is None or nxt >= end:
                break
            clock.now = nxt
    partner_frames = []
    for t, d in osc:
        address, tags, offset = read_header(d)
        if address == "/partner/joints":
            partner_frames.append((t, parse_joints(d, tags, offset)))
    sender.close()
    assert len(vmc) == len(partner_frames) > 100
    assert [t for t, _ in vmc] == [t for t, _ in partner_frames]  # sent at the same instants
    decoder = VmcDecoder()
    decoded = [r for _, d in vmc for r in decoder(d, 0.0, SRC)]
    sent_joints = np.array([f.joints for _, f in partner_frames])
    err = np.linalg.norm(np.array([f.joints for f in decoded]) - sent_joints, axis=-1)
    assert err.max() < 0.03
