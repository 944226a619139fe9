"""The streaming beat: a tempo from the tempogram, and a beat clock locked to the trailing onsets.

- Tempo: the period is the peak of a moving average (`tempo_smoothing` per frame) of
  the tracker's own tempogram rows over [min_bpm, max_bpm] under librosa's log-normal
  tempo prior, refined to a fraction of a frame by a parabola through its neighbours
  on that curve (until 2026-12-21 on the tempogram without the prior: F1 0.54 against
  0.63 on Let's Go Fishin'). The rows (`tempo_rows`) are the trailing onsets'
  autocorrelation under a window that weighs the newest onset 1 and falls as cos^2 to
  0 `tempo_window_s` back, divided by `UNBIAS` of the window's own. Until 2026-12-25
  they were the features' tempogram, whose Hann window over 12.8 s weighs the onsets of
  6.4 s ago most and nothing of the last second: it heard a 1.25x step 5.6-9.2 s after
  it, these 1.3-4.4 s after it (docs/design.md, "Which beats").
- Evidence: a comb of `comb_beats` teeth one period apart, older teeth weighted down
  by `comb_decay`, laid over the trailing onset strengths and read between frames
  (linear interpolation), so a period of 13.9 frames does not drift off its onsets.
- The clock: once locked it marks a beat on every frame its grid reaches, so no beat
  is lost in a bar without onsets nor to a comb whose best phase flips between the
  beat and its subdivisions (swing music puts strong onsets a third of a beat from
  it). On each beat it moves its grid by `phase_gain` of the offset, within
  `lock_window` periods either way, at which the comb over the beats already heard
  is strongest. When the best comb anywhere in the period beats the clock's own by
  `relock_ratio` on `relock_beats` beats in a row, the clock jumps there: it can
  leave a wrong first lock, but not for a subdivision that is strong for a bar; it
  locks again at once when the tempo moves by over 30 % from the one it locked at
  (a new tempo, or the first seconds' estimate settling). It unlocks when the
  tempogram shows no pulse or no onset falls under the comb (silence), and locks again
  on the best comb when the music is back.

Measured against librosa's offline tracker (beat F1 within +-70 ms, 30 fps), before (the
comb that marked a beat only when its best phase was the frame itself) -> now: Let's Go
Fishin' 0.36 -> 0.62, and 0.31 -> 0.44 played 1.25x faster from its middle; the 808 kick
loop played three times 0.87 -> 0.96; Vibe Ace 0.32 -> 0.32, and 0.28 -> 0.30 stepped. Vibe
Ace's tempo is ambiguous: this tempogram peaks at 129 BPM, librosa's beat tracker says 104,
and librosa's own tempo estimate 129 too. The lock depends on where the listening starts:
docs/design.md, "Which beats", has the spread.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import librosa
import numpy as np

from dany.engine.music.layout import TEMPOGRAM_FRAMES

if TYPE_CHECKING:
    from dany.engine.music.features import MusicConfig

_PHASE_STEP = 0.25  # frames between the phases a (re)lock tries
_OFFSET_STEP = 0.04  # periods between the grid offsets a beat's correction tries
RETIME = 0.3  # a tempo this much away from the one the clock locked at: lock again at once
# How much of the recency window's own lag bias (its autocorrelation, which falls with the lag and
# so favours short periods) the tracker's rows are divided by: 1 flattens it and then hears Let's
# Go Fishin' on its subdivisions (F1 0.25 against 0.55), 0 keeps it and hears a swing click track's
# two thirds of a beat (150 BPM) instead of its beat (100)
UNBIAS = 0.5


def _between(values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """values read at fractional indices (linear interpolation; 0 before the first)."""
    lo = np.floor(at)
    i = np.clip(lo.astype(int), 0, len(values) - 2)
    frac = at - i  # from the index read, so the newest value reads as itself (frac 1)
    read = values[i] * (1.0 - frac) + values[i + 1] * frac
    return np.where(lo >= 0, read, 0.0)


class BeatTracker:
    """Causal beats, one frame at a time, from each frame's tempogram row and trailing onsets."""

    def __init__(self, config: MusicConfig) -> None:
        self.config = c = config
        lags = np.arange(TEMPOGRAM_FRAMES)
        bpm = np.divide(60.0 * c.fps, lags, out=np.full(TEMPOGRAM_FRAMES, np.inf), where=lags > 0)
        in_range = (bpm >= c.min_bpm) & (bpm <= c.max_bpm)
        # librosa.feature.tempo's prior: log-normal around start_bpm, one octave wide.
        self._tempo_prior = np.where(in_range, np.exp(-0.5 * np.log2(bpm / c.start_bpm) ** 2), 0.0)
        age = np.arange(TEMPOGRAM_FRAMES - 1, -1, -1, dtype=np.float64) / c.fps  # s, oldest first
        span = min(c.tempo_window_s, TEMPOGRAM_FRAMES / c.fps)
        self._recent = np.where(age < span, np.cos(0.5 * np.pi * age / span) ** 2, 0.0)
        own = librosa.autocorrelate(self._recent)
        self._unbias = np.where(own > 1e-3 * own[0], own[0] / np.maximum(own, 1e-12), 0.0) ** UNBIAS
        self._teeth = np.arange(c.comb_beats)
        self._weights = c.comb_decay**self._teeth
        self._offsets = np.arange(-c.lock_window, c.lock_window + 1e-9, _OFFSET_STEP)
        self.reset()

    def reset(self) -> None:
        """Forget the tempo and the lock, as if the music started now."""
        self._frame = 0
        self._tempo_rows: np.ndarray | None = None
        self._tempo_bpm = math.nan
        self._next: float | None = None  # the frame (fractional) of the next beat, once locked
        self._period_locked = math.nan  # the period when the clock last locked
        self._rival_beats = 0

    @property
    def tempo_bpm(self) -> float:
        """The tempo followed now (BPM); NaN before the tempogram shows a pulse."""
        return self._tempo_bpm

    def tempo_rows(self, onsets: np.ndarray) -> np.ndarray:
        """The tracker's tempogram rows (k, 384) of trailing onset windows (k, 384), newest last:
        their autocorrelation under the recency window, divided by `UNBIAS` of the window's own,
        each scaled to peak 1 (all-zero stays zero)."""
        rows = librosa.autocorrelate(np.asarray(onsets, dtype=np.float64) * self._recent, axis=-1)
        rows *= self._unbias
        return librosa.util.normalize(rows, norm=np.inf, axis=-1)

    def step(self, tempogram_row: np.ndarray, onsets: np.ndarray) -> bool:
        """Advance one frame (its `tempo_rows` row; trailing onset strengths, newest last): a beat?"""
        t = float(self._frame)
        self._frame += 1
        c = self.config
        rows = self._tempo_rows
        self._tempo_rows = (
            tempogram_row
            if rows is None
            else c.tempo_smoothing * rows + (1 - c.tempo_smoothing) * tempogram_row
        )
        period = self._period(self._tempo_rows)
        self._tempo_bpm = 60.0 * c.fps / period if period else math.nan
        if not period or period < 1.0:
            self._next = None
            return False
        phases = np.arange(0.0, math.ceil(period), _PHASE_STEP)
        # Nothing under the comb (silence): no onset where any of its teeth reads, at any phase.
        oldest = len(onsets) - 1 - (phases[-1] + period * self._teeth[-1])
        if onsets[max(0, math.floor(oldest)) :].max() <= 0.0:
            self._next = None
            return False
        if self._next is not None and t < self._next - 0.5:
            return False  # between beats: no comb needed
        anywhere = self._comb(onsets, phases, period)
        best = float(anywhere.max())
        if self._next is None:
            self._lock(t - phases[int(np.argmax(anywhere))] + period, period)
            return False
        # The beat due now: the clock's grid, shifted by each offset, laid over the beats heard.
        heard = (t - (self._next - period)) - self._offsets * period
        own = self._comb(onsets, np.maximum(heard, 0.0), period)
        self._rival_beats = self._rival_beats + 1 if best > c.relock_ratio * own.max() else 0
        retimed = abs(period / self._period_locked - 1.0) > RETIME
        if retimed or self._rival_beats >= c.relock_beats:
            self._lock(t - phases[int(np.argmax(anywhere))] + period, period)
        else:
            self._next += period + c.phase_gain * self._offsets[int(np.argmax(own))] * period
        return True

    def _lock(self, next_beat: float, period: float) -> None:
        self._next, self._period_locked, self._rival_beats = next_beat, period, 0

    def _comb(self, onsets: np.ndarray, back: np.ndarray, period: float) -> np.ndarray:
        """Comb strength for each newest tooth `back` frames before the newest onset."""
        at = len(onsets) - 1 - (back[:, None] + period * self._teeth[None, :])
        return _between(onsets, at) @ self._weights

    def _period(self, tempogram_row: np.ndarray) -> float | None:
        """Beat period in frames from one tempogram row, or None when it shows no pulse."""
        score = tempogram_row * self._tempo_prior
        lag = int(np.argmax(score))
        if score[lag] <= 0:
            return None
        if 0 < lag < TEMPOGRAM_FRAMES - 1:  # the peak of the same curve, between frames
            a, b, d = score[lag - 1 : lag + 2]
            denom = a - 2 * b + d
            if denom < 0:
                return lag + 0.5 * (a - d) / denom
        return float(lag)
