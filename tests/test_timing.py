"""The partner's timing under attack, on a simulated clock: stalls, gaps, bursts, a rig already
streaming at start, clock skew, a resting lead, a dead engine.

One event loop drives the real `LiveSession` and `PartnerSender` on a fake clock: a rig sends
`/lead/joints` at 60 Hz on its own (possibly skewed) clock, frames arrive (or wait in the
kernel buffer while the receiver is not up, or while the process is stalled), the engine
thread ticks on arrivals and every 20 ms, a stub engine "computes" each unit in 20-30 ms of
simulated time, and the sender's frames are captured with their send times. Latency is a
partner frame's send time minus the capture time of the lead frame that completed its
instant, as `dany bench` measures it on loopback. Minutes of show run in seconds.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from dany.engine.runtime.controls import Controls
from dany.engine.runtime.unit import UnitResult
from dany.live.idle import STAND
from dany.live.osc_in import InputHandler, LeadFrame, osc_messages, parse_joints, parse_status, read_header
from dany.live.osc_out import WAITING, PartnerSender
from dany.live.session import POLL_S, LiveSession

FPS = 30.0
F = 8
UNIT_S = F / FPS
RIG_HZ = 60.0
SETTLED = 5.0  # the sender starts with a generous margin and eases it down over the first seconds


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class StubEngine:
    """StreamEngine's interface without torch: the partner is the lead 0.8 m to its side."""

    forecast = False
    opening = None
    settled = None

    def __init__(self, clock: FakeClock, compute, dead_after: float | None = None) -> None:
        self.cfg = SimpleNamespace(fps=FPS, unit_frames=F)
        self.controls = Controls()
        self._pending = None
        self.clock = clock
        self.compute = compute
        self.k = 0

    def set_controls(self, controls=None, /, **changes):
        base = controls or self._pending or self.controls
        self._pending = replace(base, **changes)
        return self._pending

    def reset(self) -> None:
        pass

    @property
    def partner_lambdas(self) -> list[float]:
        return [self.controls.lam]

    def step(self, lead, music=None, beats_ahead=None) -> UnitResult:
        seconds = self.compute(self.k)
        self.clock.t += seconds
        self.k += 1
        partner = np.asarray(lead, np.float32) + SIDE
        return UnitResult(self.k, False, seconds * 1000.0, "full", lam=0.5, steps=4, partner=partner)


SIDE = np.float32([0.8, 0.0, 0.0])  # where the stubs place the partner: beside the lead


class ForecastStub(StubEngine):
    """A forecasting engine's interface: each step gives the next unit's partner placed against a
    guess (the lead's last pose carried on), and the first step also the first unit's (`opening`).
    Its frames are placed against the real lead as it comes (`place_frame`, `settle`)."""

    forecast = True
    settled = None

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._coming: UnitResult | None = None
        self._placed: list[np.ndarray] = []

    def step(self, lead, music=None, beats_ahead=None) -> UnitResult:
        self.settled = self.settle(lead)
        first = self.k == 0
        result = super().step(lead, music)
        if first:
            self.opening = result
        self._coming = replace(result, partner=self.extrapolate(lead) + SIDE)
        return self._coming

    @property
    def placed_frames(self) -> int | None:
        return None if self._coming is None else len(self._placed)

    def place_frame(self, lead_frame) -> np.ndarray | None:
        if self._coming is None or len(self._placed) == F:
            return None
        self._placed.append(np.asarray(lead_frame, np.float32)[None] + SIDE)  # (P, 24, 3)
        return self._placed[-1]

    def settle(self, lead) -> UnitResult | None:
        if self._coming is None:
            return None
        for pose in lead[len(self._placed) :]:
            self.place_frame(pose)
        coming, placed = self._coming, np.concatenate(self._placed)
        self._coming, self._placed = None, []
        return replace(coming, partner=placed)

    def extrapolate(self, lead):
        return np.repeat(np.asarray(lead[-1:], np.float32), len(lead), axis=0)


