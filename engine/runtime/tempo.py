"""Model time: the engine dances on a clock of its own, which runs faster when the music does.

The models step at their own pace: played the same piece slower or faster, the partner makes
as many steps a second (docs/design.md, Tempo). On model time the stream engine runs
unchanged while the lead and the music are resampled onto a clock whose rate follows the
music's tempo, and the partner is resampled back onto the room's frames: where the music
plays 1.2x faster than it began, every model frame lasts 1/1.2 of a room frame, the music
sounds to the models at the pace it began at, and the partner's own units play 1.2x faster
in the room (a unit copied from the lead is the lead's motion slowed onto the clock and
played back: in unison with the lead, at its pace). At rate 1 a model frame is a room frame
and nothing changes.

The rate of each unit is set when the unit begins, from the beats heard by then (causal, as
live): the piece's tempo is that of its first `REFERENCE_BEATS` beats, the tempo now that of
the last `NOW_BEATS` (`interval`: a line through them; from a sound card, the streaming tracker's
own tempo, which its beats show only some beats later); their ratio is moved by octaves where that
lands within the time warps the pairs were trained with (`SLOWEST`..`FASTEST`: a tempo twice
as fast is stepped on every other beat), else held within them, read as 1 within `BAND`, and
eased in over `EASE_S`; when the beats stop (`QUIET_BEATS`), the clock goes back to 1. Once the
clock settles at a new tempo, what the models heard since the tempo moved is heard again at the
new rate (`TempoFollower.retime`, `StreamingMusicFeatures.retime`): else the tempogram would carry
the faster music heard while the clock caught up for its whole 12.8 s window.

`ModelTime` carries a whole lead, its music and the partner between the clocks offline
(`offline.generate_in_tempo`, `dany generate --follow-tempo`). Live (`dany live --follow-tempo`) the
same rule (`TempoFollower`) times the lead stream's model frames unit by unit, so a unit is 6 to 10
of the room's frames; `Varispeed` plays the audio onto the clock as it comes, and `RoomFrames`
brings the units back onto the room's frames for the recording (docs/design.md, Tempo).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from dany.engine.motion.timewarp import FASTEST, SLOWEST, resample_at

REFERENCE_BEATS = 12  # the piece's tempo: that of its first beats
NOW_BEATS = 6  # the tempo now: that of the last beats
BAND = 0.06  # a tempo within 6 % of the piece's is the piece's
EASE_S = 0.5  # the clock's rate moves to a new tempo over about this long
ARRIVED = 0.002  # a rate this close to the one asked for is it
QUIET_BEATS = 4  # no beat for this many beat intervals: the music has stopped, the clock goes back to 1
SAME_GAP = 0.12  # a gap within this of the median of the tempo's last 3 is of it (whole frames: 6 % off)
REHEAR_MOVE = 0.03  # the clock settled this far from the rate last heard at: hear again (`retime`)
SETTLED = 0.01  # the clock is settled within this of the rate the beats ask for


def folded(ratio: float) -> float:
    """A tempo ratio moved by octaves into [1/sqrt(2), sqrt(2))."""
    while ratio >= math.sqrt(2.0):
        ratio /= 2.0
    while ratio < 1.0 / math.sqrt(2.0):
        ratio *= 2.0
    return ratio


def interval(beats: np.ndarray) -> float:
    """The beat interval (frames) of consecutive beats: the slope of a line through them, each beat
    numbered on from the last by its gap in median gaps (a beat missed counts two). Beats on whole
    frames are up to half a frame off; a line through 6 of them moves by a fifth of a frame, where a
    median of their gaps moves by one (6 % of a 16-frame beat, past `BAND`)."""
    beats = np.asarray(beats, dtype=np.float64)
    gaps = np.diff(beats)
    mid = float(np.median(gaps))
    numbers = np.concatenate([[0.0], np.cumsum(np.maximum(1.0, np.round(gaps / mid)))])
    return float(np.polyfit(numbers, beats, 1)[0])


def rate_for(ratio: float) -> float:
    """The clock's rate for the music's tempo over the piece's: the ratio moved by octaves where that
    lands within the trained warps (1.6x faster is stepped at 0.8 on every other beat), else the
    ratio held within them; 1 within `BAND`."""
    rate = folded(ratio)
    if not SLOWEST <= rate <= FASTEST:
        rate = float(np.clip(ratio, SLOWEST, FASTEST))
    return 1.0 if abs(math.log(rate)) < math.log1p(BAND) else rate


class TempoClock:
    """The model clock's rate (model frames per room frame), unit by unit, from the beats heard so far."""

    def __init__(self) -> None:
        self.rate = 1.0
        self.aim = 1.0  # the rate the beats asked for at the last step
        self.reference: float | None = None  # the piece's beat interval (frames)

    def target(self, beats: np.ndarray, now: float | None = None, newest: float | None = None) -> float:
        """The rate the beats heard so far (sorted frames) ask for at frame `now`: the piece's interval
        over the newest (that of the last `NOW_BEATS`, or `newest` frames where the beats' source
        knows its tempo before its beats show it and the two differ by more than `BAND`); 1 once
        `QUIET_BEATS` intervals pass with no beat (the music stopped)."""
        beats = np.unique(np.asarray(beats, dtype=np.float64))
        if self.reference is None:
            if len(beats) < REFERENCE_BEATS:
                return 1.0
            self.reference = interval(beats[:REFERENCE_BEATS])
        from_beats = interval(beats[-NOW_BEATS:])
        if newest is None or abs(math.log(newest / from_beats)) <= math.log1p(BAND):
            newest = from_beats  # once the beats agree, theirs: a line through them is finer
        if now is not None and now - beats[-1] > QUIET_BEATS * newest:
            return 1.0
        return rate_for(self.reference / newest)

    def step(
        self, beats: np.ndarray, span_s: float, now: float | None = None, newest: float | None = None
    ) -> float:
        """The rate of a unit lasting about span_s that begins at frame `now`, after the beats heard
        (`newest`: see `target`)."""
        target = self.aim = self.target(beats, now, newest)
        self.rate += (target - self.rate) * min(1.0, span_s / EASE_S)
        if abs(target - self.rate) < ARRIVED:
            self.rate = target  # back at 1, a model frame is a room frame again, exactly
        return self.rate


