"""The live session: lead frames and audio in, the engine on its own thread, partner out.

Threads (docs/design.md, "Live threads"):

- OSC receive (`OscReceiver`) and the audio callback only copy into bounded queues.
- The engine thread (`LiveSession`) owns everything else and is the only one using
  torch: it drains the lead queue into a `LeadStream` (resampling by timestamp),
  assembles units, takes the unit's music features, runs `StreamEngine.step`, and hands
  the unit to the paced `PartnerSender`, the `Recorder` and any observers (the viewer).
- The sender thread paces frames out at the model rate; the viewer draws on the main thread.

Music alignment. The lead and the sound card have different clocks and no shared time
stamp, so the two are aligned by arrival: when a lead unit completes (its last frame
has just arrived), the audio captured so far is run through the streaming features and
the unit gets the newest 8 feature frames, i.e. the last 8/fps s of audio, the span the
unit was danced in (give or take the capture latencies). When n units complete at once,
they get the newest n*8 frames, in order. A unit for which no new audio arrived at all
(the music file ended, the device stalled) gets the features of silence rather than a
repeat of stale ones. A music file's beats are known before the dance: its beat column
is librosa's offline beats of the file (as `dany generate --music` has them), by the
frame's place in the file (and the status tempo is theirs); a sound card's is the streaming
tracker's. Beats sent over OSC (`/music/beat`, from a DJ program, a beat clock or a tap)
replace either while they come (the newest within `HEARD_BEATS_HOLD_S`): each marks the
feature frame it arrived in, the others none, and the status's tempo is theirs.

Falling behind. The engine's `deadline_ms` is one unit, so after a unit computed too
slowly it runs fewer steps. If units still pile up (more than one complete unit waiting),
those that could not be computed before their last frame is due (by the sender's
schedule; all but the newest before there is one) are skipped: the partner holds its
last pose for them, their status says "skipped", and the rest are computed, so the
stream never stalls and spare compute is not thrown away. A unit whose step
raises is held the same way ("error"), logged and counted; the session goes on.

Forecasting (`StreamEngine(forecast=True)`, `dany live --forecast`). When lead unit k
completes, the engine makes the partner of unit k+1 from the lead's forecast codes: it
goes to the sender at once, numbered and timed as unit k+1, so it plays while the lead
dances k+1. The first unit after a start or a reset is also made the lagged way (late:
the sender drops what is past). The recorder gets a forecast unit when the real lead of
its span has arrived (with that lead), or at the end with the lead carried on from its
last pose (held); observers (the viewer) see it at once, with the lead unit it was
forecast from. A unit that was forecast is never sent again: when it comes up skipped
it is only recorded.

Following the tempo (`follow_tempo`, `dany live --follow-tempo`; docs/design.md, Tempo). The lead
stream times its model frames on the model clock: where a unit ends it asks `MusicAligner.pace`
for the next unit's rate (the audio heard so far, the beats at their room frames, the offline
rule of runtime/tempo.py), so a unit spans 6.4-10 of the room's frames; the music is heard on the
clock (`Varispeed`), the engine runs unchanged, the sender sends the frames at their own times,
and the recorder gets them back on the room's frames (`RoomFrames`).

When the lead stops sending, `LeadStream.poll` ends the segment: the unit in progress is
completed by holding the lead's last pose and computed; then, while the lead rests,
"waiting" units keep the partner going at the model rate, settling into a stand
(`live/idle.py`), and before the lead has ever come a "waiting" status goes out once a
second, so a receiver can tell a pause from a dead engine. The lead's units after a rest
are numbered after the waiting ones.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from dany.engine.music.features import MusicConfig, StreamingMusicFeatures
from dany.engine.music.layout import BEAT, SAMPLE_RATE, TEMPOGRAM_FRAMES
from dany.engine.runtime.controls import LIVE_KNOBS
from dany.engine.runtime.stream import StreamEngine
from dany.engine.runtime.tempo import RoomFrames, TempoFollower, Varispeed
from dany.engine.runtime.unit import Member, UnitResult
from dany.live.idle import IdleFiller
from dany.live.lead_stream import LeadStream, LeadUnit, ModelFrame, Notice, UnitAssembler
from dany.live.osc_in import BeatBox, Control, InputHandler
from dany.live.osc_out import PartnerSender
from dany.live.recorder import Recorder

log = logging.getLogger("dany.live")

POLL_S = 0.02  # engine thread wake-up without frames: stop detection and controls
LOGGED_ERRORS = 3  # unit errors logged with a traceback; later ones are only counted
REBASE_NOTICES = ("sender_restart", "sender_switch", "time_shift")  # the lead's time base changed


HEARD_BEATS_HOLD_S = 2.5  # OSC beats rule the beat column while the newest came this recently (24 BPM)
KNOWN_TEMPO_S = 8.0  # a file's tempo on the status line: of its beats over the last this long


class MusicAligner:
    """Audio from a ring buffer -> 24 kHz -> streaming features -> per-unit blocks (see module doc).

    `beats`: beats heard over OSC (`BeatBox`, arrival times on `clock`), which replace the
    beat column while they come.

    `follow_tempo`: the models hear the music on the model clock (runtime/tempo.py): the audio
    goes through a `Varispeed` at the rate of the unit in progress, each feature row knows the
    span of the room's audio it came from, the beats (of whichever source rules the beat column)
    are heard at their room frames by a `TempoFollower`, and `pace` gives the lead stream the
    next unit's rate; once the clock settles at a new tempo, the features hear what came since
    the tempo moved again at it (`StreamingMusicFeatures.retime`, as offline `ModelTime.music`).
    Without it the rate stays 1 and the audio passes as it is.
    """

    def __init__(
        self,
        source,
        fps: float,
        unit_frames: int,
        history_units: int = 8,
        *,
        beats: BeatBox | None = None,
        clock: Callable[[], float] = time.monotonic,
        follow_tempo: bool = False,
    ) -> None:
        self.source = source
        self.beats, self.clock = beats, clock
        self._heard: collections.deque[float] = collections.deque(maxlen=9)  # the newest OSC beats
        self.config = MusicConfig(sample_rate=SAMPLE_RATE, fps=int(round(fps)))
        self.unit_frames = unit_frames
        self.features = StreamingMusicFeatures(self.config)
        self._resampler = None
        if int(source.sample_rate) != SAMPLE_RATE:
            import soxr

            self._resampler = soxr.ResampleStream(int(source.sample_rate), SAMPLE_RATE, 1, dtype="float32")
        silence = StreamingMusicFeatures(self.config).push(np.zeros(unit_frames * self.config.hop))
        self.silence = silence[-1]  # (419,)
        self._known = self._file_beats(source)
        self._capacity = history_units * unit_frames
        self._history = np.repeat(self.silence[None], self._capacity, axis=0)
        self.varispeed = Varispeed()
        self.follower = TempoFollower() if follow_tempo else None
        self.rate = 1.0  # the model clock's rate for the unit in progress (1 unless following)
        # Following a live input, its beats are tracked on the room's audio as well: heard on the
        # clock, a tracker would hear its own rate (1.25x faster music slowed back to where it began).
        self._room_features = (
            StreamingMusicFeatures(self.config) if follow_tempo and self._known is None else None
        )
        self._tracked: collections.deque[int] = collections.deque(maxlen=64)  # their room frames
        self._fresh = 0  # feature rows pulled since `units` last gave any
        self.silent_units = 0  # units that got silence because no audio had arrived
        self.silent_units_last = False  # the last units given were silence

    def _file_beats(self, source) -> tuple[np.ndarray, bool] | None:
        """A music file's beats (frame -> beat? over one play of the file, and whether it loops):
        known before the dance, as offline (takemusic.recording_features); None for a live input."""
        samples = getattr(source, "samples", None)
        if samples is None or not len(samples):
            return None
        import soxr

        from dany.engine.music.takemusic import known_beats

        if int(source.sample_rate) != SAMPLE_RATE:  # the rate offline generation tracks them at
            samples = soxr.resample(samples, int(source.sample_rate), SAMPLE_RATE, quality="HQ")
        return known_beats(samples, self.config), bool(getattr(source, "loop", False))

    def _pull(self) -> int:
        """Analyse all audio captured since the last call; the number of new feature frames."""
        samples = self.source.read_available()
        if self._resampler is not None and len(samples):
            samples = self._resampler.resample_chunk(samples)
        tracked = np.zeros(0)
        if self._room_features is not None and len(samples):  # a live input's beats, at the room's pace
            heard = self._room_features.push(samples)
            tracked = self._room_features.frames_out - len(heard) + np.flatnonzero(heard[:, BEAT] > 0.5)
            self._tracked.extend(tracked.tolist())
        if len(samples):
            samples = self.varispeed.push(samples, self.rate)
        rows = (
            self.features.push(samples) if len(samples) else np.zeros((0, self.silence.shape[0]), np.float32)
        )
        out = self.features.frames_out
        spans = self.room_frames(np.arange(out - len(rows), out + 1))  # each row's span of the room's frames
        if len(rows) and self._known is not None:
            rows[:, BEAT] = self._beats_in(spans[:-1], spans[1:], self._known_at)
        elif len(rows) and self._room_features is not None:  # the beats moved onto the clock, as offline
            rows[:, BEAT] = self._beats_in(spans[:-1], spans[1:], lambda at: np.isin(at, self._tracked))
        if self.beats is not None:
            self._stamp_heard(rows)
        if self.follower is not None:
            self._hear(rows, spans, tracked)
            self.features.heard_at(spans[:-1])  # what `retime` reads the onsets again by
        self._append(rows)
        self._fresh += len(rows)
        return len(rows)

    def room_frames(self, rows: np.ndarray) -> np.ndarray:
        """The room's frame (of the audio taken, fractional) where each feature row (model frame) begins;
        rows not heard yet at the rate of the unit in progress."""
        hop = float(self.config.hop)
        rows = np.asarray(rows, dtype=np.float64)
        done = float(self.varispeed.model_out)
        heard = self.varispeed.room_at(np.minimum(rows * hop, done)) / hop
        return heard + np.maximum(rows * hop - done, 0.0) / hop / self.rate

    @property
    def room_now(self) -> float:
        """The room's frame the audio taken so far has reached."""
        return self.varispeed.room_in / float(self.config.hop)

    def pace(self, _lead_time: float | None = None) -> float:
        """The lead stream's pace (a unit ends): the audio so far heard at the ending unit's rate, then
        the next unit's rate from the beats heard by now (1 when not following)."""
        self._pull()
        if self.follower is not None:
            self.rate = self.follower.next_rate(
                self.room_now, self.config.fps, self.unit_frames, self._tracked_interval()
            )
            if self.follower.retime is not None:  # settled at a new tempo: hear since it began again
                self.features.retime(*self.follower.retime)
        return self.rate

    def _stamp_heard(self, rows: np.ndarray) -> None:
        """While OSC beats come, the new rows' beat column is theirs: each beat heard since the last
        pull marks the row of the instant it arrived (the rows are the audio up to now)."""
        heard = self.beats.drain()
        if heard and self._heard and heard[0] - self._heard[-1] > HEARD_BEATS_HOLD_S:
            self._heard.clear()  # they stopped and came back: the tempo is the new ones'
        self._heard.extend(heard)
        now = self.clock()
        if not len(rows) or now - self.beats.last > HEARD_BEATS_HOLD_S:
            return
        fps = self.config.fps * self.rate  # rows a second of the room's time
        start = now - len(rows) / fps
        rows[:, BEAT] = 0.0
        for t in heard:  # all heard after the previous pull: a late one goes in the first row
            rows[min(max(int((t - start) * fps + 1e-6), 0), len(rows) - 1), BEAT] = 1.0

    @property
    def beats_heard(self) -> bool:
        """True while OSC beats come (they rule the beat column and the tempo)."""
        return self.beats is not None and self.clock() - self.beats.last <= HEARD_BEATS_HOLD_S

    @property
    def tempo_bpm(self) -> float:
        """The tempo the partner follows: of the OSC beats while they come, else of a file's beats
        over the last KNOWN_TEMPO_S, else the streaming tracker's."""
        if self.beats_heard:
            gaps = np.diff(np.asarray(self._heard))
            gaps = gaps[gaps > 0]
            if len(gaps):
                return float(60.0 / np.median(gaps))
        if self._known is not None:
            known, loop = self._known
            now = int(self.room_now)
            at = now % len(known) if loop else now
            recent = np.flatnonzero(known[max(0, at - int(KNOWN_TEMPO_S * self.config.fps)) : at])
            if len(recent) >= 3:
                return float(60.0 * self.config.fps / np.median(np.diff(recent)))
        return (self.features if self._room_features is None else self._room_features).tempo_bpm

    def beats_ahead(self, n: int) -> list[np.ndarray | None]:
        """For each of the n units `units` just gave, oldest first, the beat column (8,) of the
        unit after it where it is known already: a music file's beats (None for a live input,
        while OSC beats rule, or when no audio came)."""
        if self._known is None or self.beats_heard or self.silent_units_last:
            return [None] * n
        f = self.unit_frames
        out = []
        for i in range(n):
            spans = self.room_frames(self.features.frames_out - (n - 1 - i) * f + np.arange(f + 1))
            out.append(self._beats_in(spans[:-1], spans[1:], self._known_at))
        return out

    def _known_at(self, at: np.ndarray) -> np.ndarray:
        """Whether a music file has a beat at the room's frames `at` of the play (its loops, if it
        loops; no beat past its end), (n,) bool."""
        known, loop = self._known
        at = np.asarray(at, dtype=np.int64)
        if loop:
            return known[at % len(known)]
        return np.where(at < len(known), known[np.minimum(at, len(known) - 1)], False)

    @staticmethod
    def _beats_in(
        starts: np.ndarray, ends: np.ndarray, is_beat: Callable[[np.ndarray], np.ndarray]
    ) -> np.ndarray:
        """The beat column (float32, 1: a beat) of rows spanning the room's frames [start, end): a beat
        where any whole frame in the span `is_beat` (a frame to a row at the room's pace)."""
        lo = np.ceil(np.asarray(starts) - 1e-9).astype(np.int64)
        hi = np.maximum(np.ceil(np.asarray(ends) - 1e-9).astype(np.int64), lo)
        col = np.zeros(len(lo), np.float32)
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            col[i] = float(np.any(is_beat(np.arange(a, b))))
        return col

    def _tracked_interval(self) -> float | None:
        """The live input's beat interval now (room frames) as its tracker follows it, where the
        follower hears that tracker's beats: their gaps show a new tempo only beats after the tracker
        has heard it (a 1.25x step: the clock half-way 3.7 s after it on the gaps, 1.6 s on this)."""
        if not self._follows_tracker:
            return None
        bpm = self._room_features.tempo_bpm
        return 60.0 * self.config.fps / bpm if math.isfinite(bpm) and bpm > 0 else None

    @property
    def _follows_tracker(self) -> bool:
        """Whether the tempo follower hears the live input's own tracked beats now: no OSC beats, no
        file, and the tracker has heard a whole tempogram (before that its beats are not yet the
        music's: on Vibe Ace its first beats come 1.2x too fast, and the clock took them as the
        piece's tempo)."""
        return (
            not self.beats_heard
            and self._known is None
            and self._room_features is not None
            and self._room_features.frames_out >= TEMPOGRAM_FRAMES
        )

    def _hear(self, rows: np.ndarray, spans: np.ndarray, tracked: np.ndarray) -> None:
        """The tempo follower hears the new beats at their room frames: OSC beats where they rule (the
        rows they marked), else a file's or the live input's own."""
        if self.beats_heard:
            self.follower.hear(spans[:-1][rows[:, BEAT] > 0.5])
        elif self._known is not None:
            at = np.arange(int(np.ceil(spans[0] - 1e-9)), int(np.ceil(spans[-1] - 1e-9)))
            self.follower.hear(at[self._known_at(at)])
        elif self._follows_tracker:
            self.follower.hear(tracked)

    def _append(self, rows: np.ndarray) -> None:
        self._history = np.concatenate([self._history, rows])[-self._capacity :]

    def units(self, n: int) -> np.ndarray:
        """Music (n, 8, 419) for the n units that just completed, oldest first."""
        f = self.unit_frames
        self._pull()
        self.silent_units_last, self._fresh = self._fresh == 0, 0
        if self.silent_units_last:
            self.silent_units += n
            self._append(np.repeat(self.silence[None], n * f, axis=0))
        need = n * f
        block = self._history[-need:]
        if len(block) < need:  # more units at once than the history holds: silence in front
            block = np.concatenate([np.repeat(self.silence[None], need - len(block), axis=0), block])
        return block.reshape(n, f, -1).astype(np.float32)


