"""`dany live`: the session wiring in-process, offline/stream equality, and the real processes on loopback."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import Collector, free_port
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from dany.engine.errors import UserError
from dany.engine.model.danymodel import DanyModel
from dany.engine.motion.files import load_take
from dany.engine.music.beatgrid import render_percussion
from dany.engine.music.features import MusicConfig, music_features
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.offline import generate
from dany.engine.runtime.stream import StreamEngine
from dany.live.addresses import BEAT_ADDRESS, LEAD_ADDRESS
from dany.live.cli import build_parser
from dany.live.commands.generate import controls_from, lambdas_from
from dany.live.commands.live import resolve_settings
from dany.live.commands.live import run as run_live
from dany.live.osc_in import Control, InputHandler, LeadFrame
from dany.live.osc_out import encode_joints
from dany.live.recorder import Recorder
from dany.live.session import LiveSession, MusicAligner

ROOT = Path(__file__).resolve().parents[1]
TAKE = ROOT / "data" / "cmu_salsa" / "take_10.npz"
pytestmark = pytest.mark.skipif(not TAKE.exists(), reason="CMU takes not converted")
FPS = 30.0
F = 8


@pytest.fixture(scope="module")
def model(tiny_model_path) -> DanyModel:
    return DanyModel.load(tiny_model_path)


@pytest.fixture(scope="module")
def lead() -> np.ndarray:
    return load_take(TAKE, FPS).lead


def make_session(model, **kw) -> tuple[LiveSession, InputHandler]:
    engine = StreamEngine(model, Controls(), seed=0)
    handler = InputHandler()
    kw.setdefault("warmup", False)
    return LiveSession(engine, handler, **kw), handler


def feed(handler: InputHandler, lead: np.ndarray, start: int, stop: int, arrival: float = 0.0) -> None:
    """Lead frames start..stop-1 as a 30 Hz sender would stamp them."""
    for k in range(start, stop):
        handler.frames.put(LeadFrame(k, k / FPS, lead[k], arrival=arrival + k / FPS))


# ---- (b) the engine-side wiring, in-process ------------------------------------------------


def test_frames_become_units_and_late_units_are_skipped_not_stalled(model, lead):
    session, handler = make_session(model)
    feed(handler, lead, 0, 8)
    (first,) = session.tick(now=0.3)
    assert first.index == 0 and first.mode == "full" and first.partner.shape == (F, 24, 3)
    np.testing.assert_array_equal(first.times, np.arange(8) / FPS)
    # Three units arrive while the engine was busy: the two older ones are held, the newest computed.
    feed(handler, lead, 8, 32)
    out = session.tick(now=1.1)
    assert [r.index for r in out] == [1, 2, 3]
    assert [r.mode for r in out] == ["skipped", "skipped", "full"]
    np.testing.assert_array_equal(out[0].partner, np.repeat(first.partner[-1:], F, axis=0))
    assert session.stats.skipped == 2 and session.stats.units == 4


def test_a_forecasting_session_fed_frame_by_frame_computes_every_unit(model, lead):
    """Live, every frame of the unit made ahead is placed as its lead frame arrives, so by the next
    step none is left for `settle`: no unit may fail for it (each once did, every other unit held)."""
    engine = StreamEngine(model, Controls(), seed=0, forecast=True)
    handler = InputHandler()
    session = LiveSession(engine, handler, warmup=False)
    for k in range(13 * F - 1):
        feed(handler, lead, k, k + 1)
        session.tick(now=(k + 1) / FPS)
    # 12 lead units: the first made the lagged way, each step then the one after it (13 in all)
    assert session.stats.errors == 0 and session.stats.skipped == 0 and session.stats.units == 13
    assert engine.placed_frames == F - 1  # the unit made ahead: placed as far as its lead has come


def test_a_forecasting_session_reset_midway_records_each_lead_frame_once(model, lead, tmp_path):
    """After a reset the engine makes the unit afresh, and that one goes out instead of the unit sent
    ahead for it: the recording holds it once (it once held both, and the lead from there on twice)."""
    rec = Recorder(tmp_path / "s.npz", FPS, interval_s=None)
    engine = StreamEngine(model, Controls(), seed=0, forecast=True)
    handler = InputHandler()
    session = LiveSession(engine, handler, recorder=rec, warmup=False)
    for k in range(6):
        if k == 3:
            handler.controls.put(Control("reset", None))
        feed(handler, lead, k * F, (k + 1) * F)
        session.tick(now=(k + 1) * F / FPS)
    session.finish()
    rec.close()
    take = load_take(tmp_path / "s.npz")
    with np.load(tmp_path / "s.npz") as f:
        held = f["held"]
    assert session.stats.resets == 1 and session.stats.errors == 0
    np.testing.assert_allclose(take.lead[~held], lead[: 6 * F], atol=1e-6)


def test_forecasting_switched_off_and_on_over_osc_keeps_the_dance_going(model, lead, tmp_path):
    """/ctl/forecast 0: the next unit's partner is the one already made ahead for it, then units are
    made lagged; /ctl/forecast 1: units are made ahead again. No unit fails, none is recorded twice."""
    rec = Recorder(tmp_path / "s.npz", FPS, interval_s=None)
    engine = StreamEngine(model, Controls(), seed=0, forecast=True)
    handler = InputHandler()
    session = LiveSession(engine, handler, recorder=rec, warmup=False)
    out = []
    for k in range(9):
        if k in (3, 6):
            handler.controls.put(Control("forecast", k == 6))
        feed(handler, lead, k * F, (k + 1) * F)
        out += session.tick(now=(k + 1) * F / FPS)
    session.finish()
    rec.close()
    # each step's unit: made ahead 1-3 (0, the opening, went out first); switched off, unit 3 again,
    # placed against its lead; lagged 4 and 5; switched on, 7-9 ahead (6, an opening, went out first)
    assert [r.index for r in out] == [1, 2, 3, 3, 4, 5, 7, 8, 9]
    assert [r.forecast for r in out] == [True] * 4 + [False] * 2 + [True] * 3
    assert session.stats.errors == 0 and session.stats.notices["forecast"] == 2
    take = load_take(tmp_path / "s.npz")
    with np.load(tmp_path / "s.npz") as f:
        held = f["held"]
    np.testing.assert_allclose(take.lead[~held], lead[: 9 * F], atol=1e-6)


def test_controls_apply_at_the_next_unit_and_reset_starts_over(model, lead):
    session, handler = make_session(model)
    feed(handler, lead, 0, 8)
    session.tick(now=0.3)
    handler.controls.put(Control("lambda", 1.0, 1.0))
    handler.controls.put(Control("steps", 2, 2.0))
    feed(handler, lead, 8, 16)
    (unit,) = session.tick(now=0.6)
    assert unit.lam == 1.0 and unit.steps == 2 and unit.aligned
    handler.controls.put(Control("lambda", 0.0, 0.0))
    feed(handler, lead, 16, 24)
    (unit,) = session.tick(now=0.9)
    assert unit.lam == 0.0 and not unit.aligned

    handler.controls.put(Control("reset", None))
    feed(handler, lead, 24, 32)
    (after_reset,) = session.tick(now=1.2)
    assert session.engine.index == 1 and session.stats.resets == 1
    # After a reset the engine is as new: the same partner as a fresh engine given this unit first.
    fresh = StreamEngine(model, Controls(lam=0.0, steps=2), seed=0)
    np.testing.assert_array_equal(after_reset.partner, fresh.step(lead[24:32]).partner)


def test_a_failing_unit_is_held_counted_and_the_session_goes_on(model, lead):
    session, handler = make_session(model)
    real_step = session.engine.step
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("boom")
        return real_step(*args, **kwargs)

    session.engine.step = flaky
    out = []
    for k in range(3):
        feed(handler, lead, 8 * k, 8 * k + 8)
        out += session.tick(now=0.3 * (k + 1))
    assert [r.mode for r in out] == ["full", "error", "full"]
    np.testing.assert_array_equal(out[1].partner, np.repeat(out[0].partner[-1:], F, axis=0))
    assert session.stats.errors == 1 and np.isfinite(out[2].partner).all()


def test_when_the_lead_stops_its_unit_is_finished_then_the_partner_rests(model, lead):
    session, handler = make_session(model)
    feed(handler, lead, 0, 12)  # one and a half units
    assert len(session.tick(now=0.4)) == 1
    (last,) = session.tick(now=0.4 + 1.0)  # no frame for a second: the lead stopped
    assert last.index == 1 and last.held[4:].all() and not last.held[:4].any()
    # while it rests, "waiting" units keep the partner going at the model rate (live/idle.py)
    rest = session.tick(now=3.0)
    assert rest and {u.mode for u in rest} == {"waiting"} and session.stats.notices["stopped"] == 1
    assert [u.index for u in rest] == list(range(2, 2 + len(rest))) and all(u.held.all() for u in rest)
    # at the model rate from now on (slots already past when this tick came are not made)
    np.testing.assert_allclose(np.diff(np.concatenate([u.times for u in rest])), 1 / FPS)
    assert rest[0].times[0] > last.times[-1]
    np.testing.assert_allclose(rest[0].partner[0], last.partner[-1], atol=0.02)  # eases from where it was
    assert session.stats.units == 2  # waiting units are not the lead's
    feed(handler, lead, 12, 20, arrival=5.0)  # frames return: a new segment, numbered after the rest
    session.tick(now=5.8)
    assert session.last.mode != "waiting" and session.last.index == rest[-1].index + 1


def test_the_engine_thread_feeds_observers_and_the_recorder_and_stops_cleanly(model, lead, tmp_path):
    seen = []
    rec = Recorder(tmp_path / "s.npz", FPS, interval_s=None)
    session, handler = make_session(model, recorder=rec, observers=[seen.append], warmup=True)
    session.start()
    assert session.ready.wait(30)
    now = time.monotonic()
    for k in range(20):
        handler.frames.put(LeadFrame(k, k / FPS, lead[k], arrival=now))
    deadline = time.monotonic() + 10
    while len(seen) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    session.stop()  # the 4 frames of the third unit are completed and computed
    assert not session.running
    assert [r.index for r in seen] == [0, 1, 2]
    assert seen[2].held[4:].all()
    rec.close()
    take = load_take(tmp_path / "s.npz")
    assert len(take) == 24 and take.partner is not None


class _FakeAudio:
    """A ring-buffer-like source that hands out what the test gives it."""

    def __init__(self, rate: int) -> None:
        self.sample_rate = rate
        self.pending: list[np.ndarray] = []

    def read_available(self) -> np.ndarray:
        out = np.concatenate(self.pending) if self.pending else np.zeros(0, np.float32)
        self.pending = []
        return out.astype(np.float32)


def test_music_units_are_the_newest_feature_frames_and_silence_when_audio_stops():
    source = _FakeAudio(24000)
    aligner = MusicAligner(source, FPS, F)
    hop = 24000 // 30
    audio = np.random.default_rng(0).normal(0, 0.1, 24 * hop).astype(np.float32)
    offline = music_features(audio, MusicConfig(fps=30))
    source.pending = [audio[: 16 * hop]]
    np.testing.assert_allclose(aligner.units(1)[0], offline[8:16], rtol=1e-5, atol=1e-5)
    source.pending = [audio[16 * hop :]]
    np.testing.assert_allclose(aligner.units(1)[0], offline[16:24], rtol=1e-5, atol=1e-5)
    silent = aligner.units(1)[0]  # no audio since the last unit: silence, not a stale repeat
    np.testing.assert_array_equal(silent, np.repeat(aligner.silence[None], 8, axis=0))
    assert aligner.silent_units == 1

    resampled = MusicAligner(_FakeAudio(48000), FPS, F)  # a device at 48 kHz is resampled to 24 kHz
    resampled.source.pending = [np.zeros(48000, np.float32)]
    assert resampled.units(2).shape == (2, 8, 419) and resampled.features.frames_out >= 20


def test_a_sound_card_sending_broken_samples_is_heard_as_silence_and_dancing_goes_on(model, lead):
    now = [0.0]
    engine = StreamEngine(model, Controls(), seed=0)
    handler = InputHandler(clock=lambda: now[0])
    audio = _FakeAudio(24000)
    session = LiveSession(engine, handler, audio=audio, warmup=False, clock=lambda: now[0])
    hop = 24000 // 30
    noise = np.random.default_rng(2).normal(0, 0.05, 24000 * 3).astype(np.float32)
    noise[5000:5100] = np.nan  # a broken driver: NaN and infinite samples among the sound
    noise[30000:30004] = np.inf
    results = []
    for u in range(8):
        for k in range(u * F, (u + 1) * F):
            now[0] = k / FPS
            handler.frames.put(LeadFrame(k, k / FPS, lead[k], arrival=now[0]))
        now[0] = (u + 1) * F / FPS
        audio.pending = [noise[u * F * hop : (u + 1) * F * hop]]
        results += session.tick(now[0])
    assert len(results) >= 7 and session.music.features.bad_samples == 104
    assert all(np.isfinite(r.partner).all() for r in results)


def test_beats_sent_over_osc_are_the_engines_beats_and_the_status_tempo(model, lead):
    """A sound card hearing noise (no pulse of its own) and a DJ program sending /music/beat at 120 BPM:
    the engine's beat clock holds those beats, 15 frames apart, and the session's tempo is theirs."""
    now = [0.0]
    engine = StreamEngine(model, Controls(), seed=0)
    handler = InputHandler(clock=lambda: now[0])
    audio = _FakeAudio(24000)
    session = LiveSession(engine, handler, audio=audio, warmup=False, clock=lambda: now[0])
    noise = np.random.default_rng(1).normal(0, 0.05, 24000 * 6).astype(np.float32)
    hop, beat = 24000 // 30, OscMessageBuilder(BEAT_ADDRESS).build().dgram
    for u in range(16):
        for k in range(u * F, (u + 1) * F):  # a frame every 1/30 s, a beat every 15 frames
            now[0] = k / FPS
            if k % 15 == 3:
                handler.handle(beat, ("127.0.0.1", 9100))
            handler.frames.put(LeadFrame(k, k / FPS, lead[k], arrival=now[0]))
        now[0] = (u + 1) * F / FPS
        audio.pending = [noise[u * F * hop : (u + 1) * F * hop]]
        session.tick(now[0])
    assert list(engine.clock.beats)[-4:] == [78, 93, 108, 123] and engine.clock.period == 15.0
    assert session.tempo_bpm() == pytest.approx(120.0) and session.music.beats_heard


# ---- (c) offline and stream agree -----------------------------------------------------------


def test_offline_generate_equals_the_stream_engine_unit_by_unit(model, lead):
    rng = np.random.default_rng(1)
    n = 12 * F
    music = rng.normal(size=(n, 419)).astype(np.float32)
    controls = Controls(lam=0.5, steps=3)
    partner, aligned, _ = generate(model, lead[:n], music, controls, seed=0)
    engine = StreamEngine(model, controls, seed=0)
    streamed = [engine.step(lead[k : k + F], music[k : k + F]) for k in range(0, n, F)]
    np.testing.assert_array_equal(partner, np.concatenate([r.partner for r in streamed]))
    np.testing.assert_array_equal(aligned, np.repeat([r.aligned for r in streamed], F))


def test_offline_generate_equals_the_live_session_fed_frame_by_frame(model, lead):
    n = 10 * F
    partner, _, _ = generate(model, lead[:n], None, Controls(), seed=0)
    session, handler = make_session(model, skip_late=False)
    out = []
    for k in range(0, n, F):
        feed(handler, lead, k, k + F)
        out += session.tick(now=(k + F) / FPS)
    np.testing.assert_array_equal(np.concatenate([r.lead for r in out]), lead[:n])
    np.testing.assert_array_equal(np.concatenate([r.partner for r in out]), partner)


# ---- settings -------------------------------------------------------------------------------


def parse(*argv: str):
    return resolve_settings(build_parser().parse_args(["live", *argv]))


def test_toml_settings_and_flags_override_them(tmp_path):
    cfg = tmp_path / "dany.live.toml"
    cfg.write_text('osc_in = "0.0.0.0:9100"\nlambda = 0.7\nsteps = 6\nquiet = true\naudio = "none"\n')
    args = parse("--config", str(cfg), "--steps", "2")
    assert (args.osc_in, lambdas_from(args), args.steps, args.quiet, args.audio) == (
        "0.0.0.0:9100",
        [0.7],
        2,
        True,
        "none",
    )
    assert parse().osc_in == "127.0.0.1:9010" and parse().osc_out == "127.0.0.1:9011"
    assert controls_from(parse()).lam == 0.5
    cfg.write_text("lambda = [0.2, 0.8]\npartners = 2\n")  # a troupe: one lambda per partner
    args = parse("--config", str(cfg))
    assert (args.partners, lambdas_from(args), controls_from(args).lam) == (2, [0.2, 0.8], 0.2)
    cfg.write_text('lambda = "fast"\n')
    with pytest.raises(UserError, match="lambda"):
        lambdas_from(parse("--config", str(cfg)))
    cfg.write_text("lamda = 0.7\n")
    with pytest.raises(UserError, match="unknown setting lamda"):
        parse("--config", str(cfg))
    cfg.write_text('steps = "many"\n')
    with pytest.raises(UserError, match="steps"):
        parse("--config", str(cfg))
    cfg.write_text("follow_tempo = true\n")
    assert parse("--config", str(cfg)).follow_tempo is True and not parse().follow_tempo
    with pytest.raises(UserError, match="--follow-tempo needs music to follow"):
        run_live(parse("--follow-tempo", "--audio", "none"))


# ---- (a), (d) the real processes on loopback ---------------------------------------------


class Receiver(Collector):
    """A `Collector` read as /partner/joints and /engine/status: (*args, arrival) per message."""

    def _messages(self, partner: bool) -> list[tuple]:
        out = []
        for when, dgram in list(self.got):
            msg = OscMessage(dgram)
            if (msg.address == "/partner/joints") == partner:
                out.append((*msg.params, when))
        return out

    @property
    def partner(self) -> list[tuple]:
        return self._messages(partner=True)

    @property
    def status(self) -> list[tuple]:
        return self._messages(partner=False)

    def wait_for(self, n: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while len(self.partner) < n and time.monotonic() < deadline:
            time.sleep(0.02)


class LiveProcess:
    """`dany live` as a subprocess on loopback, lead-only, with the tiny model."""

    def __init__(self, port_in: int, port_out: int, *extra: str, preexec_fn=None) -> None:
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        cmd = [sys.executable, "-m", "dany", "live", "--osc-in", f"127.0.0.1:{port_in}"]
        cmd += ["--osc-out", f"127.0.0.1:{port_out}", "--audio", "none", "--quiet", *extra]
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True, preexec_fn=preexec_fn
        )
        self.port_in = port_in
        self.lines: list[str] = []
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)
            if "listening on" in line:
                self._ready.set()

    def wait_ready(self) -> LiveProcess:
        if not self._ready.wait(60):
            self.proc.kill()
            pytest.fail(f"dany live did not start: {''.join(self.lines)}")
        return self

    @property
    def output(self) -> str:
        return "".join(self.lines)


@pytest.fixture(scope="module")
def cut_live(tiny_model_path, tmp_path_factory):
    """The process the SIGTERM test cuts; started early so its start-up overlaps the loopback test."""
    rx = Receiver()
    record = tmp_path_factory.mktemp("cut") / "cut.npz"
    live = LiveProcess(free_port(), rx.port, "--checkpoint", str(tiny_model_path), "--record", str(record))
    yield live, rx, record
    live.proc.kill()
    rx.close()


def lead_dgram(frame: int, t: float, joints: np.ndarray) -> bytes:
    return encode_joints(LEAD_ADDRESS, frame, t, joints)


def bad_datagrams(lead: np.ndarray) -> list[bytes]:
    """5 undecodable, 5 NaN frames, 1 with the wrong arity."""
    rng = np.random.default_rng(2)
    junk = [rng.bytes(int(n)) for n in rng.integers(1, 300, 5)]
    nan = lead[0].copy()
    nan[3, 1] = np.nan
    nans = [lead_dgram(10_000 + i, 99.0, nan) for i in range(5)]
    short = OscMessageBuilder(LEAD_ADDRESS)
    short.add_arg(1, "i")
    short.add_arg(0.5, "d")
    return junk + nans + [short.build().dgram]


def test_ctrl_c_stops_a_live_show_started_in_the_background(tiny_model_path, tmp_path):
    """A script's `dany live &` starts with SIGINT ignored; Ctrl-C (SIGINT) still ends the show
    in order, the recording written."""
    record = tmp_path / "bg.npz"

    def ignore_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    live = LiveProcess(
        free_port(),
        free_port(),
        "--checkpoint",
        str(tiny_model_path),
        "--record",
        str(record),
        preexec_fn=ignore_sigint,
    )
    try:
        live.wait_ready()
        live.proc.send_signal(signal.SIGINT)
        assert live.proc.wait(30) == 0, live.output
    finally:
        live.proc.kill()


def test_live_and_replay_processes_on_loopback(tiny_model_path, lead, tmp_path, cut_live):
    port_in, rx = free_port(), Receiver()
    record = tmp_path / "session.npz"
    # `dany replay` in its own process, started now so its imports overlap those of `dany live`;
    # it begins sending once told (a line on stdin), when live listens.
    go = "import sys; from live.cli import build_parser, main; build_parser(); sys.stdin.readline(); "
    go += "sys.exit(main(sys.argv[1:]))"
    replay_args = ["replay", str(TAKE), "--osc-out", f"127.0.0.1:{port_in}", "--duration", "2", "--quiet"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    replay = subprocess.Popen(
        [sys.executable, "-c", go, *replay_args], cwd=ROOT, env=env, stdin=subprocess.PIPE, text=True
    )
    # lagged, so every unit's frames go out in their slots (forecasting, the opening unit's are late)
    live = LiveProcess(
        port_in, rx.port, "--checkpoint", str(tiny_model_path), "--record", str(record), "--no-forecast"
    )
    try:
        live.wait_ready()
        replay.stdin.write("go\n")
        replay.stdin.close()
        rx.wait_for(1, 30)  # the lead is streaming: now disturb it
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for dgram in bad_datagrams(lead):
                s.sendto(dgram, ("127.0.0.1", port_in))
        assert replay.wait(30) == 0
        sent = 60  # 2 s at 30 fps
        expected = -(-sent // F) * F  # the last unit completed by holding the lead's last pose
        rx.wait_for(expected, 10)
        time.sleep(1.5)  # the lead rests: the partner keeps going, waiting
        live.proc.send_signal(signal.SIGINT)  # Ctrl-C
        assert live.proc.wait(30) == 0, live.output
    finally:
        live.proc.kill()
        replay.kill()
        rx.close()

    check_sent_stream(rx)
    # the partner's frames on the lead's 30 Hz slots; a sender starved of CPU may drop one it
    # finds late (it never sends it after its slot), so a few of the first 48 may be missing
    slots = np.array([p[1] for p in rx.partner if p[1] < 48 / FPS - 1e-6]) * FPS
    np.testing.assert_allclose(slots, np.round(slots), atol=1e-7)
    assert len(slots) >= 44, slots
    before = [s for s in rx.status if s[0] == -1]  # before the lead came: a waiting status a second
    assert all(s[5] == "waiting" for s in before)
    status = [s for s in rx.status if s[0] != -1]
    units = [s[0] for s in status]
    assert units == list(range(len(units))), [s[0::5] for s in status]  # one per unit, waiting too
    modes_sent = [s[5] for s in status]
    assert "waiting" not in modes_sent[: expected // F] and set(modes_sent[expected // F :]) == {"waiting"}
    assert rx.status[-1][4] == 11  # dropped inputs, as reported in /engine/status
    # alive while the lead rests: frames at the model rate and a waiting status or more a second
    arrivals = np.array([p[-1] for p in rx.partner])
    assert (arrivals > arrivals[-1] - 1.0).sum() >= 25

    take = load_take(record)
    with np.load(record) as f:
        held, modes, stats = f["held"], list(f["unit_mode"]), json.loads(str(f["stats_json"]))
    assert len(take) > expected and int((~held).sum()) == sent  # the rest is recorded, held
    np.testing.assert_allclose(take.lead[:sent], lead[:sent], atol=1e-6)
    assert take.aligned is not None and 0 < take.aligned[:expected].mean() < 1
    # A starved CPU may make the engine skip a unit; its frames are still sent (held).
    assert set(modes[: expected // F]) <= {"full", "fewer-steps", "skipped"}
    assert set(modes[expected // F :]) == {"waiting"}
    assert stats["rejected"] == {"undecodable": 5, "non_finite": 5, "arity": 1}
    matched, same = sent_as_recorded(rx, record)
    # the lead's units went out as recorded; the last one, completed when the lead had been
    # silent for max_gap, was past its slots (held frames bridged them) and seams fade jumps
    assert matched >= expected - 2 * F and same >= matched - F, (matched, same)


def check_sent_stream(rx: Receiver) -> None:
    """Partner frames in order, none twice, their time never going back."""
    frames = [p[0] for p in rx.partner]
    times = [p[1] for p in rx.partner]
    assert np.all(np.diff(frames) > 0), "partner frames repeated or out of order"
    assert np.all(np.diff(times) > 0), "the partner's time went back"


def sent_as_recorded(rx: Receiver, record: Path) -> tuple[int, int]:
    """(frames of the lead's units that went out, how many of them exactly as recorded)."""
    with np.load(record) as f:
        times, partner = f["time"], f["partner"]
        lead_frames = np.repeat(f["unit_mode"] != "waiting", F)
    sent = {round(p[1], 9): np.array(p[2:74], dtype=np.float32).reshape(24, 3) for p in rx.partner}
    matched = same = 0
    for t, pose, is_lead in zip(times, partner, lead_frames, strict=True):
        got = sent.get(round(float(t), 9))
        if got is None or not is_lead:
            continue
        matched += 1
        same += int(np.array_equal(got, pose))
    return matched, same


def test_sigterm_flushes_the_recording_with_everything_so_far(lead, cut_live):
    live, rx, record = cut_live
    live.wait_ready()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        start = time.monotonic()
        for k in range(len(lead)):
            time.sleep(max(0.0, start + k / FPS - time.monotonic()))
            s.sendto(lead_dgram(k, k / FPS, lead[k]), ("127.0.0.1", live.port_in))
            if len(rx.partner) >= 2 * F:
                break  # mid-stream, mid-unit most likely
        live.proc.send_signal(signal.SIGTERM)
        assert live.proc.wait(30) == 0, live.output
    with np.load(record) as f:
        partner, held = f["partner"], f["held"]
    # The unit in progress was completed (holding the lead's last pose) and recorded.
    assert len(partner) % F == 0 and len(rx.partner) >= 2 * F
    assert int((~held).sum()) <= k + 1
    check_sent_stream(rx)
    matched, same = sent_as_recorded(rx, record)
    # what went out is what was recorded: a whole unit at least bit for bit (a unit the sender
    # found late on a loaded machine goes out bridged, and the next one faded in from the bridge)
    assert matched >= 2 * F and same >= F, (matched, same)


def test_live_view_draws_in_its_own_process_and_the_engine_goes_on(tiny_model_path, lead):
    """--view: the window in a spawned process of its own; the session runs, ends and says so."""
    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run not installed (apt-get install xvfb)")
    rx = Receiver()
    port_in = free_port()
    cmd = [sys.executable, "-m", "dany", "live", "--osc-in", f"127.0.0.1:{port_in}", "--osc-out"]
    cmd += [f"127.0.0.1:{rx.port}", "--audio", "none", "--quiet", "--view", "--duration", "6"]
    cmd += ["--checkpoint", str(tiny_model_path), "--partners", "2"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(["xvfb-run", "-a", *cmd], cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            time.sleep(4.0)  # the engine's warm-up and the window process's start
            for k in range(48):
                tx.sendto(encode_joints("/lead/joints", k, 1000.0 + k / FPS, lead[k]), ("127.0.0.1", port_in))
                time.sleep(1 / FPS)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
        rx.close()
    assert proc.returncode == 0, err
    assert "2 partners" in err and "Traceback" not in err
    addresses = {OscMessage(d).address for _, d in rx.got}
    assert {"/partner/joints", "/partner/1/joints", "/engine/status"} <= addresses


def test_live_view_without_a_display_is_one_line(tiny_model_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    cmd = [sys.executable, "-m", "dany", "live", "--osc-in", f"127.0.0.1:{free_port()}", "--audio", "none"]
    cmd += ["--quiet", "--view", "--duration", "20", "--checkpoint", str(tiny_model_path)]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "dany live: error: cannot open a window" in done.stderr and "Traceback" not in done.stderr


# ---- following the tempo live (--follow-tempo) ----------------------------------------------


def _dance_to_osc_beats(model, lead, n, beat_frames, follow, tmp_path=None):
    """A session fed frame by frame at 30 Hz, a sound card hearing noise and a beat clock over OSC."""
    now = [0.0]
    engine = StreamEngine(model, Controls(), seed=0)
    handler = InputHandler(clock=lambda: now[0])
    audio = _FakeAudio(24000)
    recorder = Recorder(tmp_path / "tempo.npz", FPS).start() if tmp_path is not None else None
    session = LiveSession(
        engine,
        handler,
        audio=audio,
        recorder=recorder,
        warmup=False,
        clock=lambda: now[0],
        follow_tempo=follow,
    )
    noise = np.random.default_rng(3).normal(0, 0.05, n * 800 + 800).astype(np.float32)
    beat, out, paces = OscMessageBuilder(BEAT_ADDRESS).build().dgram, [], []
    for k in range(n):
        now[0] = k / FPS
        if k in beat_frames:
            handler.handle(beat, ("127.0.0.1", 9100))
        handler.frames.put(LeadFrame(k, k / FPS, lead[k], arrival=now[0]))
        audio.pending.append(noise[k * 800 : (k + 1) * 800])
        out += session.tick(now[0])
        paces.append(session.pace)
    out += session.finish()
    if recorder is not None:
        recorder.close()
    return out, np.array(paces)


def test_following_a_steady_beat_clock_changes_nothing(model, lead):
    n, beats = 24 * F, set(range(5, 24 * F, 16))
    followed, paces = _dance_to_osc_beats(model, lead, n, beats, True)
    plain, _ = _dance_to_osc_beats(model, lead, n, beats, False)
    assert (paces == 1.0).all()
    np.testing.assert_array_equal(
        np.concatenate([r.partner for r in followed]), np.concatenate([r.partner for r in plain])
    )


def test_the_partner_follows_a_beat_clock_that_speeds_up_and_records_on_the_rooms_frames(
    model, lead, tmp_path
):
    """OSC beats at 112.5 BPM, 1.25x faster from 12 s: within 2 s the clock runs at 1.25 (units of 6-7
    of the room's frames, sent 1/37.5 s apart), and the recording holds the room's frames 1/30 s
    apart, its lead the lead that came."""
    n, change = 20 * 30, 12 * 30
    beats = {*range(5, change, 16), *(int(round(x)) for x in np.arange(change + 1, 20 * 30, 12.8))}
    lead = np.concatenate([lead, lead[::-1]])  # the take danced forwards and backwards: 20 s
    out, paces = _dance_to_osc_beats(model, lead, n, beats, True, tmp_path)
    assert (paces[:change] == 1.0).all()
    assert paces[change + 2 * 30 :].min() > 1.2 and paces[-1] == pytest.approx(1.25, abs=0.01)
    late = [r for r in out if r.times is not None and r.times[0] > 16.0 and r.mode != "waiting"]
    assert late and all(1 / (FPS * np.diff(r.times)) == pytest.approx(1.25, abs=0.015) for r in late)
    data = np.load(tmp_path / "tempo.npz")
    assert np.diff(data["time"]) == pytest.approx(1 / FPS, abs=1e-9)
    assert abs(len(data["lead"]) - n) <= 2 * F
    frames = np.round(data["time"] * FPS).astype(int)
    inside = frames < n
    # the lead that came, resampled onto the clock and back (both linear: within a few mm but where the
    # capture itself jumps between frames)
    error = np.linalg.norm(data["lead"][inside] - lead[frames[inside]], axis=-1).mean(axis=-1)
    assert np.median(error) < 0.005 and np.percentile(error, 95) < 0.02


def test_a_tempo_clock_that_fails_keeps_its_rate_and_the_dance_goes_on(model, lead):
    now = [0.0]
    handler = InputHandler(clock=lambda: now[0])
    session = LiveSession(
        StreamEngine(model, Controls(), seed=0),
        handler,
        audio=_FakeAudio(24000),
        warmup=False,
        clock=lambda: now[0],
        follow_tempo=True,
    )

    def broken(_lead_time):
        raise RuntimeError("a broken beat source")

    session.music.pace = broken
    out = []
    for k in range(6 * F):
        now[0] = k / FPS
        handler.frames.put(LeadFrame(k, k / FPS, lead[k], arrival=now[0]))
        out += session.tick(now[0])
    assert len(out) >= 5 and session.pace == 1.0 and session.stats.errors >= 5
    assert all(np.isfinite(r.partner).all() for r in out)


def test_following_a_files_beats_goes_on_when_no_audio_comes():
    """A music file's beats rule the clock; a pull with no new audio (the file ended, a rest) hears
    nothing new and the clock keeps its rate (this once stopped the engine thread)."""

    class FileSource(_FakeAudio):
        loop = False

        def __init__(self) -> None:
            super().__init__(24000)
            self.samples = render_percussion(np.arange(0.3, 20.0, 0.5), 20.0, 24000).astype(np.float32)

    source = FileSource()
    aligner = MusicAligner(source, FPS, F, follow_tempo=True)
    hop = 24000 // 30
    for u in range(60):
        source.pending = [source.samples[u * F * hop : (u + 1) * F * hop]]
        aligner.pace()
        aligner.units(1)
    assert aligner.rate == 1.0
    assert aligner.units(1).shape == (1, F, 419) and aligner.pace() == 1.0  # nothing came


def test_a_tempo_step_is_heard_again_at_the_clocks_rate_once_it_settles():
    """Following OSC beats that step 1.25x faster, the features hear what came since the step again
    at the clock's new rate once it settles (`features.retime`), as offline `ModelTime.music`: the
    onsets their tempogram reads then lie 1/1.25 of a room frame apart from the step on, where the
    clock easing in had heard them 1/1.0-1/1.2 apart."""
    from dany.live.osc_in import BeatBox

    fps, hop, change = 30, 800, 10.0
    sent = np.concatenate([np.arange(0.2, change, 60 / 110), change + 48 / 110 * np.arange(0, 20)])
    sent = np.unique(sent[sent < 16.0])
    audio = render_percussion(sent, 16.0, 24000).astype(np.float32)
    source, beats, now = _FakeAudio(24000), BeatBox(), [0.0]
    aligner = MusicAligner(source, FPS, F, beats=beats, clock=lambda: now[0], follow_tempo=True)
    paces = []
    for u in range(int(15.5 * fps) // F):
        start, now[0] = u * F / fps, (u + 1) * F / fps
        for t in sent[(sent >= start) & (sent < now[0])]:
            beats.put(t)
        source.pending = [audio[u * F * hop : (u + 1) * F * hop]]
        paces.append(aligner.pace())
        aligner.units(1)
    assert paces[-1] == pytest.approx(1.25, abs=0.03)
    rooms = aligner.features.onset_rooms
    since_step = rooms[rooms > change * fps + 2]
    assert len(since_step) > 100 and np.diff(since_step) == pytest.approx(1 / paces[-1], abs=0.02)


def test_following_a_sound_card_the_clock_speeds_up_within_a_few_seconds_of_a_tempo_step():
    """Percussion heard on a sound card (no OSC beats, no file) at 110 BPM, 1.25x faster from 16 s:
    the clock stays at 1 before the step and runs over 1.15x from 3 s after it to the end (the clock
    reading the tracker's tempo; on the tracker's beat gaps alone it passes 1.15 only about 4 s after
    the step, and 8 s while the tracker read the features' 12.8 s tempogram, centred 6.4 s back)."""
    change, seconds = 16.0, 30.0
    before = np.arange(0.5, change, 60 / 110)
    after = before[-1] + np.arange(1, 80) * 60 / 137.5
    audio = render_percussion(np.concatenate([before, after[after < seconds]]), seconds, 24000)
    source, now = _FakeAudio(24000), [0.0]
    aligner = MusicAligner(source, FPS, F, clock=lambda: now[0], follow_tempo=True)
    hop, taken, times, paces = 24000 // 30, 0, [], []
    while taken < len(audio) - 2 * F * hop:
        n = int(round(F * hop / aligner.rate))  # the room's audio one unit on the clock takes
        source.pending = [audio[taken : taken + n]]
        taken += n
        now[0] = taken / 24000
        times.append(now[0])
        paces.append(aligner.pace())
        aligner.units(1)
    times, paces = np.array(times), np.array(paces)
    assert (paces[times < change] == 1.0).all()
    assert paces[times > change + 3.0].min() > 1.15


def test_a_pass_of_the_engine_thread_that_fails_is_counted_and_the_thread_goes_on(model):
    session, handler = make_session(model)
    calls = []

    def failing_tick(now=None):
        calls.append(now)
        if len(calls) <= 2:
            raise RuntimeError("a bug in the wiring")
        return []

    session.tick = failing_tick
    session.start()
    deadline = time.monotonic() + 10.0
    while len(calls) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert session.running and session.stats.errors == 2
    session.stop()


def test_live_follow_tempo_on_loopback_sends_faster_frames_and_records_the_rooms(
    tiny_model_path, lead, tmp_path
):
    """`dany live --follow-tempo --music FILE` as a process: beats over OSC at 150 BPM, 1.25x faster
    from 5 s; after the change the partner's frames go out about 37.5 a second (each at its time), the
    session runs to its end, and the recording holds the room's frames 1/30 s apart."""
    import soundfile

    music, record, rx = tmp_path / "beat.wav", tmp_path / "tempo.npz", Receiver()
    beats = np.concatenate([np.arange(0.2, 5.0, 0.4), 4.6 + 0.32 * np.arange(1, 20)])
    soundfile.write(music, render_percussion(beats, 11.0, 24000), 24000)
    port_in = free_port()
    live = LiveProcess(
        port_in,
        rx.port,
        "--checkpoint",
        str(tiny_model_path),
        "--music",
        str(music),
        "--follow-tempo",
        "--record",
        str(record),
    )
    lead = np.concatenate([lead, lead[::-1]])
    beat = OscMessageBuilder(BEAT_ADDRESS).build().dgram
    try:
        live.wait_ready()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            start, b = time.monotonic(), 0
            for k in range(int(9.5 * FPS)):
                t = k / FPS
                while b < len(beats) and beats[b] <= t:
                    s.sendto(beat, ("127.0.0.1", port_in))
                    b += 1
                time.sleep(max(0.0, start + t - time.monotonic()))
                s.sendto(lead_dgram(k, t, lead[k]), ("127.0.0.1", port_in))
        time.sleep(1.0)
        live.proc.send_signal(signal.SIGINT)
        assert live.proc.wait(30) == 0, live.output
    finally:
        live.proc.kill()
        rx.close()
    assert "engine thread" not in live.output, live.output
    check_sent_stream(rx)
    times = np.array([p[1] for p in rx.partner])
    late = times[(times > 7.5) & (times < 9.0)]
    assert 1 / np.median(np.diff(late)) == pytest.approx(37.5, abs=1.5)
    early = times[(times > 1.0) & (times < 4.5)]
    assert 1 / np.median(np.diff(early)) == pytest.approx(30.0, abs=0.1)
    with np.load(record) as f:
        assert np.diff(f["time"]) == pytest.approx(1 / FPS, abs=1e-9)