def sway(t: np.ndarray | float) -> np.ndarray:
    """A lead standing and swaying 0.3 m sideways at 0.5 Hz (about 3 cm a frame at most)."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    pose = np.repeat(STAND[None], len(t), axis=0)
    pose[..., 0] += 0.3 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    return pose.astype(np.float32)


class Sim:
    """The rig, the receive queue, the engine thread and the sender on one fake clock."""

    def __init__(
        self,
        *,
        duration: float,
        ppm: float = 0.0,
        lead_t0: float = 1000.0,
        receiver_up: float = 0.0,
        kernel_buffer: int = 1000,
        compute=None,
        seed: int = 0,
        min_margin_s: float = 0.01,
        loop_s: float | None = None,
        forecast: bool = False,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.clock = FakeClock()
        self.duration = duration
        self.rate = 1.0 + ppm * 1e-6  # lead seconds per real second
        self.lead_t0 = lead_t0
        self.loop_s = loop_s  # a looping replay: the pose jumps back every loop_s of lead time
        self.receiver_up = receiver_up
        self.kernel_buffer = kernel_buffer
        self.stalls: list[tuple[float, float]] = []
        self.rig: list[tuple[float, int, float]] = []  # (capture wall time, frame, lead time)
        self.delays: list[tuple[float, float, float]] = []  # frames captured in [a, b) arrive at c
        self.engine_dead_at = math.inf
        compute = compute or (lambda k: 0.020 + 0.010 * rng.random())
        self.engine = (ForecastStub if forecast else StubEngine)(self.clock, compute)
        self.handler = InputHandler(clock=self.clock)
        self.sent: list[tuple[float, bytes]] = []
        self.sender = PartnerSender(
            None,
            FPS,
            clock=self.clock,
            send=lambda d: self.sent.append((self.clock.t, d)),
            min_margin_s=min_margin_s,
        )
        self.pushed: list[UnitResult] = []
        self._events: list = []
        self._seq = 0
        self.session = LiveSession(self.engine, self.handler, sender=self, warmup=False, clock=self.clock)

    # the sender as the session sees it: pushes take effect when the engine thread makes them
    def push(self, unit: UnitResult) -> bool:
        self.pushed.append(unit)
        self._at(self.clock.t, "push", unit)
        return True

    def send_status(self, unit: UnitResult) -> None:
        self._at(self.clock.t, "status", unit)

    def due(self, t: float):
        return self.sender.due(t)

    def rebase(self) -> None:
        self._at(self.clock.t, "rebase")

    def revise(self, index: int, j: int, poses: np.ndarray) -> bool:
        self._at(self.clock.t, "revise", (index, j, poses))
        return True

    # ---- the rig -----------------------------------------------------------------------
    def stream(
        self, start: float, stop: float, *, lead_from: float | None = None, frame_from: int | None = None
    ):
        """The rig sends from wall time start to stop; its lead time continues (or restarts at lead_from)."""
        k0 = frame_from if frame_from is not None else (self.rig[-1][1] + 1 if self.rig else 0)
        base = lead_from
        n = int(round((stop - start) * RIG_HZ))
        for i in range(n):
            w = start + i / RIG_HZ
            t = (base + i / RIG_HZ * self.rate) if base is not None else self.lead_t0 + w * self.rate
            self.rig.append((w, k0 + i, t))
        return self

    def stall(self, start: float, seconds: float) -> Sim:
        self.stalls.append((start, start + seconds))
        return self

    def delay(self, start: float, stop: float, until: float) -> Sim:
        """Frames captured in [start, stop) arrive together at `until` (a network hiccup)."""
        self.delays.append((start, stop, until))
        return self

    # ---- the loop ----------------------------------------------------------------------
    def _at(self, t: float, kind: str, payload=None) -> None:
        # at one instant: frames arrive first (the receive thread), then the others
        heapq.heappush(self._events, (t, kind != "frame", self._seq, kind, payload))
        self._seq += 1

    def _frozen(self, t: float) -> float | None:
        for a, b in self.stalls:
            if a <= t < b:
                return b
        return None

    def run(self) -> Sim:
        buffered = 0
        for w, k, t in self.rig:
            arrival = w
            for a, b, c in self.delays:
                if a <= w < b:
                    arrival = c
            if arrival < self.receiver_up:
                buffered += 1
                if buffered > self.kernel_buffer:
                    continue  # the kernel buffer is full: dropped
                arrival = self.receiver_up
            self._at(arrival, "frame", (k, t))
        self._at(self.receiver_up, "tick")
        busy_until = 0.0
        next_tick = self.receiver_up
        next_poll = math.inf  # the sender's thread: one wake-up pending at a time
        while self._events:
            t, _, _, kind, payload = heapq.heappop(self._events)
            if t > self.duration:
                break
            thaw = self._frozen(t)
            if thaw is not None:  # the process is stalled: everything happens when it thaws
                if kind == "tick":
                    if t != next_tick:
                        continue
                    next_tick = thaw
                if kind == "poll":
                    if t != next_poll:
                        continue
                    next_poll = thaw
                self._at(thaw, kind, payload)
                continue
            self.clock.t = t
            if kind == "frame":
                k, lt = payload
                pose = sway(lt)[0]
                if self.loop_s is not None:  # the take starts over 1.7 m away
                    pose = pose + np.float32([1.7 * (int((lt - self.lead_t0) // self.loop_s) % 2), 0, 0])
                self.handler.frames.put(LeadFrame(k, lt, pose, arrival=t, source=("10.0.0.2", 9000)))
                wake = max(t, busy_until)
                if wake < next_tick:
                    next_tick = wake
                    self._at(wake, "tick")
            elif kind == "tick":
                if t != next_tick or t >= self.engine_dead_at:
                    continue
                self.session.tick()
                busy_until = self.clock.t
                next_tick = busy_until if len(self.handler.frames) else busy_until + POLL_S
                self._at(next_tick, "tick")
            elif kind == "push":
                self.sender.push(payload)
                next_poll = t
                self._at(t, "poll")
            elif kind == "status":
                self.sender.send_status(payload)
            elif kind == "rebase":
                self.sender.rebase()
            elif kind == "revise":
                self.sender.revise(*payload)
            elif kind == "poll":
                if t != next_poll:
                    continue
                nxt = self.sender.poll(t)
                next_poll = math.inf if nxt is None else max(nxt, t + 1e-6)
                if nxt is not None:
                    self._at(next_poll, "poll")
        return self

    # ---- what came out -----------------------------------------------------------------
    def frames(self) -> list[tuple[float, int, float, np.ndarray]]:
        out = []
        for when, dgram in self.sent:
            for msg in osc_messages(dgram):
                address, tags, offset = read_header(msg)
                if address == "/partner/joints":
                    f = parse_joints(msg, tags, offset)
                    out.append((when, f.frame, f.time, f.joints))
        return out

    def statuses(self) -> list[tuple[float, UnitResult]]:
        out = []
        for when, dgram in self.sent:
            address, tags, offset = read_header(dgram)
            if address == "/engine/status":
                out.append((when, parse_status(dgram, tags, offset)))
        return out

    def latency(self) -> tuple[np.ndarray, np.ndarray]:
        """(send time, latency) of each partner frame of a lead unit (not waiting, not a held slot)."""
        lead_times = {round(float(t), 6) for u in self.pushed if u.mode != WAITING for t in u.times}
        caps = np.array([w for w, _, _ in self.rig])
        times = np.array([t for _, _, t in self.rig])
        order = np.argsort(times, kind="stable")
        times, caps = times[order], caps[order]
        out = []
        for when, _, t, _ in self.frames():
            if round(t, 6) not in lead_times:
                continue
            i = int(np.searchsorted(times, t - 1e-9))  # the first lead frame at or after t
            if i < len(times) and times[i] <= t + 0.1:
                out.append((when, when - caps[i]))
        a = np.array(out)
        return a[:, 0], a[:, 1]


def check_order(sim: Sim) -> None:
    """Frames in order, none twice, the partner's time never backwards."""
    frames = sim.frames()
    index = np.array([f[1] for f in frames])
    times = np.array([f[2] for f in frames])
    assert np.all(np.diff(index) > 0), "a frame number repeated or went back"
    assert np.all(np.diff(times) > 0), "the partner's time went back"


