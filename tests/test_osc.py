"""OSC in and out: parsing from raw bytes, a fuzz of malformed datagrams, the paced sender."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from dany.engine.runtime.unit import UnitResult
from dany.live.addresses import parse_address, parse_destinations
from dany.live.osc_in import (
    Beat,
    InputHandler,
    InputLimits,
    LeadFrame,
    OscReceiver,
    Rejected,
    osc_messages,
    parse_datagram,
    parse_joints,
    parse_status,
    read_header,
)
from dany.live.osc_out import PartnerSender, encode_joints

B = OscMessageBuilder


def lead_bytes(frame: int, t: float, joints: np.ndarray, time_type: str = B.ARG_TYPE_DOUBLE) -> bytes:
    b = B("/lead/joints")
    b.add_arg(frame, B.ARG_TYPE_INT)
    b.add_arg(t, time_type)
    for v in np.asarray(joints, dtype=np.float32).ravel().tolist():
        b.add_arg(v, B.ARG_TYPE_FLOAT)
    return b.build().dgram


def ctl_bytes(name: str, *args) -> bytes:
    b = B(f"/ctl/{name}")
    for a in args:
        b.add_arg(a)
    return b.build().dgram


def pose(k: float) -> np.ndarray:
    return (np.arange(72, dtype=np.float32).reshape(24, 3) * 0.01 + k * 0.001).astype(np.float32)


@pytest.mark.parametrize("time_type", [B.ARG_TYPE_FLOAT, B.ARG_TYPE_DOUBLE])
def test_lead_frame_parses_with_float_or_double_time(time_type):
    joints = pose(3)
    (event,) = parse_datagram(lead_bytes(7, 1.5, joints, time_type), arrival=2.0)
    assert isinstance(event, LeadFrame)
    assert event.frame == 7 and event.time == 1.5 and event.arrival == 2.0
    assert event.joints.shape == (24, 3) and event.joints.dtype == np.float32
    np.testing.assert_array_equal(event.joints, joints)


def test_decoder_agrees_with_python_osc():
    dgram = lead_bytes(12, 1234567.125, pose(9))
    msg = OscMessage(dgram)
    (event,) = parse_datagram(dgram)
    assert [event.frame, event.time] == msg.params[:2]
    np.testing.assert_array_equal(event.joints.ravel(), np.float32(msg.params[2:]))


def test_bundle_of_frames():
    from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder

    bb = OscBundleBuilder(IMMEDIATELY)
    for k in range(3):
        bb.add_content(OscMessage(lead_bytes(k, k / 60, pose(k))))
    events = parse_datagram(bb.build().dgram)
    assert [e.frame for e in events] == [0, 1, 2]


def bad_lead(kind: str) -> bytes:
    good = lead_bytes(1, 0.1, pose(1))
    if kind == "truncated":
        return good[:-4]
    if kind == "nan":
        j = pose(1)
        j[5, 1] = np.nan
        return lead_bytes(1, 0.1, j)
    if kind == "inf_time":
        return lead_bytes(1, float("inf"), pose(1))
    if kind == "huge":
        j = pose(1)
        j[0, 0] = 25.0
        return lead_bytes(1, 0.1, j)
    if kind == "arity":
        b = B("/lead/joints")
        b.add_arg(1)
        b.add_arg(0.1)
        for _ in range(71):
            b.add_arg(0.0)
        return b.build().dgram
    if kind == "types":
        b = B("/lead/joints")
        b.add_arg(1.0, B.ARG_TYPE_FLOAT)  # frame as a float
        b.add_arg(0.1, B.ARG_TYPE_DOUBLE)
        for _ in range(72):
            b.add_arg(0.0, B.ARG_TYPE_FLOAT)
        return b.build().dgram
    if kind == "string":
        b = B("/lead/joints")
        b.add_arg(1)
        b.add_arg("x")
        for _ in range(72):
            b.add_arg(0.0)
        return b.build().dgram
    raise AssertionError(kind)


@pytest.mark.parametrize(
    "kind,reason",
    [
        ("truncated", "undecodable"),
        ("nan", "non_finite"),
        ("inf_time", "non_finite"),
        ("huge", "out_of_range"),
        ("arity", "arity"),
        ("types", "types"),
        ("string", "types"),
    ],
)
def test_bad_lead_messages_are_rejected_with_a_reason(kind, reason):
    (result,) = parse_datagram(bad_lead(kind))
    assert isinstance(result, Rejected)
    assert result.reason == reason


def test_garbage_and_unknown_addresses():
    assert parse_datagram(b"\xff\xfe\x00\x01")[0].reason == "undecodable"
    assert parse_datagram(b"")[0].reason == "undecodable"
    assert parse_datagram(b"/lead\xff\x00\x00")[0].reason == "undecodable"
    assert parse_datagram(ctl_bytes("volume", 1.0))[0].reason == "unknown_address"


def test_controls_are_clamped_counted_and_coalesced_per_knob():
    handler = InputHandler()
    for dgram in [
        ctl_bytes("lambda", 1.7),
        ctl_bytes("alpha", 9.0),
        ctl_bytes("chi", -0.5),
        ctl_bytes("steps", 80),
        ctl_bytes("reset"),
        ctl_bytes("reset", 0.0),  # a button's release: ignored, not a second reset
        ctl_bytes("lambda", float("nan")),
        ctl_bytes("alpha", "high"),
    ]:
        handler.handle(dgram)
    got = [(c.name, c.value, c.clamped) for c in handler.controls.drain()]
    assert got == [
        ("reset", None, False),
        ("lambda", 1.0, True),
        ("alpha", 9.0, False),
        ("chi", 0.0, True),
        ("steps", 50, True),
    ]
    snap = handler.stats.snapshot()
    assert snap["clamped"] == {"lambda": 1, "chi": 1, "steps": 1}
    assert snap["rejected"] == {"non_finite": 1, "types": 1}
    # Between two engine passes only the latest value of a knob is kept: a fader's last position.
    for v in (0.125, 0.25, 0.375):  # exact in float32
        handler.handle(ctl_bytes("lambda", v))
    handler.handle(ctl_bytes("steps", 4))
    assert [(c.name, c.value) for c in handler.controls.drain()] == [("lambda", 0.375), ("steps", 4)]
    assert handler.controls.superseded == 2 and handler.stats.total_dropped == 2  # the two rejected


def beat_bytes(*args) -> bytes:
    b = B("/music/beat")
    for a in args:
        b.add_arg(a)
    return b.build().dgram


def test_beats_parse_strictly_and_reach_the_beat_box_in_arrival_order():
    assert parse_datagram(beat_bytes(), arrival=3.0) == [Beat(3.0)]
    assert parse_datagram(beat_bytes(4), arrival=3.5) == [Beat(3.5)]  # a beat counter, as programs send
    assert parse_datagram(beat_bytes(1.0), arrival=3.6) == [Beat(3.6)]  # a button pressed ...
    assert parse_datagram(beat_bytes(0.0), arrival=3.7) == []  # ... and released: one beat
    assert parse_datagram(beat_bytes("one"))[0].reason == "types"
    assert parse_datagram(beat_bytes(1, 2))[0].reason == "arity"
    assert parse_datagram(beat_bytes(float("inf")))[0].reason == "non_finite"
    now = [0.0]
    handler = InputHandler(clock=lambda: now[0])
    sent = (beat_bytes(), beat_bytes(2), beat_bytes("x"), beat_bytes())
    for t, dgram in zip((1.0, 1.5, 2.0, 2.5), sent, strict=True):
        now[0] = t
        handler.handle(dgram, ("10.0.0.5", 9000))
    assert handler.beats.drain() == [1.0, 1.5, 2.5] and handler.beats.last == 2.5
    assert handler.beats.drain() == []  # taken once
    snap = handler.stats.snapshot()
    assert snap["accepted"] == {"beat": 3} and snap["rejected"] == {"types": 1}
    assert handler.frames.drain() == [] and handler.controls.drain() == []


def test_forecast_is_switched_on_and_off_over_osc():
    handler = InputHandler()
    for dgram in [ctl_bytes("forecast", 0), ctl_bytes("forecast"), ctl_bytes("forecast", "on")]:
        handler.handle(dgram)
    assert [(c.name, c.value) for c in handler.controls.drain()] == [("forecast", False)]
    assert handler.stats.snapshot()["rejected"] == {"arity": 1, "types": 1}
    handler.handle(ctl_bytes("forecast", 1.0))
    handler.handle(ctl_bytes("lambda", 0.25))
    assert [(c.name, c.value) for c in handler.controls.drain()] == [("forecast", True), ("lambda", 0.25)]


def test_a_flood_of_beats_is_rate_limited_like_controls():
    handler = InputHandler(limits=InputLimits(control_rate=10.0, control_burst=10.0), clock=lambda: 5.0)
    for _ in range(50):
        handler.handle(beat_bytes(), ("10.0.0.6", 9000))
    assert len(handler.beats.drain()) == 10
    assert handler.stats.snapshot()["dropped"] == {"rate_limited": 40}


def _with_value(valid: bytes, index: int, value: float) -> bytes:
    """`valid` with the float argument `index` (0 = first joint coordinate) overwritten."""
    buf = bytearray(valid)
    struct.pack_into(">f", buf, len(valid) - 4 * (72 - index), value)
    return bytes(buf)


def _malformed(rng: np.random.Generator, valid: bytes) -> bytes:
    """One malformed datagram of a random kind, made from a valid lead message."""
    kind = rng.integers(8)
    if kind == 0:
        return rng.bytes(int(rng.integers(0, 400)))
    if kind == 1:
        return valid[: int(rng.integers(0, len(valid)))]
    if kind == 2:  # flip bytes in the address or type tags (a flipped float is just another float)
        buf = bytearray(valid)
        for i in rng.integers(0, valid.index(b",") + 76, size=int(rng.integers(1, 6))):
            buf[i] = int(rng.integers(256))
        return bytes(buf)
    if kind == 3:
        return _with_value(valid, int(rng.integers(72)), float(rng.choice([np.nan, np.inf, -np.inf])))
    if kind == 4:
        return _with_value(valid, int(rng.integers(72)), float(rng.choice([1e6, -50.0, 3e38])))
    if kind == 5:  # wrong arity
        n = int(rng.choice([0, 1, 2, 73, 75, 200]))
        return b"/lead/joints\x00\x00\x00\x00" + _tags("," + "f" * n) + b"\x00" * (4 * n)
    if kind == 6:  # wrong type tags, right length
        buf = bytearray(valid)
        tag_start = valid.index(b",")
        buf[tag_start + 1 + int(rng.integers(74))] = ord(rng.choice(list("sbTFNrmt")))
        return bytes(buf)
    return b"/lead/joints\x00\x00\x00\x00" + rng.bytes(int(rng.integers(0, 40)) * 4)


def _tags(text: str) -> bytes:
    raw = text.encode() + b"\x00"
    return raw + b"\x00" * (-len(raw) % 4)


def test_fuzz_malformed_datagrams_interleaved_with_a_valid_stream():
    rng = np.random.default_rng(0)
    handler = InputHandler(frame_capacity=100_000, limits=InputLimits.none())
    template = lead_bytes(3, 0.5, pose(3))
    valid_sent = []
    n_bad = 12_000
    for i in range(n_bad):
        if i % 10 == 0:
            frame = len(valid_sent)
            valid_sent.append(frame)
            handler.handle(lead_bytes(frame, frame / 60, pose(frame)))
        handler.handle(_malformed(rng, template))
    frames = handler.frames.drain()
    ok = [f for f in frames if f.time == f.frame / 60 and np.array_equal(f.joints, pose(f.frame))]
    assert [f.frame for f in ok] == valid_sent
    snap = handler.stats.snapshot()
    # Every datagram is counted once; a few random flips of padding bytes still make a
    # well-formed frame (of the template's pose), which is accepted and counted as such.
    assert snap["accepted"].get("lead", 0) + sum(snap["rejected"].values()) == n_bad + len(valid_sent)
    assert snap["accepted"]["lead"] == len(frames)
    ok_ids = {id(f) for f in ok}
    assert all(f.frame == 3 for f in frames if id(f) not in ok_ids)
    assert len(frames) - len(valid_sent) < n_bad * 0.02


def test_receiver_over_loopback():
    with OscReceiver("127.0.0.1", 0) as rx:
        host, port = rx.address
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for k in range(5):
            tx.sendto(lead_bytes(k, k / 30, pose(k)), (host, port))
        tx.sendto(b"garbage!", (host, port))
        tx.sendto(ctl_bytes("lambda", 0.25), (host, port))
        tx.close()
        got: list = []
        while len(got) < 5 and rx.frames.wait(2.0):
            got += rx.frames.drain()
        assert rx.controls.wait(2.0)
    assert [f.frame for f in got] == [0, 1, 2, 3, 4]
    assert all(f.source[0] == "127.0.0.1" for f in got)
    assert rx.controls.drain()[0].value == 0.25
    assert rx.stats.snapshot()["rejected"] == {"undecodable": 1}


def test_receiver_port_in_use_is_a_user_error():
    from dany.engine.errors import UserError

    with OscReceiver("127.0.0.1", 0) as rx, pytest.raises(UserError, match="cannot listen"):
        OscReceiver(*rx.address)


# ---- output ----


def test_parse_destinations():
    assert parse_destinations("127.0.0.1:9011,localhost:9012") == [("127.0.0.1", 9011), ("localhost", 9012)]
    assert parse_destinations("[::1]:9011") == [("::1", 9011)]
    assert parse_address("9011") == ("127.0.0.1", 9011)
    for bad in ["", "host:", ":9011", "host:99999", "host:abc", "[::1]9011"]:
        with pytest.raises(ValueError):
            parse_destinations(bad)


def test_encode_joints_round_trips_through_python_osc():
    j = pose(2)
    msg = OscMessage(encode_joints("/partner/joints", 40, 12.345678901, j))
    assert msg.address == "/partner/joints"
    assert msg.params[0] == 40 and msg.params[1] == 12.345678901  # double keeps the time exact
    np.testing.assert_array_equal(np.float32(msg.params[2:]).reshape(24, 3), j)


def _receiver_socket() -> socket.socket:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(3.0)
    return rx


def test_paced_sender_sends_one_datagram_per_frame_in_order():
    fps = 60.0
    rx1, rx2 = _receiver_socket(), _receiver_socket()
    dests = [rx1.getsockname(), rx2.getsockname()]
    with PartnerSender(dests, fps) as sender:
        for u in range(3):
            if u:
                time.sleep(8 / fps)  # units come at the lead's pace (a burst would mean stale ones)
            frames = np.arange(8 * u, 8 * u + 8)
            joints = np.stack([pose(f) for f in frames])
            unit = UnitResult(
                index=u,
                aligned=u % 2 == 0,
                compute_ms=12.5,
                lam=0.5,
                dropped_inputs=u,
                mode="normal",
                partner=joints,
                frames=frames,
                times=100.0 + frames / fps,
            )
            sender.push(unit)
        for rx in (rx1, rx2):
            joints_msgs, status_msgs = [], []
            while len(joints_msgs) < 24:
                msg = OscMessage(rx.recv(2048))  # one datagram = one message, never a bundle
                (joints_msgs if msg.address == "/partner/joints" else status_msgs).append(msg)
            assert [m.params[0] for m in joints_msgs] == list(range(24))
            assert [m.params[1] for m in joints_msgs] == [100.0 + f / fps for f in range(24)]
            assert all(len(m.params) == 74 for m in joints_msgs)
            assert [m.params[:2] + m.params[4:] for m in status_msgs] == [
                [0, 1, 0, "normal", 0.0, 0, 0.0, ""],  # tempo 0: no music; lagged, no forecast error
                [1, 0, 1, "normal", 0.0, 0, 0.0, ""],  # guidance "": units made by hand, not an engine
                [2, 1, 2, "normal", 0.0, 0, 0.0, ""],
            ]
    assert sender.sent_frames - sender.bridged_frames == 24 and sender.dropped_units == 0
    assert sender.late_frames == 0
    rx1.close()
    rx2.close()


def test_sender_schedule_follows_lead_time_and_drops_what_is_late():
    """With a fake clock: frames go out at their slot; overdue ones are dropped, not sent at once
    (tests/test_timing.py drives the whole session through stalls, gaps and clock skew)."""

    class Clock:
        now = 0.0

    clock = Clock()
    sent = []
    sender = PartnerSender(None, 30.0, clock=lambda: clock.now, send=sent.append)
    assert sender.due(10.0) is None  # no schedule before the first unit

    def unit(k: int, t0: float) -> UnitResult:
        frames = np.arange(8 * k, 8 * k + 8)
        partner = np.stack([pose(f) for f in frames])
        return UnitResult(
            k, False, 1.0, lam=0.5, partner=partner, frames=frames, times=t0 + np.arange(8) / 30
        )

    sender.push(unit(0, 10.0))  # ready at 0: frame 10.0 is due one margin later
    assert sender.due(10.0) == pytest.approx(sender.margin) and sender.due(10.5) == pytest.approx(
        0.5 + sender.margin
    )
    assert sender.poll(0.0) == pytest.approx(sender.margin) and sent == []
    sender.poll(sender.margin)
    assert len(sent) == 2  # the status, then frame 0
    clock.now = 0.2 + sender.margin  # the thread woke late: 6 slots passed, frames 1..5 were due
    sender.poll(clock.now)
    assert sender.late_frames == 5 and len(sent) == 3  # frame 6 is on time; 1..5 were dropped
    sender.close()


def test_a_queued_frame_can_be_revised_until_it_goes_out():
    """Forecasting: a unit made ahead is queued at once; each frame is swapped for the one placed
    against the lead frame of its instant, if that comes before the frame's slot."""

    class Clock:
        now = 0.0

    clock = Clock()
    sent = []
    sender = PartnerSender(None, 30.0, clock=lambda: clock.now, send=sent.append)
    partner = np.stack([pose(f) for f in range(8)])
    unit = UnitResult(4, False, 1.0, partner=partner, frames=np.arange(32, 40), times=10 + np.arange(8) / 30)
    sender.push(unit)
    revised = pose(100)[None]  # (P, 24, 3)
    assert sender.revise(4, 0, revised) and sender.revise(4, 1, revised)
    sender.poll(sender.margin)  # the status and frame 0 go out
    assert not sender.revise(4, 0, revised)  # frame 0 has gone: too late
    assert not sender.revise(9, 2, revised)  # no such unit queued
    clock.now = sender.margin + 1 / 30
    sender.poll(clock.now)
    joints = [m for d in sent for m in osc_messages(d) if read_header(m)[0] == "/partner/joints"]
    out = [parse_joints(m, *read_header(m)[1:]).joints for m in joints]
    assert len(out) == 2 and all(np.allclose(j, revised[0], atol=1e-6) for j in out)
    assert np.allclose(unit.partner[0], pose(0))  # the unit as made is left as it was
    assert (sender.revised_frames, sender.late_revisions) == (2, 2)
    sender.close()