class TempoFollower:
    """The clock's rate unit by unit, from the beats as they are heard: offline (`model_clock`) and
    live (`dany live --follow-tempo`) alike. Holds what the rule reads (the first
    `REFERENCE_BEATS` beats and the newest `NOW_BEATS`), so an hour of beats costs nothing."""

    def __init__(self) -> None:
        self.clock = TempoClock()
        self._first: list[float] = []
        self._recent: collections.deque[float] = collections.deque(maxlen=NOW_BEATS)
        # the newest tempo's last gaps (frames): against their median one late beat is no new tempo
        self._gaps: collections.deque[float] = collections.deque(maxlen=3)
        self._since: float | None = None  # where the newest run of like gaps began
        self._heard_at = 1.0  # the rate what was heard was last heard again at
        self.retime: tuple[float, float] | None = None  # (since, rate) of the last `next_rate`

    def hear(self, beats) -> None:
        """Beats (room frames), each heard once, oldest first."""
        for beat in np.asarray(beats, dtype=np.float64).reshape(-1):
            if len(self._first) < REFERENCE_BEATS:
                self._first.append(float(beat))
            if self._recent:
                gap = float(beat) - self._recent[-1]
                ratio = gap / float(np.median(self._gaps)) if self._gaps else 0.0
                missed = round(ratio) >= 2 and abs(ratio / round(ratio) - 1.0) <= SAME_GAP
                if abs(ratio - 1.0) <= SAME_GAP:  # the same tempo, drifting
                    self._gaps.append(gap)
                elif not missed:  # a new tempo, from the beat before this one
                    self._since = self._recent[-1]
                    self._gaps.clear()
                    self._gaps.append(gap)
            self._recent.append(float(beat))

    def next_rate(self, now: float, fps: float, unit: int, newest: float | None = None) -> float:
        """The rate of the unit after the room frame `now` (where the unit before it ended); `retime`
        says whether what was heard should be heard again at it. `newest`: the beat interval (frames)
        now, where the beats come from a tracker that knows it before its beats show it (a sound
        card's: `BeatTracker.tempo_bpm`; nothing is heard again then); else read from the last
        `NOW_BEATS` beats."""
        beats = np.asarray(self._first + list(self._recent), dtype=np.float64)
        rate = self.clock.step(beats, unit / fps / self.clock.rate, now, newest)
        self.retime = None
        moved = abs(math.log(rate / self._heard_at)) > math.log1p(REHEAR_MOVE)
        if moved and self._since is not None and abs(self.clock.aim / rate - 1.0) <= SETTLED:
            # settled: the clock goes the rest of the way at once, so that what is heard again and
            # what is heard from now on lie on one grid (0.7 % apart, 1.241 against 1.25, the
            # tempogram's peaks drift a frame apart over its window, and the partner stopped stepping)
            rate = self.clock.rate = self.clock.aim
            self._heard_at = rate
            # Not heard again on a source's own tempo (`newest`), which the clock follows within
            # 2 s: hearing those seconds again only joins two grids in the onsets, and 6-8 s later
            # the partner stood still (12 seeds, 1.25x percussion on a sound card: 0.25 steps a
            # second 6-8 s after the step, 1.50 not heard again; docs/design.md, "Which beats").
            self.retime = (self._since, rate) if newest is None else None
        return rate