def window(sim: Sim, start: float, stop: float) -> np.ndarray:
    when, lat = sim.latency()
    return lat[(when >= start) & (when < stop)]


def steady(sim: Sim, start: float, stop: float) -> float:
    return float(np.median(window(sim, start, stop)))


def test_steady_latency_is_one_unit_plus_compute():
    sim = Sim(duration=20.0).stream(0.0, 20.0).run()
    check_order(sim)
    lat = window(sim, SETTLED, 20.0)
    # the unit's span (7 frames, 233 ms) + 20-30 ms compute + the margin over its jitter
    assert 0.25 < np.median(lat) < 0.30, np.median(lat)
    assert np.percentile(lat, 99) - np.median(lat) < 0.015
    assert sim.sender.late_frames == 0 and sim.sender.bridged_frames == 0
    gaps = np.diff([f[0] for f in sim.frames()][30:])
    assert np.percentile(np.abs(gaps - 1 / FPS), 99) < 0.012  # paced at the model rate


def test_forecasting_sends_the_partner_of_an_instant_with_the_lead_of_it():
    sim = Sim(duration=20.0, forecast=True).stream(0.0, 20.0).run()
    check_order(sim)
    lat = window(sim, SETTLED, 20.0)
    # a unit sent while the lead dances it: compute + margin - the one frame the push beats it by
    assert abs(np.median(lat)) < 0.040 and np.percentile(np.abs(lat), 99) < 0.120, np.median(lat)
    assert sim.sender.late_frames <= F  # only the opening unit, made the lagged way, went out late
    gaps = np.diff([f[0] for f in sim.frames()][30:])
    assert np.percentile(np.abs(gaps - 1 / FPS), 99) < 0.012  # paced as the lagged stream is
    numbers = [u.index for u in sim.pushed if u.mode != WAITING]
    assert numbers == list(range(len(numbers)))  # every unit once, in order


