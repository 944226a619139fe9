"""The other rigs in `dany live`: a VMC port and an OSC map on the receiver, the webcam's feed, and the
real process taking a VMC performer and sending the partner as one."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import Collector, free_port, udp
from pythonosc.osc_message import OscMessage

from dany.engine.errors import UserError
from dany.engine.motion.files import load_take
from dany.engine.motion.rotations import CHILD, rest_skeleton
from dany.engine.motion.skeleton import BONES, JOINT_NAMES
from dany.live.addresses import LEAD_ADDRESS
from dany.live.cli import main
from dany.live.e2e import follow_stderr
from dany.live.osc_in import LeadFrame, OscReceiver
from dany.live.osc_map import OscMapDecoder, load_osc_map
from dany.live.osc_out import encode_joints
from dany.live.vmc import VmcDecoder, VmcPose, encode_frame, open_vmc_input
from dany.live.webcam import WEBCAM_SOURCE, LocalFeed

ROOT = Path(__file__).resolve().parent.parent
CMU = ROOT / "data" / "cmu_salsa"


@pytest.fixture(scope="module")
def lead() -> np.ndarray:
    return load_take(CMU / "take_03.npz").lead.astype(np.float64)


@pytest.fixture(scope="module")
def vmc_lead(lead):
    """The lead as VMC bundles, one per frame at 30 fps (T = k / 30)."""
    names, pos, quat = VmcPose(rest_skeleton(lead))(lead)
    return [encode_frame(names, pos[k], quat[k], k / 30.0) for k in range(len(lead))]


def wait_frames(receiver: OscReceiver, n: int, timeout: float = 5.0) -> list[LeadFrame]:
    got: list[LeadFrame] = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        receiver.frames.wait(0.05)
        got += receiver.frames.drain()
    return got


def test_a_vmc_port_beside_the_osc_port_feeds_the_same_lead_queue(lead, vmc_lead):
    receiver = OscReceiver("127.0.0.1", 0)
    vmc = open_vmc_input("127.0.0.1", 0)
    port = vmc.sock.getsockname()[1]
    receiver.add_input(vmc)
    receiver.start()
    tx = udp()
    tx_port = tx.getsockname()[1]
    try:
        for d in vmc_lead[:20]:
            tx.sendto(d, ("127.0.0.1", port))
        tx.sendto(b"garbage!", ("127.0.0.1", port))  # counted, never a crash
        frames = wait_frames(receiver, 20)
        time.sleep(0.1)
    finally:
        tx.close()
        receiver.close()
    assert [f.frame for f in frames] == list(range(20))
    assert frames[0].source == ("127.0.0.1", tx_port)
    np.testing.assert_allclose(np.array([f.joints for f in frames]), lead[:20], atol=0.03)
    stats = receiver.stats.snapshot()
    assert stats["accepted"]["lead"] == 20 and stats["rejected"] == {"undecodable": 1}
    assert vmc.sock.fileno() == -1  # the receiver closed it


def test_the_vmc_lead_and_an_osc_lead_share_one_sender_lock(lead, vmc_lead):
    receiver = OscReceiver("127.0.0.1", 0)
    vmc = open_vmc_input("127.0.0.1", 0)
    receiver.add_input(vmc)
    receiver.start()
    tx = udp()
    try:
        for d in vmc_lead[:5]:
            tx.sendto(d, vmc.sock.getsockname())
        wait_frames(receiver, 5)
        # another sender on the OSC port while the VMC lead is fresh: counted, not used
        tx2 = udp()
        tx2.sendto(encode_joints(LEAD_ADDRESS, 0, 0.0, lead[0]), receiver.address)
        time.sleep(0.2)
        tx2.close()
    finally:
        tx.close()
        receiver.close()
    assert receiver.stats.snapshot()["dropped"].get("other_sender") == 1


def test_an_osc_map_parses_the_osc_port_and_leaves_controls_working():
    receiver = OscReceiver("127.0.0.1", 0)
    receiver.handler.parse = OscMapDecoder(load_osc_map(ROOT / "docs" / "osc-maps" / "ni-mate.toml"))
    receiver.start()
    tx = udp()
    joints = {
        "Head": (0.0, 1.55, 2.5),
        "Neck": (0.0, 1.4, 2.5),
        "Torso": (0.0, 1.15, 2.5),
        "Left_Shoulder": (-0.18, 1.35, 2.5),
        "Left_Elbow": (-0.2, 1.08, 2.5),
        "Left_Hand": (-0.21, 0.85, 2.5),
        "Right_Shoulder": (0.18, 1.35, 2.5),
        "Right_Elbow": (0.2, 1.08, 2.5),
        "Right_Hand": (0.21, 0.85, 2.5),
        "Left_Hip": (-0.1, 0.9, 2.5),
        "Left_Knee": (-0.1, 0.47, 2.48),
        "Left_Foot": (-0.1, 0.06, 2.5),
        "Right_Hip": (0.1, 0.9, 2.5),
        "Right_Knee": (0.1, 0.47, 2.48),
        "Right_Foot": (0.1, 0.06, 2.5),
    }
    from pythonosc.osc_message_builder import OscMessageBuilder

    def msg(address, *args):
        b = OscMessageBuilder(address)
        for a in args:
            b.add_arg(a)
        return b.build().dgram

    try:
        for _ in range(3):
            for name, p in joints.items():
                tx.sendto(msg(f"/{name}", *map(float, p)), receiver.address)
        tx.sendto(msg("/ctl/lambda", 0.25), receiver.address)
        frames = wait_frames(receiver, 3)
        time.sleep(0.1)
    finally:
        tx.close()
        receiver.close()
    assert len(frames) == 3
    assert frames[0].joints[16, 0] > 0 > frames[0].joints[17, 0]  # the left shoulder on +x
    assert [c.value for c in receiver.controls.drain()] == [0.25]


def test_the_webcam_feed_is_a_lead_not_subject_to_the_allow_list(lead):
    receiver = OscReceiver("127.0.0.1", 0, allow=frozenset({"10.9.9.9"}))
    feed = LocalFeed()
    receiver.add_input(feed.input())
    receiver.start()
    tx = udp()
    try:
        for k in range(5):
            feed.send(LeadFrame(k, k / 30.0, lead[k].astype(np.float32)))
        tx.sendto(encode_joints(LEAD_ADDRESS, 0, 0.0, lead[0]), receiver.address)  # not allowed
        frames = wait_frames(receiver, 5)
        time.sleep(0.1)
    finally:
        tx.close()
        feed.close()
        receiver.close()
    assert [f.frame for f in frames] == list(range(5)) and all(f.source == WEBCAM_SOURCE for f in frames)
    assert receiver.stats.snapshot()["dropped"] == {"not_allowed": 1}


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--vmc-in", "70000"], "--vmc-in"),
        (["--vmc-out", "nohost:"], "--vmc-out"),
        (["--webcam", "no-such-video.mp4"], "no such video file"),
        (["--osc-map", "no-such-map.toml"], "--osc-map no-such-map.toml: no such file"),
    ],
)
def test_bad_rig_options_are_one_line_errors_before_the_model_loads(argv, needle, capsys, tmp_path):
    assert main(["live", "--audio", "none", "--checkpoint", str(tmp_path / "none.pt"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


def test_a_vmc_port_already_taken_is_one_line():
    taken = udp()
    try:
        with pytest.raises(UserError, match="cannot listen for VMC on 127.0.0.1"):
            open_vmc_input("127.0.0.1", taken.getsockname()[1])
    finally:
        taken.close()


def test_rig_settings_come_from_the_config_file_too(tmp_path):
    from dany.live.commands import live

    cfg = tmp_path / "live.toml"
    cfg.write_text('vmc_in = "39600"\nvmc_out = "127.0.0.1:39601"\nwebcam = 0\nosc_map = "m.toml"\n')
    import argparse

    p = argparse.ArgumentParser()
    live.configure(p)
    args = live.resolve_settings(p.parse_args(["--config", str(cfg)]))
    assert (args.vmc_in, args.vmc_out, args.webcam, args.osc_map) == (
        "39600",
        "127.0.0.1:39601",
        "0",
        Path("m.toml"),
    )
    args = live.resolve_settings(p.parse_args(["--vmc-in", "--webcam"]))
    assert (args.vmc_in, args.webcam, args.vmc_out, args.osc_map) == ("127.0.0.1:39539", "0", None, None)


# ---- the real process -----------------------------------------------------------------------------
def test_dany_live_takes_a_vmc_performer_and_sends_the_partner_as_one(tiny_model_path, vmc_lead):
    osc, vmc_out = Collector(), Collector()
    vmc_in, osc_in = free_port(), free_port()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "dany",
        "live",
        "--osc-in",
        f"127.0.0.1:{osc_in}",
        "--osc-out",
        f"127.0.0.1:{osc.port}",
    ]
    cmd += ["--vmc-in", str(vmc_in), "--vmc-out", f"127.0.0.1:{vmc_out.port}", "--audio", "none", "--quiet"]
    cmd += ["--checkpoint", str(tiny_model_path), "--duration", "30"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    lines, ready = follow_stderr(proc)
    tx = udp()
    try:
        assert ready.wait(90), "".join(lines)
        start = time.monotonic()
        for k, d in enumerate(vmc_lead[:120]):  # 4 s of a VMC performer at 30 fps
            delay = start + k / 30.0 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            tx.sendto(d, ("127.0.0.1", vmc_in))
        time.sleep(1.5)
    finally:
        tx.close()
        proc.terminate()
        proc.wait(30)
        osc.close()
        vmc_out.close()
    text = "".join(lines)
    assert f"VMC in on 127.0.0.1:{vmc_in}" in text and f"VMC partner to 127.0.0.1:{vmc_out.port}" in text
    partner = [(t, OscMessage(d)) for t, d in osc.got if d.startswith(b"/partner/joints")]
    assert len(partner) > 60, text
    # every /partner/joints frame also went out as a VMC bundle, at the same moment
    assert abs(len(vmc_out.got) - len(partner)) <= 2
    decoder = VmcDecoder()
    decoded = [r for _, d in vmc_out.got for r in decoder(d, 0.0, ("127.0.0.1", 1))]
    assert all(isinstance(r, LeadFrame) for r in decoded)
    n = min(len(decoded), len(partner))
    sent = np.array([np.asarray(m.params[2:], dtype=np.float64).reshape(24, 3) for _, m in partner[:n]])
    got = np.array([f.joints for f in decoded[:n]], dtype=np.float64)
    # An avatar keeps its bones' lengths: it takes the partner's rotations and the hips' position.
    # The hips come back where they were, and every bone of a joint with one child points where the
    # partner's points, whatever the (tiny, untrained) model did to the lengths.
    np.testing.assert_allclose(got[:, 0], sent[:, 0], atol=1e-4)
    bones = [
        (c, p)
        for c, p in BONES
        if p in CHILD and np.median(np.linalg.norm(sent[:, c] - sent[:, p], axis=-1)) > 0.03
    ]
    for c, p in bones:
        a, b = got[:, c] - got[:, p], sent[:, c] - sent[:, p]
        cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.maximum(np.linalg.norm(b, axis=-1), 1e-9)
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        assert np.percentile(angle, 99) < 1.0, (JOINT_NAMES[c], np.percentile(angle, 99))
    # sent with its frame, not held for a later one: the two arrive within a frame period (the
    # receiving threads' clocks, on a loaded 2-core machine 14 ms apart at the median once)
    gaps = [abs(a - b) for (a, _), (b, _) in zip(vmc_out.got[:n], partner[:n], strict=True)]
    assert np.median(gaps) < 1 / 30
