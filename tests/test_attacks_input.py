"""Attacks on `dany live`'s input side, reproduced at the byte level and on loopback.

Each test replays one attack from the issue "On stage it never breaks" against the
receiver (InputHandler / OscReceiver) and the lead stream, with a fake clock where timing
matters, and checks that the lead keeps its stream: a hijack by another address or by
implausible frames, jitter and reordering, floods of datagrams and of controls, large
bundles, resets at 1 kHz, clamped controls, bad settings.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from dany.live.addresses import LEAD_ADDRESS
from dany.live.e2e import follow_stderr
from dany.live.lead_stream import LeadStream, ModelFrame, Notice
from dany.live.osc_in import (
    Control,
    InputHandler,
    InputLimits,
    LeadFrame,
    OscReceiver,
    resolve_allow,
)
from dany.live.osc_out import encode_joints

MODEL_FPS = 30.0
F = 8
A = ("10.0.0.2", 6000)  # the performer's rig
B = ("10.0.0.66", 7000)  # someone else on the network
VELOCITY = np.linspace(-0.6, 0.6, 72).reshape(24, 3)  # m/s per coordinate: a brisk, known motion


def truth(t: float) -> np.ndarray:
    """The lead's true pose at time t."""
    return (np.tile([0.0, 1.0, 0.0], (24, 1)) + VELOCITY * np.sin(t)).astype(np.float32)


def lead_dgram(frame: int, t: float, joints: np.ndarray) -> bytes:
    return encode_joints(LEAD_ADDRESS, frame, t, joints)


def ctl_dgram(name: str, *args) -> bytes:
    b = OscMessageBuilder(f"/ctl/{name}")
    for a in args:
        b.add_arg(a)
    return b.build().dgram


class Clock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Pipeline:
    """Datagrams -> InputHandler (fake clock) -> LeadStream, as the engine thread drains them."""

    def __init__(self, **handler_kw) -> None:
        self.clock = Clock()
        self.handler = InputHandler(clock=self.clock, **handler_kw)
        self.stream = LeadStream(MODEL_FPS, F)
        self.frames: list[ModelFrame] = []
        self.notices: list[Notice] = []

    def send(self, dgram: bytes, source, at: float | None = None) -> None:
        if at is not None:
            self.clock.now = at
        self.handler.handle(dgram, source)

    def tick(self) -> None:
        for frame in self.handler.frames.drain():
            self._out(self.stream.push(frame))
        self._out(self.stream.poll(self.clock.now))

    def _out(self, items) -> None:
        for item in items:
            (self.frames if isinstance(item, ModelFrame) else self.notices).append(item)

    def kinds(self) -> list[str]:
        return [n.kind for n in self.notices]

    def wrong_frames(self, t0: float, tol: float = 1e-3) -> list[ModelFrame]:
        """Model frames whose pose is not the lead's true pose at their instant (t0: the lead's origin)."""
        return [f for f in self.frames if not np.allclose(f.joints, truth(f.time - t0), atol=tol)]


# ---- the lead belongs to one sender ----------------------------------------------------------


def test_hijack_from_another_address_never_reaches_the_model():
    """The issue's hijacks, sent from another address while the lead streams at 60 Hz."""
    rng = np.random.default_rng(0)
    p = Pipeline()
    t0, n, injected = 100.0, 180, 0
    for i in range(n):
        t = t0 + i / 60
        p.send(lead_dgram(i, t - t0, truth(t - t0)), A, at=t)
        attacks = [
            lead_dgram(2**31 - 1, t - t0, truth(t - t0)),  # forced a "sender restart"
            lead_dgram(i + 10**6, t - t0 + 0.01, np.full((24, 3), 5.0, np.float32)),  # a pose 8 m away
        ]
        for _ in range(8):  # fuzz: any counter, any clock, any pose
            frame = int(rng.choice([i + rng.integers(-50, 50), rng.integers(0, 2**31)]))
            pose = truth(t - t0) + rng.normal(0, rng.choice([0.01, 3.0]), (24, 3)).astype(np.float32)
            attacks.append(lead_dgram(max(frame, 0), t - t0 + rng.normal(0, 1), np.clip(pose, -19, 19)))
        for dgram in attacks:
            p.send(dgram, B)
            injected += 1
        p.tick()
    snap = p.handler.stats.snapshot()
    assert snap["dropped"] == {"other_sender": injected}
    assert p.stream.dropped == 0 and p.stream.stats["accepted"] == n
    assert p.kinds() == []  # no restart, no second sender: the lead never noticed
    assert p.wrong_frames(0.0) == []  # 0 % of the model's frames from injected poses
    assert len(p.frames) == 90