def test_a_forecast_partner_stands_against_the_lead_frame_of_its_instant():
    """Made a unit early, placed as the lead's frames come: what goes out, and what is recorded, is
    the partner beside the lead of the same instant, not beside the guess it was made with."""
    sim = Sim(duration=12.0, forecast=True).stream(0.0, 12.0)
    sim.session.recorder = recorder = ListRecorder()
    sim.run()
    sent = [(t, pose) for when, _, t, pose in sim.frames() if when > 2.0]
    off = np.array([np.abs(pose - (sway(t)[0] + SIDE)).max() for t, pose in sent])
    assert len(off) > 250 and np.mean(off < 1e-5) > 0.99, np.percentile(off, [50, 99])
    guessed = [u for u in sim.pushed if u.mode != WAITING and u.index > 10]  # as first made and pushed
    assert min(np.abs(u.partner - (sway(u.times) + SIDE)).max() for u in guessed) > 0.02  # the guess was off
    assert sim.sender.revised_frames > 0.9 * len(sent) and sim.sender.late_revisions <= F
    for unit in recorder.units[10:-1]:
        np.testing.assert_allclose(unit.partner, unit.lead + SIDE, atol=1e-6)


def test_units_made_ahead_quickly_are_still_placed_against_the_lead_before_they_go_out():
    """Every unit copied from the lead (lambda 1) takes a few steady milliseconds: the pushes say
    nothing of when a frame can be placed, so the margin must also cover the placements, or every
    frame would go out before its lead frame came (it once did: 121 of 1048 placed in time)."""
    sim = Sim(duration=12.0, forecast=True, compute=lambda k: 0.008).stream(0.0, 12.0).run()
    check_order(sim)
    sent = [f for f in sim.frames() if f[0] > 2.0]
    assert sim.sender.revised_frames > 0.9 * len(sent) and sim.sender.late_revisions <= 2 * F
    lat = window(sim, SETTLED, 12.0)
    assert 0.0 < np.median(lat) < 0.040, np.median(lat)  # out just after the lead frame of its instant