def test_unit_shape_is_checked():
    with pytest.raises(ValueError, match="unit 3"):
        UnitResult(3, False, 0.0, frames=np.arange(8), times=np.zeros(7), partner=np.zeros((8, 24, 3)))


def test_status_message_layout():
    from dany.live.osc_out import encode_status

    unit = UnitResult(
        5,
        True,
        33.0,
        "fewer_steps",
        lam=0.25,
        dropped_inputs=2,
        tempo_bpm=118.5,
        forecast=True,
        forecast_error_mm=42.5,
        guidance="one-pass",
    )
    msg = OscMessage(encode_status(unit))
    assert msg.address == "/engine/status"
    assert msg.params == [5, 1, 33.0, 0.25, 2, "fewer_steps", 118.5, 1, 42.5, "one-pass"]
    # the type tags are the contract's, and the strict parser reads the unit back
    assert msg.dgram[16:28] == b",iiffisfifs\x00"
    header = read_header(msg.dgram)
    status = parse_status(msg.dgram, header[1], header[2])
    assert (
        status.index,
        status.aligned,
        status.compute_ms,
        status.lam,
        status.dropped_inputs,
        status.mode,
        status.tempo_bpm,
        status.forecast,
        status.forecast_error_mm,
        status.guidance,
    ) == (
        5,
        True,
        33.0,
        0.25,
        2,
        "fewer_steps",
        118.5,
        True,
        42.5,
        "one-pass",
    )


@pytest.mark.parametrize(
    ("args", "reason"),
    [
        ((5, 1, 33.0), "arity"),
        ((5, 1.0, 33.0, 0.25, 2, "full"), "types"),
        ((5, 1, float("nan"), 0.25, 2, "full"), "non_finite"),
    ],
)
def test_malformed_status_is_rejected(args, reason):
    b = B("/engine/status")
    for a in args:
        b.add_arg(a)
    dgram = b.build().dgram
    header = read_header(dgram)
    result = parse_status(dgram, header[1], header[2])
    assert isinstance(result, Rejected) and result.reason == reason
    truncated = dgram[:-4]  # the mode string cut off
    header = read_header(truncated)
    assert isinstance(parse_status(truncated, header[1], header[2]), Rejected)