def test_implausible_frames_from_the_lead_address_are_rejected_and_counted():
    """The same packets as if spoofed from the lead's own address: plausibility, not the lock, stops them."""
    p = Pipeline()
    t0 = 100.0
    sent = 0
    for i in range(240):
        t = t0 + i / 60
        p.send(lead_dgram(i, t - t0, truth(t - t0)), A, at=t)
        if i == 60:
            p.send(lead_dgram(2**31 - 1, t - t0 + 0.005, truth(t - t0)), A)  # one packet, counter at 2^31-1
        if i == 90:
            p.send(lead_dgram(i + 10**6, t - t0 + 0.005, truth(t - t0)), A)  # counter 10^6 ahead
        if i == 120:
            p.send(lead_dgram(i + 1, t - t0 + 0.005, np.full((24, 3), 5.0, np.float32)), A)  # 8 m away
        if i == 150:
            p.send(lead_dgram(i + 1, t - t0 + 0.45, truth(t - t0)), A)  # clock 0.45 s ahead of its arrival
        sent += 1
        p.tick()
    stats = p.stream.stats
    assert (stats["frame_jump"], stats["pose_jump"], stats["time_jump"]) == (2, 1, 1)
    assert p.kinds() == [] and stats["sender_changes"] == 0
    assert p.wrong_frames(0.0) == []
    assert stats["accepted"] == sent


def test_spoofed_fuzz_from_the_lead_address_does_not_reach_the_model():
    """Random frames from the lead's own address (a spoofer), 3 per lead frame, for 4 s: counters
    anywhere ahead, clocks up to a second off, poses metres off. (A spoofer sending frames as
    plausible as the lead's own cannot be told from the lead: OSC has no authentication.)"""
    rng = np.random.default_rng(1)
    p = Pipeline()
    t0, n = 100.0, 240
    for i in range(n):
        t = t0 + i / 60
        p.send(lead_dgram(i, t - t0, truth(t - t0)), A, at=t)
        for k in range(3):
            frame = int(max(0, i + rng.integers(-30, 3000)))
            stamp = t - t0 + rng.choice([-1, 1]) * rng.uniform(0.2, 1.0)
            pose = np.clip(truth(t - t0) + rng.normal(0, 2.0, (24, 3)), -19, 19).astype(np.float32)
            if k == 2:  # a plausible clock and counter, only the pose is metres off
                frame, stamp = i + 1, t - t0 + 0.005
            p.send(lead_dgram(frame, stamp, pose), A, at=t + (k + 1) / 240)
        p.tick()
    share = len(p.wrong_frames(0.0)) / len(p.frames)
    lost = 1 - p.stream.stats["accepted"] / n
    print(f"spoofed fuzz: {share:.1%} of model frames off the true pose, {lost:.1%} of the lead lost")
    assert share == 0.0, f"{share:.1%} of the model's frames came from injected poses"
    assert lost == 0.0 and p.kinds() == []