def model_clock(frames: int, beats: np.ndarray, fps: float, unit: int) -> np.ndarray:
    """Room-frame positions (M,) of the model frames covering `frames` room frames (M whole units).

    Unit by unit: each unit's rate is set where the unit before it ended, from the beats (room
    frames) heard by then, and spaces its frames from there on (the first unit's from frame 0);
    the live lead stream times its frames by the same rule (`live/lead_stream.py`, `pace`)."""
    return clock_units(frames, beats, fps, unit)[0]


def clock_units(frames: int, beats: np.ndarray, fps: float, unit: int) -> tuple[np.ndarray, list[Retime]]:
    """`model_clock`'s positions, and the units at whose start what was heard is heard again at the
    clock's new rate (`TempoFollower.retime`)."""
    beats = np.sort(np.asarray(beats, dtype=np.float64))
    follower = TempoFollower()
    parts: list[np.ndarray] = []
    moves: list[Retime] = []
    steps = np.arange(unit, dtype=np.float64)
    last: float | None = None  # the room position of the previous unit's last frame
    heard = 0
    while True:
        now = 0.0 if last is None else last
        upto = int(np.searchsorted(beats, now, side="right"))
        follower.hear(beats[heard:upto])
        heard = upto
        rate = follower.next_rate(now, fps, unit)
        start = 0.0 if last is None else last + 1.0 / rate
        if start > frames - 1:
            break
        if follower.retime is not None:
            moves.append(Retime(len(parts) * unit, *follower.retime))
        parts.append(start + steps / rate)
        last = float(parts[-1][-1])
    return np.concatenate(parts), moves


@dataclass(frozen=True)
class Retime:
    """At model frame `frame` (a unit's first) the clock had settled at a new `rate`, the music's
    tempo having moved at room frame `since`: what the models heard since then is heard again at
    the new rate (`StreamingMusicFeatures.retime`)."""

    frame: int
    since: float
    rate: float


def _extended(positions: np.ndarray) -> np.ndarray:
    """The positions with the one after the last (the last frame's span), for interpolating past it."""
    last = positions[-1] - positions[-2] if len(positions) > 1 else 1.0
    return np.append(positions, positions[-1] + last)


def room_positions(positions: np.ndarray, frames: int) -> np.ndarray:
    """Model-frame positions (frames,) of the room's frames 0..frames-1, for a model clock's positions."""
    ext = _extended(positions)
    return np.interp(np.arange(frames, dtype=np.float64), ext, np.arange(len(ext), dtype=np.float64))


def audio_in_model_time(audio: np.ndarray, sample_rate: int, fps: float, positions: np.ndarray) -> np.ndarray:
    """The audio as the models hear it on the clock: model frame m's hop is the room audio of its span
    (positions m to m + 1), played faster or slower (its pitch moves with it, its beats stay sharp)."""
    hop = sample_rate / fps
    ext = _extended(positions)
    model = np.arange(int(round(len(positions) * hop)), dtype=np.float64) / hop
    room = np.interp(model, np.arange(len(ext), dtype=np.float64), ext) * hop
    audio = np.asarray(audio, dtype=np.float32)
    return np.interp(room, np.arange(len(audio), dtype=np.float64), audio, right=0.0).astype(np.float32)