@dataclass
class SessionStats:
    """Counters of the engine thread; read from other threads for status lines (plain ints)."""

    units: int = 0
    aligned: int = 0
    skipped: int = 0
    errors: int = 0
    resets: int = 0
    control_errors: int = 0
    notices: collections.Counter = field(default_factory=collections.Counter)
    last_notice: str = ""
    compute_ms: collections.deque = field(default_factory=lambda: collections.deque(maxlen=256))

    def median_compute_ms(self) -> float:
        """Median compute time of the recent computed units (0 when none)."""
        recent = list(self.compute_ms)
        return float(np.median(recent)) if recent else 0.0


class LiveSession:
    """The engine thread: lead queue -> units -> StreamEngine -> sender, recorder, observers."""

    def __init__(
        self,
        engine: StreamEngine,
        inputs: InputHandler,
        *,
        sender: PartnerSender | None = None,
        audio=None,
        recorder: Recorder | None = None,
        observers: Sequence[Callable[[UnitResult], None]] = (),
        max_gap: float = 0.5,
        skip_late: bool = True,
        warmup: bool = True,
        clock: Callable[[], float] = time.monotonic,
        follow_tempo: bool = False,
    ) -> None:
        if follow_tempo and audio is None:
            raise ValueError("following the tempo needs music (a file or a sound card)")
        self.engine = engine
        self.inputs = inputs
        self.sender = sender
        self.recorder = recorder
        self.observers = list(observers)
        self.skip_late = skip_late
        self.warmup = warmup
        self.clock = clock
        cfg = engine.cfg
        self.unit_frames = cfg.unit_frames
        self.assembler = UnitAssembler(cfg.unit_frames)
        self.music = (
            MusicAligner(
                audio, cfg.fps, cfg.unit_frames, beats=inputs.beats, clock=clock, follow_tempo=follow_tempo
            )
            if audio is not None
            else None
        )
        self.stream = LeadStream(
            cfg.fps, cfg.unit_frames, max_gap=max_gap, pace=self._pace if follow_tempo else None
        )
        # on the model clock the lead's units are 6-10 of the room's frames: recorded on the room's
        self._room = RoomFrames(cfg.fps) if follow_tempo else None
        self.stats = SessionStats()
        self.last: UnitResult | None = None  # the newest unit, for whoever wants a look
        self._last_partners: list[np.ndarray] | None = None  # each partner's last (24, 3), held when skipped
        self.idle = IdleFiller(cfg.fps, cfg.unit_frames)  # "waiting" units while the lead rests
        self._shift = 0  # lead-stream unit number -> the number sent (waiting units came between)
        self._last_number = -1  # the highest unit number given to a lead or waiting unit so far
        self._ahead: UnitResult | None = None  # forecasting: the unit sent ahead, not yet recorded
        self._now = 0.0  # the time of the current tick
        self._arrival: dict[int, float] = {}  # lead-stream unit number -> arrival of its last frame
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.ready = threading.Event()  # set once the engine is warm and frames are taken

    # ---- thread ---------------------------------------------------------------------------
    def start(self) -> LiveSession:
        """Start the engine thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="engine", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Finish the unit in progress, stop the engine thread and write the last stats."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    @property
    def running(self) -> bool:
        """True while the engine thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        try:
            if self.warmup:
                self._warm_up()
            self.ready.set()
            while not self._stop.is_set():
                self.inputs.frames.wait(POLL_S)
                try:
                    self.tick()
                except Exception:  # tick guards each unit; this is a bug in the wiring, and the show goes on
                    self._failed("the engine thread's pass failed; it goes on")
        except Exception:
            log.exception("engine thread failed")
        finally:
            self.ready.set()
            self.finish()

    def _warm_up(self) -> None:
        """The traced engine's graphs, then one throw-away unit, so that no real unit is slowed by
        lazy initialisation.

        A slow first unit would go out late (its frames dropped, its slots held). Any finite
        pose runs the same kernels.
        """
        rng = np.random.default_rng(0)
        pose = rng.normal(0.0, 0.2, (self.unit_frames, 24, 3)).astype(np.float32) + np.float32([0, 1, 0])
        music = None if self.music is None else np.repeat(self.music.silence[None], self.unit_frames, axis=0)
        try:
            self.engine.warm_up(music is not None)  # a traced engine's graphs for the full window
            self.engine.step(pose, music)
        except Exception:
            log.exception("engine warm-up failed")
        self.engine.reset()

    # ---- one pass -------------------------------------------------------------------------
    def tick(self, now: float | None = None) -> list[UnitResult]:
        """Take queued frames, apply controls, compute the units they complete; the units out."""
        self._now = self.clock() if now is None else now
        units: list[LeadUnit] = []
        for frame in self.inputs.frames.drain():
            done = self._take(self.stream.push(frame))
            for unit in done:  # the arrival of the lead data that completed it (timing figures)
                self._arrival[unit.index] = math.nan if frame.arrival is None else frame.arrival
            units += done
        units += self._take(self.stream.poll(self._now))
        if units:  # until a unit is computed controls wait in their box, the latest per knob
            self._apply_controls(self.inputs.controls.drain())
        return self._process(units) + self._rest(self._now if now is not None else self.clock())

    def _rest(self, now: float) -> list[UnitResult]:
        """While the lead rests: the waiting units due now; before it ever came, a status a second."""
        lam, dropped = self.engine.controls.lam, self.dropped_inputs()
        if not self.stream.streaming:
            self.idle.rest()
        beat = self.idle.heartbeat(now, lam=lam, dropped_inputs=dropped)
        if beat is not None and self.sender is not None:
            self.sender.send_status(beat)
        music = None if self.music is None else (lambda: self.music.units(1)[0])
        due = None if self.sender is None else self.sender.due
        units = self.idle.due_units(now, due, lam=lam, dropped_inputs=dropped, music=music)
        return [self._emit(u, count=False) for u in units]

    def finish(self) -> list[UnitResult]:
        """End the stream: the queued frames, then the unit in progress completed and computed."""
        self._apply_controls(self.inputs.controls.drain())
        units: list[LeadUnit] = []
        for frame in self.inputs.frames.drain():
            units += self._take(self.stream.push(frame))
        units += self._take(self.stream.stop())
        out = self._process(units)
        if self._ahead is not None:  # its lead never came: recorded with the lead carried on
            self._record_carried_on(self._ahead)
            self._ahead = None
        if self.recorder is not None:
            self.recorder.set_stats(self.input_stats())
        return out

    def _apply_controls(self, controls: list[Control]) -> None:
        # The engine queues changes for its next step; a reset forgets the dance before it.
        for ctl in controls:
            try:
                if ctl.name == "reset":
                    self.engine.reset()
                    self.stats.resets += 1
                    self._note("reset", "controls")
                elif ctl.name == "forecast":
                    if ctl.value != self.engine.forecast:
                        self.engine.set_forecast(ctl.value)
                        self._note("forecast", "on: units made ahead" if ctl.value else "off: lagged")
                else:
                    field = LIVE_KNOBS[ctl.name].field
                    before = getattr(self.engine.set_controls(), field)  # what the next unit would use
                    if ctl.value == before:
                        continue  # not a change: nothing to apply or record
                    self.engine.set_controls(**{field: ctl.value})
                    clamp = f" (sent {ctl.requested:g}, clamped)" if ctl.clamped else ""
                    self._note("control", f"/ctl/{ctl.name} {before:g} -> {ctl.value:g}{clamp}")
            except ValueError as exc:
                self.stats.control_errors += 1
                self._note("control_error", f"/ctl/{ctl.name}: {exc}")

    def _take(self, outputs: list) -> list[LeadUnit]:
        units = []
        for item in outputs:
            if isinstance(item, ModelFrame):
                self._place_ahead(item)
                unit = self.assembler.add(item)
                if unit is not None:
                    units.append(unit)
            elif isinstance(item, Notice):
                self._note(item.kind, f"frame {item.index}: {item.detail}")
                if item.kind in REBASE_NOTICES and self.sender is not None:
                    self.sender.rebase()  # the lead's time base changed: the schedule starts over
        return units

    def _place_ahead(self, frame: ModelFrame) -> None:
        """Forecasting: the unit sent ahead gets this frame's partner placed beside the lead frame
        just arrived (the next one it waits for), and the sender sends that instead of the guess."""
        ahead = self._ahead
        if ahead is None or ahead.frames is None:
            return
        j = frame.index + self._shift * self.unit_frames - int(ahead.frames[0])
        if j != self.engine.placed_frames:  # not the frame it waits for (a gap, a rest): settled later
            return
        try:
            poses = self.engine.place_frame(frame.joints)
        except Exception:
            log.exception("placing frame %d of unit %d failed", j, ahead.index)
            return
        if poses is not None and self.sender is not None:
            self.sender.revise(ahead.index, j, poses)

    def _note(self, kind: str, detail: str) -> None:
        self.stats.notices[kind] += 1
        self.stats.last_notice = f"{kind} ({detail})"
        log.info("%s: %s", kind, detail)
        if self.recorder is not None:
            self.recorder.note(f"{kind}: {detail}")

    def _process(self, units: list[LeadUnit]) -> list[UnitResult]:
        if not units:
            return []
        music = self.music.units(len(units)) if self.music is not None else [None] * len(units)
        ahead = self.music.beats_ahead(len(units)) if self.music is not None else [None] * len(units)
        out = []
        for i, (u, m, b) in enumerate(zip(units, music, ahead, strict=True)):
            if self.skip_late and i < len(units) - 1 and self._behind(u, units[-1]):
                out.append(self._held(u, m, "skipped"))
            else:
                out.append(self._compute(u, m, b))
        return out

    def _behind(self, unit: LeadUnit, newest: LeadUnit) -> bool:
        """True when an older unit of a pile is not worth computing: done now, none of its frames
        would go out in time, or the newest unit would be late for it (the sender's schedule)."""
        due = None if self.sender is None else self.sender.due(float(unit.times[-1]))
        if due is None:  # no schedule yet: only the newest unit of a pile is computed
            return True
        compute = self.stats.median_compute_ms() / 1000.0
        done = self.clock() + compute
        return done > due or done + compute > self.sender.due(float(newest.times[0]))

    def _number(self, unit: LeadUnit) -> tuple[int, np.ndarray]:
        """The unit's number and frame numbers as sent: after any waiting units before it."""
        if unit.index + self._shift <= self._last_number:
            self._shift = self._last_number + 1 - unit.index
        return unit.index + self._shift, unit.frames + self._shift * self.unit_frames

    def _compute(
        self, unit: LeadUnit, music: np.ndarray | None, beats_ahead: np.ndarray | None = None
    ) -> UnitResult:
        try:
            result = self.engine.step(unit.joints, music, beats_ahead)
        except Exception:
            self._failed("unit %d failed; holding the partner's pose", unit.index)
            return self._held(unit, music, "error")
        # A unit made afresh (after a reset), or the unit made ahead given back as this unit's partner
        # (forecasting has stopped), goes out and is recorded in place of the one sent ahead.
        overtaken = self.engine.opening is not None or not self.engine.forecast
        self._take_ahead(unit, self.engine.settled, overtaken=overtaken)
        self.stats.compute_ms.append(result.compute_ms)
        # the unit's number is the lead stream's: the engine counts only the units it computed
        index, frames = self._number(unit)
        fields = {
            "arrival": self._arrival.pop(unit.index, math.nan),
            "dropped_inputs": self.dropped_inputs(),
            "music": music,
            "tempo_bpm": self.tempo_bpm(),
        }
        here = {"index": index, "frames": frames, "times": unit.times, "lead": unit.joints, "held": unit.held}
        if not self.engine.forecast:
            return self._emit(replace(result, **fields, **here))
        if self.engine.opening is not None:  # the first unit, made the lagged way
            self._emit(replace(self.engine.opening, **fields, **here))
            self.engine.opening = None
        f = self.unit_frames
        # Sent and shown with the lead it was forecast from, timed at the next unit's pace; recorded
        # with its own lead once in.
        ahead_times = unit.times[-1] + unit.step_after * np.arange(1, f + 1)
        record = replace(
            result, **fields, **{**here, "index": index + 1, "frames": frames + f, "times": ahead_times}
        )
        return self._emit(record, ahead=True)

    def _take_ahead(
        self, unit: LeadUnit, settled: UnitResult | None = None, overtaken: bool = False
    ) -> UnitResult | None:
        """Record the unit sent ahead for this lead unit, now with its real lead and placed against
        it (`settled`: by the step for this unit; else settled here); None when none was sent.

        `overtaken`: the engine made this unit afresh (after a reset), and that unit goes out in
        its place and is recorded instead: the one sent ahead is not recorded as well."""
        ahead, self._ahead = self._ahead, None
        if ahead is None:
            return None
        if unit.index + self._shift != ahead.index:  # the lead went elsewhere (a rest): as carried on
            self._record_carried_on(ahead, stepped=settled is not None)
            return None
        if overtaken:
            return None
        if settled is None:
            settled = self.engine.settle(unit.joints)
        self._record(replace(_placed(ahead, settled), lead=unit.joints, held=unit.held, times=unit.times))
        return ahead

    def tempo_bpm(self) -> float:
        """The tempo of the beats the partner steps on (`MusicAligner.tempo_bpm`); NaN without music."""
        return self.music.tempo_bpm if self.music is not None else math.nan

    def _pace(self, lead_time: float) -> float:
        """The next unit's rate for the lead stream; the rate in use if working it out fails (the show goes on)."""
        try:
            return self.music.pace(lead_time)
        except Exception:
            self._failed("following the tempo failed; the clock keeps its rate")
            return self.music.rate

    def _failed(self, message: str, *args) -> None:
        """Count an error the session survives; log the first few with their traceback."""
        self.stats.errors += 1
        if self.stats.errors <= LOGGED_ERRORS:
            log.exception(message, *args)

    @property
    def following(self) -> bool:
        """True when the partner dances on a clock following the music's tempo (`--follow-tempo`)."""
        return self._room is not None

    @property
    def pace(self) -> float:
        """The model clock's rate now (model frames per room frame; 1 unless following the tempo)."""
        return self.music.rate if self.music is not None else 1.0

    def _held(self, unit: LeadUnit, music: np.ndarray | None, mode: str) -> UnitResult:
        """The partner holding its last pose for a unit that was not computed."""
        ahead = self._take_ahead(unit)
        if ahead is not None:  # already made and sent ahead: only recorded
            return ahead
        if mode == "skipped":
            self.stats.skipped += 1
        # Before any partner exists there is nothing to hold; the lead's own pose stands in.
        lams = self.engine.partner_lambdas
        poses = self._last_partners or [unit.joints[-1]] * len(lams)
        held = [np.repeat(pose[None], len(unit.frames), axis=0).astype(np.float32) for pose in poses]
        index, frames = self._number(unit)
        record = UnitResult(
            arrival=self._arrival.pop(unit.index, math.nan),
            index=index,
            aligned=False,
            compute_ms=0.0,
            mode=mode,
            lam=lams[0],
            steps=0,
            dropped_inputs=self.dropped_inputs(),
            partner=held[0],
            troupe=tuple(
                Member(partner=p, aligned=False, lam=lam) for p, lam in zip(held[1:], lams[1:], strict=True)
            ),
            lead=unit.joints,
            frames=frames,
            times=unit.times,
            held=unit.held,
            music=music,
        )
        return self._emit(record)

    def _emit(self, record: UnitResult, count: bool = True, ahead: bool = False) -> UnitResult:
        """Send a unit, show it, and record it (a unit sent ahead: once its lead is in)."""
        if count:  # waiting units are not the lead's
            self.stats.units += 1
            self.stats.aligned += int(record.aligned)
        self._last_partners = [p[-1] for p in record.partners]
        self._last_number = max(self._last_number, record.index - 1 if ahead else record.index)
        record = replace(record, ready=self.clock())
        if self.sender is not None:
            self.sender.push(record)
            due = self.sender.due(float(record.times[0]))
            record = replace(record, due=math.nan if due is None else due)
        self.last = record
        self.idle.emitted(record, self._now)
        if ahead:
            self._ahead = record
        else:
            if self._ahead is not None and record.index > self._ahead.index:
                # a later unit (waiting: the lead has stopped) goes out: the lead of the unit sent
                # ahead is not coming, so it is recorded first, with the lead carried on
                self._record_carried_on(self._ahead)
                self._ahead = None
            self._record(record)
        for observer in self.observers:
            try:
                observer(record)
            except Exception:  # a viewer's trouble must not stop the dance
                log.exception("observer failed")
        return record

    def _record_carried_on(self, ahead: UnitResult, stepped: bool = False) -> None:
        """Record a unit sent ahead whose lead never came: with the lead carried on from its last pose,
        and placed against it (`stepped`: a step for another lead has settled it already, and made
        the next unit ahead; it is recorded as it went out)."""
        lead = self.engine.extrapolate(ahead.lead)
        if not stepped:
            ahead = _placed(ahead, self.engine.settle(lead))
        self._record(replace(ahead, lead=lead, held=np.ones(len(lead), bool)))

    def _record(self, record: UnitResult) -> None:
        if self.recorder is not None:
            self.recorder.add(record if self._room is None else self._in_room(record))
            self.recorder.set_stats(self.input_stats())

    # ---- numbers --------------------------------------------------------------------------
    def dropped_inputs(self) -> int:
        """Input messages not used so far: rejected by the parser, dropped on receipt (by reason:
        other sender, rate limit, queue overflow...), or by the lead stream (late, implausible...)."""
        return self.inputs.stats.total_dropped + self.stream.dropped

    def input_stats(self) -> dict:
        """Input and session counters as a JSON-able dict (for the recording)."""
        snap = self.inputs.stats.snapshot()
        return {
            **snap,
            "lead_stream": dict(self.stream.stats),
            "queue_dropped": self.inputs.frames.dropped,
            "dropped_inputs": self.dropped_inputs(),
            "units": self.stats.units,
            "skipped": self.stats.skipped,
            "errors": self.stats.errors,
            "notices": dict(self.stats.notices),
            "silent_music_units": 0 if self.music is None else self.music.silent_units,
        }

    def _in_room(self, record: UnitResult) -> UnitResult:
        """A unit on the model clock as the room's frames that fall in its span (6-10 of them)."""
        linear = {"lead": record.lead, "partner": record.partner}
        linear.update({f"troupe{i}": m.partner for i, m in enumerate(record.troupe)})
        nearest = {"held": record.held}
        if record.music is not None:
            nearest["music"] = record.music
        times, frames, out = self._room.take(record.times, linear, nearest)
        troupe = tuple(replace(m, partner=out[f"troupe{i}"]) for i, m in enumerate(record.troupe))
        return replace(
            record,
            lead=out["lead"],
            partner=out["partner"],
            troupe=troupe,
            times=times,
            frames=frames,
            held=out["held"],
            music=out.get("music"),
        )


def _placed(ahead: UnitResult, settled: UnitResult | None) -> UnitResult:
    """A unit as sent ahead, with every partner where `settled` (the engine's same unit, placed
    against the real lead) has them: what went out, where the sender's frames were revised in time."""
    if settled is None:
        return ahead
    troupe = tuple(replace(m, partner=s.partner) for m, s in zip(ahead.troupe, settled.troupe, strict=True))
    return replace(ahead, partner=settled.partner, troupe=troupe)