def test_a_new_sender_takes_over_after_a_second_of_silence_or_a_reset():
    p = Pipeline()
    for i in range(30):
        p.send(lead_dgram(i, i / 60, truth(i / 60)), A, at=100 + i / 60)
    p.send(lead_dgram(0, 0.0, truth(0.0)), B, at=100.6)  # A silent for 0.12 s: B is ignored
    p.tick()
    assert p.handler.stats.snapshot()["dropped"] == {"other_sender": 1}
    # A silent for more than a second: B's frames are the lead from now on
    for i in range(30):
        p.send(lead_dgram(i, i / 60, truth(i / 60)), B, at=101.6 + i / 60)
    p.tick()
    assert p.handler.lock.owner == B and p.handler.lock.changes == 1
    assert "sender_switch" in p.kinds()
    # a /ctl/reset (from anyone) lets another sender take over after 0.25 s of silence, not 1 s
    p.send(ctl_dgram("reset"), ("10.0.0.3", 9000), at=102.5)
    for i in range(30):
        p.send(lead_dgram(100 + i, 500 + i / 60, truth(i / 60)), A, at=102.51 + i / 60)
    p.tick()
    assert p.handler.lock.owner == A and p.handler.lock.changes == 2
    assert p.kinds().count("sender_switch") == 2
    # the partner's time and index never went backwards, across both changes of sender
    times = np.array([f.time for f in p.frames])
    assert (np.diff(times) > 0).all()
    assert [f.index for f in p.frames] == list(range(len(p.frames)))


def test_a_reset_does_not_hand_a_streaming_lead_to_someone_else():
    """The hijack by reset: /ctl/reset then frames, from another address, while the lead streams."""
    p = Pipeline()
    for i in range(180):
        p.send(lead_dgram(i, i / 60, truth(i / 60)), A, at=100 + i / 60)
        p.send(ctl_dgram("reset"), B)
        for k in range(5):
            p.send(lead_dgram(10**6 + k, 0.0, np.full((24, 3), 5.0, np.float32)), B)
        p.tick()
    assert p.handler.lock.owner == A and p.handler.lock.changes == 0
    assert p.kinds() == [] and p.wrong_frames(0.0) == [] and p.stream.stats["accepted"] == 180
    dropped = p.handler.stats.snapshot()["dropped"]
    assert dropped["other_sender"] == 900 and dropped["reset_limited"] >= 170


def test_a_sender_with_a_new_port_for_every_message_is_followed():
    """Some OSC libraries send each message from a new socket: one sender, many ports."""
    p = Pipeline()
    for i in range(120):
        p.send(lead_dgram(i, i / 60, truth(i / 60)), ("10.0.0.2", 40000 + i), at=100 + i / 60)
        if i == 60:  # meanwhile someone else, on another host, is still ignored
            p.send(lead_dgram(0, 0.0, truth(0.0)), B)
        p.tick()
    assert p.handler.lock.changes == 0 and p.handler.lock.hops == 119
    assert p.handler.stats.snapshot()["dropped"] == {"other_sender": 1}
    assert p.kinds() == [] and p.stream.stats["accepted"] == 120 and p.wrong_frames(0.0) == []


def test_the_partner_time_never_goes_back_across_restarts_and_clock_resets():
    p = Pipeline()
    at = 100.0
    for _ in range(3):  # the rig restarts three times from frame 0, time 0, on the same address
        for i in range(45):
            p.send(lead_dgram(i, i / 60, truth(i / 60)), A, at=at + i / 60)
            p.tick()
        at += 45 / 60 + 0.05  # restarted at once: no pause long enough to be a stop
    assert p.kinds() == ["sender_restart", "time_shift"] * 2
    times = np.array([f.time for f in p.frames])
    assert (np.diff(times) > 0).all() and np.diff(times).min() == pytest.approx(1 / MODEL_FPS)
    assert [f.index for f in p.frames] == list(range(len(p.frames)))


def test_allow_list():
    allowed = resolve_allow("127.0.0.1,localhost")
    assert "127.0.0.1" in allowed
    with pytest.raises(ValueError, match="cannot resolve"):
        resolve_allow("no-such-host.invalid")
    p = Pipeline(allow=frozenset({"10.0.0.2"}))
    p.send(lead_dgram(0, 0.0, truth(0.0)), B, at=100.0)
    p.send(ctl_dgram("lambda", 0.0), B)
    p.send(lead_dgram(0, 0.0, truth(0.0)), A)
    p.send(lead_dgram(1, 1 / 60, truth(1 / 60)), ("::ffff:10.0.0.2", 6000, 0, 0))  # IPv4 seen through IPv6
    assert p.handler.stats.snapshot()["dropped"] == {"not_allowed": 2}
    assert len(p.handler.frames) == 2 and len(p.handler.controls) == 0