class ListRecorder:
    """The recorder's interface, keeping the units it is given in order."""

    def __init__(self) -> None:
        self.units: list[UnitResult] = []

    def add(self, unit: UnitResult) -> None:
        self.units.append(unit)

    def note(self, text: str) -> None:
        pass

    def set_stats(self, stats: dict) -> None:
        pass


def test_forecasting_through_a_rest_numbers_every_unit_once_and_resumes_on_time():
    sim = Sim(duration=19.0, forecast=True).stream(0.0, 8.0).stream(12.0, 19.0)
    sim.session.recorder = recorder = ListRecorder()
    sim.run()
    check_order(sim)
    sim.session.finish()  # the end of the session records the last unit sent ahead
    recorded = [u.index for u in recorder.units]
    assert recorded == sorted(set(recorded))  # recorded in order, each once, units sent ahead too
    assert set(recorded) == {u.index for u in sim.pushed}
    numbers = [u.index for u in sim.pushed]
    assert numbers == sorted(set(numbers))  # lead, waiting and forecast units: each number once
    assert any(u.mode == WAITING for u in sim.pushed)
    sends = np.array([f[0] for f in sim.frames()])
    assert np.diff(sends[sends > 1.0]).max() < 1.6 / FPS  # frames at the model rate throughout
    after = window(sim, 12.0 + 2 * UNIT_S, 19.0)
    assert abs(np.median(after) - steady(sim, SETTLED, 8.0)) < 0.012


def test_after_a_stall_latency_is_back_within_two_units():
    """A 0.8 s stall of the whole process: it used to leave the latency at +750 ms for good."""
    sim = Sim(duration=20.0).stream(0.0, 20.0).stall(10.0, 0.8).run()
    check_order(sim)
    before = steady(sim, SETTLED, 10.0)
    after = window(sim, 10.8 + 2 * UNIT_S, 20.0)
    assert np.abs(after - before).max() < 0.012, (before, after.max())
    assert sim.sender.late_frames > 0  # the stalled frames were dropped, not played late
    print(f"stall: latency {before * 1e3:.0f} ms before, {np.median(after) * 1e3:.0f} ms after")


def test_a_first_unit_straddling_a_gap_does_not_set_the_latency():
    sim = Sim(duration=15.0).stream(0.0, 0.05).stream(0.35, 15.0).run()  # 3 frames, a 0.3 s gap, then on
    check_order(sim)
    ref = steady(Sim(duration=15.0).stream(0.0, 15.0).run(), SETTLED, 15.0)
    lat = window(sim, SETTLED, 15.0)
    assert np.abs(lat - ref).max() < 0.012, (ref, lat.max())


@pytest.mark.parametrize("receiver_up,kernel_buffer", [(5.0, 1000), (30.0, 1000)])
def test_a_rig_already_streaming_at_start_gives_the_steady_latency(receiver_up, kernel_buffer):
    """The rig streams before `dany live` listens: its backlog arrives in one burst (or, past
    the kernel buffer, the oldest part then a jump). It used to cost 624 ms for the session."""
    end = receiver_up + 15.0
    sim = Sim(duration=end, receiver_up=receiver_up, kernel_buffer=kernel_buffer)
    sim.stream(0.0, end).run()
    check_order(sim)
    ref = steady(Sim(duration=15.0).stream(0.0, 15.0).run(), SETTLED, 15.0)
    lat = window(sim, receiver_up + SETTLED, end)
    assert abs(np.median(lat) - ref) < 0.010 and lat.max() < ref + 0.015, (ref, np.median(lat), lat.max())
    print(f"rig streaming at start: median {np.median(lat) * 1e3:.0f} ms (steady {ref * 1e3:.0f} ms)")


