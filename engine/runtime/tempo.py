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
the last `NOW_BEATS` (`interval`: a line through them); their ratio is moved by octaves where that
lands within the time warps the pairs were trained with (`SLOWEST`..`FASTEST`: a tempo twice
as fast is stepped on every other beat), else held within them, read as 1 within `BAND`, and
eased in over `EASE_S`; when the beats stop (`QUIET_BEATS`), the clock goes back to 1.

`ModelTime` carries a lead, its music and the partner between the clocks; offline only
(`offline.generate_in_tempo`, `dany generate --follow-tempo`): live, a unit is 8 of the room's frames, and a
clock at another rate needs units of 7 to 10 room frames (docs/design.md, Tempo).
"""

from __future__ import annotations

import math

import numpy as np

from dany.engine.motion.timewarp import FASTEST, SLOWEST, resample_at

REFERENCE_BEATS = 12  # the piece's tempo: that of its first beats
NOW_BEATS = 6  # the tempo now: that of the last beats
BAND = 0.06  # a tempo within 6 % of the piece's is the piece's
EASE_S = 0.5  # the clock's rate moves to a new tempo over about this long
ARRIVED = 0.002  # a rate this close to the one asked for is it
QUIET_BEATS = 4  # no beat for this many beat intervals: the music has stopped, the clock goes back to 1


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
        self.reference: float | None = None  # the piece's beat interval (frames)

    def target(self, beats: np.ndarray, now: float | None = None) -> float:
        """The rate the beats heard so far (sorted frames) ask for at frame `now`: the piece's interval
        over the newest; 1 once `QUIET_BEATS` intervals pass with no beat (the music stopped)."""
        beats = np.unique(np.asarray(beats, dtype=np.float64))
        if self.reference is None:
            if len(beats) < REFERENCE_BEATS:
                return 1.0
            self.reference = interval(beats[:REFERENCE_BEATS])
        newest = interval(beats[-NOW_BEATS:])
        if now is not None and now - beats[-1] > QUIET_BEATS * newest:
            return 1.0
        return rate_for(self.reference / newest)

    def step(self, beats: np.ndarray, span_s: float, now: float | None = None) -> float:
        """The rate of a unit lasting about span_s that begins at frame `now`, after the beats heard."""
        target = self.target(beats, now)
        self.rate += (target - self.rate) * min(1.0, span_s / EASE_S)
        if abs(target - self.rate) < ARRIVED:
            self.rate = target  # back at 1, a model frame is a room frame again, exactly
        return self.rate


def model_clock(frames: int, beats: np.ndarray, fps: float, unit: int) -> np.ndarray:
    """Room-frame positions (M,) of the model frames covering `frames` room frames (M whole units).

    Unit by unit, each at the rate the clock has when it begins, from the beats (room
    frames) heard before it."""
    beats = np.sort(np.asarray(beats, dtype=np.float64))
    clock = TempoClock()
    starts: list[float] = []
    rates: list[float] = []
    at = 0.0
    while at <= frames - 1:
        rate = clock.step(beats[beats <= at], unit / fps / clock.rate, at)
        starts.append(at)
        rates.append(rate)
        at += unit / rate
    steps = np.arange(unit, dtype=np.float64)
    return np.concatenate([s + steps / r for s, r in zip(starts, rates, strict=True)])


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
        self.positions = model_clock(frames, self.beats, fps, unit)  # (M,) room positions of model frames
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
        from dany.engine.music.features import MusicConfig, music_features  # librosa: only when asked
        from dany.engine.music.layout import BEAT
        from dany.engine.music.takemusic import beat_column

        heard = audio_in_model_time(audio, sample_rate, self.fps, self.positions)
        music = music_features(heard, MusicConfig(fps=int(round(self.fps))), n_frames=len(self.positions))
        music[:, BEAT] = beat_column(beats_in_model_time(self.beats, self.positions), len(self.positions))
        return music

    def room(self, frames: np.ndarray) -> np.ndarray:
        """Model frames (M, ...) back on the room's frames (T, ...)."""
        return resample_at(frames, self.back)

    def flags(self, aligned: np.ndarray) -> np.ndarray:
        """Per-frame flags on the model clock (M, ...) for the room's frames (T, ...): the nearest model frame's."""
        nearest = np.round(self.back).astype(int)
        return np.asarray(aligned)[nearest.clip(0, len(aligned) - 1)]