# ---- jitter and reordering -------------------------------------------------------------------


@pytest.mark.parametrize("rate", [60.0, 120.0])
def test_jitter_up_to_50_ms_loses_almost_nothing_and_raises_no_second_sender(rate):
    """One sender through a proxy adding 0-50 ms of delay to each datagram, for 10 s."""
    rng = np.random.default_rng(int(rate))
    n = int(10 * rate)
    sent = 100.0 + np.arange(n) / rate
    arrival = sent + rng.uniform(0.0, 0.05, n)
    order = np.argsort(arrival, kind="stable")
    reordered = int((np.diff(order) < 0).sum())
    p = Pipeline()
    next_tick = arrival[order[0]]
    for k in order:
        while next_tick < arrival[k]:  # the engine thread wakes every 5-20 ms
            p.clock.now = next_tick
            p.tick()
            next_tick += rng.uniform(0.005, 0.02)
        p.send(lead_dgram(int(k), float(sent[k] - 100), truth(sent[k] - 100)), A, at=arrival[k])
    p.clock.now = arrival.max() + 0.1
    p.tick()
    lost = p.stream.dropped / n
    assert reordered > n * 0.2  # the proxy really did reorder
    assert lost < 0.02, f"{lost:.1%} of the frames lost"
    assert "second_sender" not in p.kinds() and "sender_restart" not in p.kinds()
    assert p.wrong_frames(0.0, tol=2e-3) == []
    assert len(p.frames) >= int(9.9 * MODEL_FPS)


def test_without_the_reorder_window_the_same_jitter_loses_frames():
    """The baseline the window fixes (reorder_s=0: frames taken as they arrive)."""
    rng = np.random.default_rng(60)
    n = 600
    sent = np.arange(n) / 60
    arrival = sent + rng.uniform(0.0, 0.05, n)
    stream = LeadStream(MODEL_FPS, F, reorder_s=0.0, reorder_frames=0)
    for k in np.argsort(arrival, kind="stable"):
        stream.push(LeadFrame(int(k), float(sent[k]), truth(sent[k]), float(arrival[k])))
    assert stream.dropped / n > 0.1


# ---- floods ----------------------------------------------------------------------------------


def test_reset_at_1_khz_is_applied_once_a_second():
    p = Pipeline()
    for i in range(2000):  # 2 s of /ctl/reset at 1 kHz
        p.send(ctl_dgram("reset"), B, at=100.0 + i / 1000)
        if i % 250 == 0:
            assert len(p.handler.controls.drain()) <= 1
    snap = p.handler.stats.snapshot()
    assert snap["accepted"]["control"] == 2  # at 100.0 and 101.0
    # the source's control budget (100/s, 200 at once) counts the rest first, then the interval
    assert snap["dropped"]["reset_limited"] + snap["dropped"]["rate_limited"] == 1998
    assert snap["dropped"]["reset_limited"] >= 190