@pytest.mark.parametrize("ppm", [5000.0, -5000.0])
def test_clock_skew_is_followed(ppm):
    """The rig's clock 5000 ppm fast or slow: 3 minutes stay within 30 ms of steady, paced."""
    minutes = 3
    sim = Sim(duration=60.0 * minutes, ppm=ppm).stream(0.0, 60.0 * minutes).run()
    check_order(sim)
    ref = steady(Sim(duration=15.0).stream(0.0, 15.0).run(), SETTLED, 15.0)
    lat = window(sim, 10.0, 60.0 * minutes)
    assert np.abs(lat - ref).max() < 0.030, (ref, lat.min(), lat.max())
    assert abs(sim.sender.lead_clock.skew_ppm - ppm) < 300
    sends = np.array([f[0] for f in sim.frames()])
    gaps = np.diff(sends[sends > 10.0])
    assert np.percentile(gaps, 1) > 0.8 / FPS  # no bursts
    assert sim.sender.late_frames < 10
    print(
        f"{ppm:+.0f} ppm: latency {np.median(lat) * 1e3:.0f} ms, {lat.min() * 1e3:.0f}..{lat.max() * 1e3:.0f} ms"
    )


def test_a_pile_of_units_is_computed_when_they_can_still_be_seen():
    """0.4 s of frames arrive together and two units complete at once. With a schedule that has
    room (a longer margin here) both are computed; with the usual one the older is past its
    slots (the newest would be late for it) and only it is skipped. Never all but the newest
    blindly, as before."""
    roomy = Sim(duration=14.0, min_margin_s=0.35).stream(0.0, 14.0).delay(8.9, 9.3, 9.3).run()
    check_order(roomy)
    assert [u.mode for u in roomy.pushed].count("skipped") == 0
    assert roomy.sender.late_frames == 0  # every frame of the pile went out at its slot
    usual = Sim(duration=14.0).stream(0.0, 14.0).delay(8.9, 9.3, 9.3).run()
    check_order(usual)
    assert [u.mode for u in usual.pushed].count("skipped") == 1
    lat = window(usual, 9.3 + 2 * UNIT_S, 14.0)
    assert np.abs(lat - steady(usual, SETTLED, 8.9)).max() < 0.012


def test_while_the_lead_rests_the_partner_keeps_going_and_resumes_without_a_jump():
    sim = Sim(duration=19.0).stream(0.0, 8.0).stream(12.0, 19.0).run()
    check_order(sim)
    frames = sim.frames()
    sends = np.array([f[0] for f in frames])
    gaps = np.diff(sends[sends > 1.0])
    assert gaps.max() < 1.6 / FPS, gaps.max()  # frames at the model rate throughout the rest
    statuses = sim.statuses()
    rest = [(w, s) for w, s in statuses if 8.6 < w < 12.0]
    assert rest and all(s.mode == WAITING for _, s in rest)
    assert np.diff([w for w, _ in statuses if w > 1.0]).max() <= 1.0  # at least once a second
    # the partner settles into the stand where it stood, then picks up the lead without a jump
    poses = np.stack([f[3] for f in frames])
    steps = np.linalg.norm(np.diff(poses, axis=0), axis=-1).max(axis=-1)
    assert steps.max() < 0.08, steps.max()
    at_rest = poses[(sends > 10.0) & (sends < 11.5)]
    np.testing.assert_allclose(at_rest[-1], at_rest[0], atol=1e-5)  # settled: standing still
    lead_after = [u for u in sim.pushed if u.mode != WAITING and u.times[0] > 1000.0 + 12.0]
    waiting = [u for u in sim.pushed if u.mode == WAITING]
    assert lead_after[0].index > waiting[-1].index  # numbered after the waiting units
    lat = window(sim, 12.0 + 2 * UNIT_S, 19.0)
    assert np.abs(lat - steady(sim, SETTLED, 8.0)).max() < 0.012


def test_before_the_lead_comes_a_waiting_status_a_second_and_no_frames():
    sim = Sim(duration=3.5).run()
    statuses = sim.statuses()
    assert len(statuses) == 4 and all(s.mode == WAITING and s.index == -1 for _, s in statuses)
    assert sim.frames() == []


def test_a_dead_engine_goes_silent():
    """Held slots bridge a late unit, not a dead engine: after bridge_s the stream stops."""
    sim = Sim(duration=10.0).stream(0.0, 10.0)
    sim.engine_dead_at = 5.0
    sim.run()
    sends = [f[0] for f in sim.frames()]
    assert 5.0 + 1.5 < sends[-1] < 5.0 + 3.0
    assert not [w for w, _ in sim.statuses() if w > 5.5]