def beats_in_model_time(beats: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Beat frames of the room (N,) as model frames (fractional) on the clock."""
    ext = _extended(positions)
    beats = np.asarray(beats, dtype=np.float64)
    beats = beats[(beats >= 0) & (beats <= ext[-1])]
    return np.interp(beats, ext, np.arange(len(ext), dtype=np.float64))


class ModelTime:
    """A lead's model clock (from its music's beats, room frames) and the moves between the clocks."""

    def __init__(self, frames: int, beats: np.ndarray, fps: float, unit: int) -> None:
        self.fps = fps
        self.beats = np.asarray(beats, dtype=np.float64)
        self.unit = unit
        # (M,) room positions of model frames, and where the rate moved
        self.positions, self.moves = clock_units(frames, self.beats, fps, unit)
        self.back = room_positions(self.positions, frames)  # (T,) model positions of the room's frames

    @property
    def rates(self) -> np.ndarray:
        """The clock's rate (model frames per room frame) from each model frame to the next (M - 1,)."""
        return 1.0 / np.diff(self.positions)

    def lead(self, lead: np.ndarray) -> np.ndarray:
        """The lead's room frames (T, ...) on the model clock (M, ...), its last held where the clock runs past it."""
        return resample_at(lead, self.positions)

    def music(self, audio: np.ndarray, sample_rate: int) -> np.ndarray:
        """The music's features (M, 419) as heard on the clock, its beat column the beats moved onto it."""
        from dany.engine.music.features import (  # librosa: only when asked
            MusicConfig,
            StreamingMusicFeatures,
            music_features,
        )
        from dany.engine.music.layout import BEAT
        from dany.engine.music.takemusic import beat_column

        heard = audio_in_model_time(audio, sample_rate, self.fps, self.positions)
        config = MusicConfig(fps=int(round(self.fps)))
        if not self.moves:
            music = music_features(heard, config, n_frames=len(self.positions))
        else:  # unit by unit, as live, so what was heard can be re-timed where the rate moves
            stream, hop = StreamingMusicFeatures(config), config.hop
            heard = np.concatenate(
                [heard, np.zeros(max(0, len(self.positions) * hop - len(heard)), np.float32)]
            )
            moves = {m.frame: m for m in self.moves}
            parts = []
            for first in range(0, len(self.positions), self.unit):
                if first in moves:
                    stream.retime(moves[first].since, moves[first].rate)
                parts.append(stream.push(heard[first * hop : (first + self.unit) * hop]))
                stream.heard_at(self.positions[first : first + len(parts[-1])])
            music = np.concatenate(parts)[: len(self.positions)]
        music[:, BEAT] = beat_column(beats_in_model_time(self.beats, self.positions), len(self.positions))
        return music

    def room(self, frames: np.ndarray) -> np.ndarray:
        """Model frames (M, ...) back on the room's frames (T, ...)."""
        return resample_at(frames, self.back)

    def flags(self, aligned: np.ndarray) -> np.ndarray:
        """Per-frame flags on the model clock (M, ...) for the room's frames (T, ...): the nearest model frame's."""
        nearest = np.round(self.back).astype(int)
        return np.asarray(aligned)[nearest.clip(0, len(aligned) - 1)]