def test_control_flood_is_coalesced_and_the_engine_applies_one_change_per_knob_per_unit(caplog):
    """27k /ctl/lambda a second (out of range, so clamped) while the lead streams."""

    class Engine:
        forecast = False  # the lagged engine's interface
        opening = settled = None

        def __init__(self) -> None:
            from dany.engine.model.danymodel import ModelConfig
            from dany.engine.runtime.controls import Controls

            self.cfg = ModelConfig()
            self.controls = Controls()
            self._pending = None
            self.applied: list[dict] = []
            self.steps = 0

        def set_controls(self, **changes):
            from dataclasses import replace

            if changes:
                self.applied.append(changes)
            self._pending = replace(self._pending or self.controls, **changes)
            return self._pending

        def reset(self) -> None:
            pass

        def step(self, lead, music, beats_ahead=None):
            from dany.engine.runtime.unit import UnitResult

            if self._pending is not None:
                self.controls, self._pending = self._pending, None
            self.steps += 1
            return UnitResult(self.steps - 1, True, 1.0, lam=self.controls.lam, partner=np.asarray(lead))

    class Notes:
        def __init__(self) -> None:
            self.notes: list[str] = []

        def note(self, text: str) -> None:
            self.notes.append(text)

        def add(self, unit) -> None:
            pass

        def set_stats(self, stats) -> None:
            pass

    from dany.live.session import LiveSession

    clock = Clock()
    handler = InputHandler(clock=clock)
    engine, notes = Engine(), Notes()
    session = LiveSession(engine, handler, recorder=notes, warmup=False, clock=clock)
    rng = np.random.default_rng(3)
    caplog.set_level(logging.WARNING, logger="dany.live")
    flood = 0
    for i in range(120):  # 2 s of lead at 60 Hz, 450 control messages between two lead frames
        clock.now = 100.0 + i / 60
        handler.handle(lead_dgram(i, i / 60, truth(i / 60)), A)
        for _ in range(450):
            handler.handle(ctl_dgram("lambda", float(rng.choice([1.5, -0.5, 0.25]))), B)
            flood += 1
        session.tick()
    units = session.stats.units
    assert units == 7  # 2 s of lead: 7 complete units, none lost to the flood
    changes = [c for c in engine.applied if "lam" in c]
    assert len(changes) <= units  # at most one change of lambda per unit
    recorded = [n for n in notes.notes if n.startswith("control")]
    assert len(recorded) == len(changes)  # the recording holds changes only, not 54,000 messages
    snap = handler.stats.snapshot()
    assert snap["dropped"]["rate_limited"] > flood * 0.9  # beyond 100/s per source, counted
    assert sum(snap["clamped"].values()) > 0
    clamp_lines = [r for r in caplog.records if "clamped to" in r.getMessage()]
    assert 1 <= len(clamp_lines) <= 2  # reported on stderr, but once per 5 s, not per message
    assert session.dropped_inputs() == handler.stats.total_dropped
    from dany.live.commands.live import _input_detail

    detail = _input_detail(session)  # what the end-of-session line adds to "N dropped inputs"
    assert "rate_limited" in detail and "controls clamped" in detail


def test_a_full_frame_queue_counts_what_it_drops():
    handler = InputHandler(frame_capacity=16, limits=InputLimits.none())
    for i in range(100):
        handler.handle(lead_dgram(i, i / 60, truth(i / 60)), A)
    assert len(handler.frames) == 16
    assert handler.stats.snapshot()["dropped"] == {"queue_full": 84}
    assert handler.stats.total_dropped == 84


def test_lead_frames_from_one_source_are_limited_to_their_budget():
    p = Pipeline()
    for i in range(5000):  # 5000 frames in 1 s from the lead's own address: 10x a 480 Hz budget
        p.send(lead_dgram(i, i / 5000, truth(i / 5000)), A, at=100.0 + i / 5000)
    dropped = p.handler.stats.snapshot()["dropped"]["rate_limited"]
    assert 3900 <= dropped <= 4100  # 480/s plus the 480 burst got through
    assert len(p.handler.frames) == 5000 - dropped


# ---- on loopback -----------------------------------------------------------------------------

FLOODER = """
import socket, sys, time
port, seconds, kind = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
msg = {"junk": b"/x\\x00\\x00,\\x00\\x00\\x00", "lambda": bytes.fromhex(sys.argv[4])}[kind]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
sys.stdin.readline()
sent, end = 0, time.perf_counter() + seconds
while time.perf_counter() < end:
    for _ in range(500):
        try:
            s.sendto(msg, ("127.0.0.1", port))
        except OSError:
            pass
    sent += 500
print(sent, flush=True)
"""