def continuous_after(sim: Sim, start: float) -> None:
    """From `start` on, a partner frame every model period, in order, its time increasing."""
    check_order(sim)
    sends = np.array([f[0] for f in sim.frames()])
    assert np.diff(sends[sends > start]).max() < 1.6 / FPS


def test_a_restarted_rig_is_danced_with_again():
    """The rig restarts (frame counter and clock back to 0) mid-dance."""
    sim = Sim(duration=14.0).stream(0.0, 6.0).stream(6.0, 14.0, lead_from=0.0, frame_from=0).run()
    continuous_after(sim, 1.0)
    assert [u.mode for u in sim.pushed if u.times[0] > sim.pushed[0].times[0] + 7.0].count("full") > 20


def test_a_rig_whose_clock_paused_with_it_is_danced_with_again():
    """A rig that stamps its own paused clock (its time did not run during the rest)."""
    sim = Sim(duration=16.0).stream(0.0, 5.0).stream(9.0, 16.0, lead_from=1000.0 + 5.0).run()
    continuous_after(sim, 1.0)
    assert sum(u.mode == "full" for u in sim.pushed if u.index > 30) > 20


def unit_at(k: int, t0: float) -> UnitResult:
    frames = np.arange(k * F, k * F + F)
    partner = sway(t0 + np.arange(F) / FPS)
    return UnitResult(
        k, False, 20.0, "full", lam=0.5, partner=partner, frames=frames, times=t0 + np.arange(F) / FPS
    )


def test_the_sender_follows_a_lead_clock_that_went_back():
    """Units whose lead time restarts at 0 (no input side to smooth it): the schedule starts over
    at once, the frame numbers keep increasing and only this once does the partner's time go back."""
    clock = FakeClock()
    sent: list[tuple[float, bytes]] = []
    sender = PartnerSender(None, FPS, clock=clock, send=lambda d: sent.append((clock.t, d)))
    events = [(k * UNIT_S + 0.25, unit_at(k, 500.0 + k * UNIT_S)) for k in range(20)]
    events += [(k * UNIT_S + 0.25, unit_at(k, (k - 20) * UNIT_S)) for k in range(20, 40)]
    for when, unit in events:
        step = clock.t
        while step < when:  # the sender's thread, between pushes
            nxt = sender.poll(step)
            step = when if nxt is None else min(max(nxt, step + 1e-6), when)
            clock.t = step
        clock.t = when
        sender.push(unit)
    t = clock.t
    while (nxt := sender.poll(t)) is not None and t < 12.0:
        t = clock.t = nxt
    frames = [parse_joints(d, *read_header(d)[1:]) for _, d in sent if d.startswith(b"/partner")]
    index = np.array([f.frame for f in frames])
    times = np.array([f.time for f in frames])
    assert np.all(np.diff(index) > 0)
    assert (np.diff(times) < 0).sum() == 1 and sender.time_resets == 1 and sender.clock_restarts == 1
    assert sender.late_frames == 0 and len(frames) - sender.bridged_frames == 40 * F  # then held 2 s


@pytest.mark.parametrize("step", [0.3, 0.05, -0.05, -0.3])
def test_steps_of_the_lead_clock_are_no_skew(step):
    """The rig's clock steps (ahead or back) twice, without a pause, as when the input side
    restarts the stream and shifts its time base (a looping replay's wrap): the schedule
    starts over at the new base, never fits a step as a skew, and the stream goes on."""
    sim = Sim(duration=60.0).stream(0.0, 20.0)
    sim.stream(20.0, 40.0, lead_from=1000.0 + 20.0 + step).stream(
        40.0, 60.0, lead_from=1000.0 + 40.0 + 2 * step
    )
    sim.run()
    check_order(sim)
    sends = np.array([f[0] for f in sim.frames()])
    assert np.diff(sends[sends > 1.0]).max() < 3.5 / FPS  # at most a couple of slots at a step
    assert abs(sim.sender.lead_clock.skew_ppm) < 1000
    assert sim.sender.late_frames <= 6