class Varispeed:
    """Audio as the models hear it on the clock, pushed as it comes (live `audio_in_model_time`):
    at rate r each room sample lasts r model samples, so the music plays 1/r as fast and its
    pitch moves with it. `room_at` says where in the room's audio each model sample came from."""

    MARKS = 256  # the rate changes remembered (one per pull), for `room_at`

    def __init__(self) -> None:
        self._tail = np.zeros(0, np.float32)  # room samples from `_base` on, not yet passed
        self._base = 0  # room index of _tail[0]
        self._pos = 0.0  # room position of the next model sample
        self.model_out = 0  # model samples given
        # (first model sample, its room position, rate) of each push, for room_at
        self._marks: collections.deque[tuple[int, float, float]] = collections.deque(maxlen=self.MARKS)

    @property
    def room_in(self) -> int:
        """Room samples taken so far."""
        return self._base + len(self._tail)

    def push(self, samples: np.ndarray, rate: float) -> np.ndarray:
        """Room samples in (n,); the model samples they complete at `rate`, float32."""
        samples = np.asarray(samples, dtype=np.float32).reshape(-1)
        if rate == 1.0 and not len(self._tail) and self._pos == self._base:
            self._mark(1.0)  # at the room's pace the audio passes as it is
            self._base += len(samples)
            self._pos = float(self._base)
            self.model_out += len(samples)
            return samples
        buf = np.concatenate([self._tail, samples])
        end = self._base + len(buf) - 1  # the newest room sample: model samples up to it can be made
        n = int(np.floor((end - self._pos) * rate + 1e-9)) + 1 if end >= self._pos else 0
        self._mark(rate)
        at = self._pos + np.arange(n, dtype=np.float64) / rate - self._base
        out = np.interp(at, np.arange(len(buf), dtype=np.float64), buf).astype(np.float32)
        self._pos += n / rate
        self.model_out += n
        keep = min(int(np.floor(self._pos)), self._base + len(buf)) - self._base
        self._tail, self._base = buf[keep:], self._base + keep
        return out

    def _mark(self, rate: float) -> None:
        if not self._marks or self._marks[-1][2] != rate:
            self._marks.append((self.model_out, self._pos, rate))

    def room_at(self, model: np.ndarray) -> np.ndarray:
        """Room positions (samples) of model samples (any shape; those before the marks kept, from the oldest)."""
        model = np.asarray(model, dtype=np.float64)
        if not self._marks:
            return model.copy()
        starts = np.array([m[0] for m in self._marks], dtype=np.float64)
        i = np.clip(np.searchsorted(starts, model, side="right") - 1, 0, len(starts) - 1)
        first, pos, rate = (np.array([m[k] for m in self._marks], dtype=np.float64)[i] for k in range(3))
        return pos + (model - first) / rate


class RoomFrames:
    """Frames on the model clock (at their lead times) -> the room's frames, one every 1/fps: what a
    recording made live on model time holds, so it plays back at the pace it was danced.

    Each call takes the next frames (in time order) and gives the room's frames since the last
    call's: linearly between the model frames around them (`linear`), the nearest model frame's
    for the rest. A room frame within `SNAP_S` of a model frame is that frame exactly, so at rate 1
    nothing changes; a gap of over `GAP_S` starts the room's frames again at the next model frame."""

    SNAP_S = 1e-6
    GAP_S = 0.1

    def __init__(self, fps: float) -> None:
        self.fps = float(fps)
        self._anchor: float | None = None  # the room's frame n lies at anchor + n / fps
        self._next = 0  # the next room frame's n
        self.given = 0  # room frames given so far: their numbers count on across gaps
        self._last: tuple[float, dict[str, np.ndarray]] | None = None  # the last model frame given

    def take(
        self, times: np.ndarray, linear: dict[str, np.ndarray], nearest: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(times (n,), room frame numbers (n,), arrays (n, ...)) of the room's frames up to times[-1]."""
        times = np.asarray(times, dtype=np.float64)
        arrays = {**linear, **nearest}
        if self._last is not None and (
            not 0 < times[0] - self._last[0] <= self.GAP_S or self._last[1].keys() != arrays.keys()
        ):
            self._last = None  # a gap, the time base or what is carried changed: start again here
        if self._last is None:
            self._anchor, self._next = float(times[0]), 0
            src_t, src = times, arrays
        else:
            src_t = np.concatenate([[self._last[0]], times])
            src = {k: np.concatenate([self._last[1][k][None], v]) for k, v in arrays.items()}
        self._last = (float(times[-1]), {k: v[-1] for k, v in arrays.items()})
        stop = int(np.floor((times[-1] + self.SNAP_S - self._anchor) * self.fps)) + 1
        grid = np.arange(self._next, max(stop, self._next), dtype=np.int64)
        self._next += len(grid)
        numbers = self.given + np.arange(len(grid), dtype=np.int64)
        self.given += len(grid)
        want = self._anchor + grid / self.fps
        j = np.clip(np.searchsorted(src_t, want - self.SNAP_S), 0, len(src_t) - 1)
        snapped = np.abs(src_t[j] - want) <= self.SNAP_S
        # a snapped one is model frame j exactly, at the room's time: a clock at exactly 1.25 meets the
        # room's frames every fifth, and its own times there would move them by up to SNAP_S
        place = np.where(snapped, j, np.interp(want, src_t, np.arange(len(src_t), dtype=np.float64)))
        out = {k: resample_at(src[k], place) for k in linear}
        near = np.round(place).astype(int)
        out.update({k: src[k][near] for k in nearest})
        return want, numbers, out