def _flooder(port: int, seconds: float, kind: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", FLOODER, str(port), str(seconds), kind, ctl_dgram("lambda", 2.0).hex()],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )


def _stream_lead(port: int, rate: float, seconds: float, sock: socket.socket) -> int:
    n = int(rate * seconds)
    start = time.monotonic()
    for i in range(n):
        time.sleep(max(0.0, start + i / rate - time.monotonic()))
        sock.sendto(lead_dgram(i, i / rate, truth(i / rate)), ("127.0.0.1", port))
    return n


@pytest.mark.parametrize("kind", ["junk", "lambda"])
def test_a_flood_from_another_address_does_not_starve_the_lead(kind):
    """A flood of small datagrams (or of /ctl/lambda) as fast as one process can send, while the
    lead streams at 120 Hz: the lead's frames all arrive, the flood is counted."""
    with OscReceiver("127.0.0.1", 0) as rx:
        port = rx.address[1]
        lead = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        lead.bind(("127.0.0.1", 0))
        lead.sendto(lead_dgram(0, -1.0, truth(0.0)), ("127.0.0.1", port))  # the lead is known first
        flood = _flooder(port, 1.5, kind)
        try:
            flood.stdout.readline()
            flood.stdin.write("go\n")
            flood.stdin.flush()
            time.sleep(0.2)  # the flood is running
            sent = _stream_lead(port, 120.0, 1.0, lead)
            flooded = int(flood.stdout.readline())
        finally:
            flood.kill()
            lead.close()
        deadline = time.monotonic() + 2
        got: list[LeadFrame] = []
        while len(got) < sent + 1 and time.monotonic() < deadline:
            rx.frames.wait(0.1)
            got += rx.frames.drain()
        lane = rx.lane_active
        snap = rx.stats.snapshot()
    received = len({f.frame for f in got if f.time >= 0})
    starved = 1 - received / sent
    print(f"flood {flooded / 1.5:.0f}/s, lead starved {starved:.1%}, lane {lane}, dropped {snap['dropped']}")
    assert starved < 0.02, f"{starved:.1%} of the lead's frames starved by {flooded / 1.5:.0f} datagrams/s"
    assert sum(snap["dropped"].values()) + sum(snap["rejected"].values()) > 0.5 * flooded - 1
    if kind == "lambda":
        assert len(rx.controls) <= 1


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the kernel's drop count is read from /proc")
def test_datagrams_the_kernel_drops_are_counted_and_what_waits_at_close_is_handled():
    rx = OscReceiver("127.0.0.1", 0)  # not started: nobody reads, the socket buffer overflows
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for _ in range(20000):
            tx.sendto(ctl_dgram("lambda", 0.5), rx.address)
        time.sleep(0.1)
        assert rx.stats.snapshot()["dropped"]["kernel"] > 1000
        rx.close()  # the datagrams still in the buffer go through the handler
    snap = rx.stats.snapshot()
    assert snap["accepted"]["control"] + rx.stats.total_dropped == 20000  # every datagram accounted for
    assert [c.value for c in rx.controls.drain()] == [0.5]


def test_a_large_bundle_is_read_whole_over_loopback():
    """A rig's bundle of 120 frames, 46 KB (the UDP maximum is 65507 bytes), arrives as 120 frames."""
    bb = OscBundleBuilder(IMMEDIATELY)
    for k in range(120):
        bb.add_content(OscMessage(lead_dgram(k, k / 120, truth(k / 120))))
    dgram = bb.build().dgram
    assert 40_000 < len(dgram) < 65507
    with OscReceiver("127.0.0.1", 0) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        tx.sendto(dgram, rx.address)
        got: list[LeadFrame] = []
        while len(got) < 120 and rx.frames.wait(2.0):
            got += rx.frames.drain()
    assert [f.frame for f in got] == list(range(120))
    assert rx.stats.total_dropped == 0


def test_the_lead_gets_its_own_socket_and_keeps_it_until_another_takes_over():
    with OscReceiver("127.0.0.1", 0, limits=InputLimits(takeover_s=0.2)) as rx:
        a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        ports = [a.getsockname()[1], b.getsockname()[1]]
        try:
            for i in range(5):
                a.sendto(lead_dgram(i, i / 60, truth(i / 60)), rx.address)
                b.sendto(lead_dgram(i, i / 60, truth(i / 60)), rx.address)
                time.sleep(0.01)
            time.sleep(0.3)  # a is silent: b takes over
            for i in range(5, 10):
                b.sendto(lead_dgram(i, i / 60, truth(i / 60)), rx.address)
                time.sleep(0.01)
            deadline = time.monotonic() + 2
            got: list[LeadFrame] = []
            while len(got) < 10 and time.monotonic() < deadline:
                rx.frames.wait(0.1)
                got += rx.frames.drain()
            lanes = rx.lanes
        finally:
            a.close()
            b.close()
    assert [(f.frame, f.source[1]) for f in got] == [(i, ports[i // 5]) for i in range(10)]
    assert rx.stats.snapshot()["dropped"] == {"other_sender": 5}
    if sys.platform.startswith("linux"):
        assert lanes == 2


def test_a_sender_on_a_new_socket_per_message_over_loopback():
    with OscReceiver("127.0.0.1", 0) as rx:
        for i in range(30):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                tx.sendto(lead_dgram(i, i / 60, truth(i / 60)), rx.address)
            time.sleep(1 / 120)
        got: list[LeadFrame] = []
        deadline = time.monotonic() + 2
        while len(got) < 30 and time.monotonic() < deadline:
            rx.frames.wait(0.1)
            got += rx.frames.drain()
        assert not rx.lane_active  # no socket of its own for a sender that changes port every time
    assert [f.frame for f in got] == list(range(30))
    assert len({f.source for f in got}) > 1 and rx.stats.total_dropped == 0


def test_a_second_receiver_on_the_same_port_is_refused_even_with_a_lane():
    from dany.engine.errors import UserError

    with OscReceiver("127.0.0.1", 0) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        tx.sendto(lead_dgram(0, 0.0, truth(0.0)), rx.address)
        assert rx.frames.wait(2.0)
        time.sleep(0.05)
        with pytest.raises(UserError, match="cannot listen"):
            OscReceiver(*rx.address)
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_REUSEPORT", socket.SO_REUSEADDR), 1)
        with pytest.raises(OSError):
            probe.bind(rx.address)  # nobody can join the port, not even with SO_REUSEPORT
        probe.close()


def test_window_control_still_reaches_the_engine():
    handler = InputHandler()
    handler.controls.put(Control("lambda", 0.25, 0.25))
    assert [c.value for c in handler.controls.drain()] == [0.25]


# ---- settings --------------------------------------------------------------------------------


def test_bad_config_bytes_and_huge_seeds_are_one_line_errors(tmp_path, capsys):
    from dany.live.cli import main

    cfg = tmp_path / "live.toml"
    cfg.write_bytes(b'osc_in = "0.0.0.0:9010"\nlambda = 0.5 # \xff\xfe caf\xe9\n')
    assert main(["live", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not UTF-8" in err and "Traceback" not in err
    for argv in (
        ["live", "--seed", str(2**64), "--audio", "none"],
        ["live", "--seed", "-1", "--audio", "none"],
        ["generate", "--lead", "x.npz", "--out", str(tmp_path / "o.npz"), "--seed", str(2**64)],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--seed must be a whole number from 0 to 2**63-1" in err, err
    cfg.write_text(f"seed = {2**64}\n")
    assert main(["live", "--config", str(cfg), "--audio", "none"]) == 2
    assert "--seed must be" in capsys.readouterr().err
    cfg.write_text('allow = "no-such-host.invalid"\n')
    assert main(["live", "--config", str(cfg), "--audio", "none"]) == 2
    assert "--allow 'no-such-host.invalid': cannot resolve host" in capsys.readouterr().err


def test_threads_are_not_left_behind():
    before = threading.active_count()
    with OscReceiver("127.0.0.1", 0):
        pass
    assert threading.active_count() == before


# ---- the real `dany live` on loopback --------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
TAKE = ROOT / "data" / "cmu_salsa" / "take_10.npz"


@pytest.mark.skipif(not TAKE.exists(), reason="CMU takes not converted")
def test_dany_live_under_attack_keeps_the_lead(tiny_model_path, tmp_path):
    """`dany live` with the lead streaming at 30 Hz for 2 s while another address sends the
    issue's hijack packets, fuzz, /ctl/reset at 1 kHz and a /ctl/lambda flood."""
    import json
    import os

    from dany.engine.motion.files import load_take

    lead = load_take(TAKE, MODEL_FPS).lead
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port_in = s.getsockname()[1]
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.bind(("127.0.0.1", 0))
    out.settimeout(0.1)
    record = tmp_path / "attacked.npz"
    cmd = [sys.executable, "-m", "dany", "live", "--osc-in", f"127.0.0.1:{port_in}"]
    cmd += ["--osc-out", f"127.0.0.1:{out.getsockname()[1]}", "--audio", "none", "--quiet"]
    cmd += ["--checkpoint", str(tiny_model_path), "--record", str(record)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    lines, ready = follow_stderr(proc)
    partner: list[tuple[int, float]] = []
    listening = threading.Event()

    def collect() -> None:  # the partner's frames, on a thread (they keep coming while the lead rests)
        while not listening.is_set():
            with contextlib.suppress(TimeoutError, OSError):
                msg = OscMessage(out.recv(4096))
                if msg.address == "/partner/joints":
                    partner.append((msg.params[0], msg.params[1]))

    collector = threading.Thread(target=collect, daemon=True)
    collector.start()
    rng = np.random.default_rng(5)
    injected = 0
    n = 60
    try:
        assert ready.wait(60), "".join(lines)
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rig,
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as bad,
        ):
            start = time.monotonic()
            for k in range(n):
                time.sleep(max(0.0, start + k / MODEL_FPS - time.monotonic()))
                rig.sendto(lead_dgram(k, k / MODEL_FPS, lead[k]), ("127.0.0.1", port_in))
                attacks = [lead_dgram(2**31 - 1, k / MODEL_FPS, lead[k])]
                attacks.append(lead_dgram(k + 10**6, k / MODEL_FPS, np.full((24, 3), 5.0, np.float32)))
                for _ in range(5):
                    pose = np.clip(lead[k] + rng.normal(0, 1.0, (24, 3)), -19, 19).astype(np.float32)
                    stamp = float(rng.normal(k / 30, 1))
                    attacks.append(lead_dgram(int(rng.integers(0, 2**31)), stamp, pose))
                injected += len(attacks)
                attacks += [ctl_dgram("reset")] * 33  # ~1 kHz
                attacks += [ctl_dgram("lambda", float(rng.uniform(-1, 2))) for _ in range(100)]
                for dgram in attacks:
                    bad.sendto(dgram, ("127.0.0.1", port_in))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(partner) < 64:
            time.sleep(0.05)
        proc.send_signal(2)  # Ctrl-C
        assert proc.wait(30) == 0, "".join(lines)
    finally:
        proc.kill()
        listening.set()
        collector.join(5)
        out.close()
    frames = [p[0] for p in partner]
    times = [p[1] for p in partner]
    assert len(frames) >= 56 and frames == sorted(set(frames)), "partner frames repeated or out of order"
    assert (np.diff(times) > 0).all(), "the partner's time went back"
    with np.load(record) as f:
        rec_lead, held = f["lead"], f["held"]
        stats = json.loads(str(f["stats_json"]))
        notices = [str(x) for x in f["notices"]]
    np.testing.assert_allclose(rec_lead[~held][:n], lead[:n], atol=1e-6)  # only the rig's poses
    assert stats["dropped"]["other_sender"] >= injected - 2 * n  # a few were rejected by the parser first
    assert not any(x.startswith(("sender_restart", "second_sender")) for x in notices), notices
    assert sum(x.startswith("reset") for x in notices) <= 4  # one a second, not 1,980
    assert sum(x.startswith("control") for x in notices) <= len(rec_lead) // F + 1  # changes, once a unit
    summary = "".join(lines)
    assert "dropped inputs (" in summary and "other_sender" in summary, summary
    assert "Traceback" not in summary
