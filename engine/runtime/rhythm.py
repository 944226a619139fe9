"""Steps on the beat: of several drafts of a unit, the engine keeps the one whose steps land on the music's beats.

The models hear the music, but what sets a generated partner's rhythm is mostly its
own past units (held in the window) and the lead; left alone its motion beats land on
the music's beats no more often than on beats shifted by a fraction of one. So a
partner's non-aligned unit is drafted `candidates` times (each with its own noise,
one batched pass) and each draft is scored against the beats around it:

- Its motion beats: the strict local minima of the smoothed mean joint speed, as the
  Beat Align Score defines them (`evaluation.metrics.beats`), over the partner's last
  placed frames followed by the draft placed as it would be (on a copy of the partner's
  placement, against the lead unit it answers, or the guess of it when forecasting):
  where the feet are locked and how the body turns change the speed's dips.
- Its score: for each music beat from 3 frames before the unit to its end,
  exp(-d^2 / 2 sigma^2) with d the frames to the nearest motion beat, summed; minus the
  same for the beats shifted by a quarter, a half and three quarters of a beat. A draft
  that steps on the beats scores high, one that steps anywhere scores nothing.

The beats are those of the music heard so far (`BeatClock`): the music features' beat
column, which holds a file's beats as librosa tracks them offline and a live input's as
the streaming tracker marks them. A forecast unit is made before its music is heard: a
file's beats for it are known already and given (`StreamEngine.step`'s `beats_ahead`); a
live input's are extrapolated past the last frame heard at the median spacing of the last
ones. Nothing of the future is used that was not known before the dance.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from dany.engine.evaluation.metrics.beats import BAILANDO_FPS, BAILANDO_SIGMA, beat_hits, motion_beats

NULL_SHIFTS = (0.25, 0.5, 0.75)  # fractions of a beat: the null the score is taken against
LOOK_BEFORE = 3  # frames before a unit whose beats its draft can still move a motion beat onto
MIN_BEATS = 3  # beats heard before the spacing (and so the null) is known


class BeatClock:
    """The beats of the music heard so far, in absolute frames, and their spacing."""

    def __init__(self, keep: int = 16) -> None:
        self.beats: deque[int] = deque(maxlen=keep)
        self.heard = 0  # frames of music heard

    def hear(self, beat_column: np.ndarray, start: int) -> None:
        """A unit's beat column (f,) (> 0.5: a beat) whose first frame is absolute frame `start`.

        Frames heard already (a file's beats known a unit ahead, then heard with their unit) are
        not counted again."""
        for j in np.flatnonzero(np.asarray(beat_column) > 0.5):
            if start + int(j) >= self.heard:
                self.beats.append(start + int(j))
        self.heard = max(self.heard, start + len(beat_column))

    @property
    def period(self) -> float | None:
        """Median frames between the last beats; None under MIN_BEATS beats."""
        if len(self.beats) < MIN_BEATS:
            return None
        return float(np.median(np.diff(np.asarray(self.beats))))

    def between(self, start: int, stop: int) -> np.ndarray:
        """Beat frames in [start, stop): heard ones, then ones extrapolated past the last frame heard."""
        heard = np.asarray(self.beats, dtype=np.float64)
        out = [heard[(heard >= start) & (heard < stop)]]
        period = self.period
        if period and stop > self.heard and len(heard):
            ahead = heard[-1] + period * np.arange(1, 2 + int((stop - heard[-1]) / period))
            out.append(ahead[(ahead >= max(start, self.heard)) & (ahead < stop)])
        return np.concatenate(out)


def on_beat(history: np.ndarray, drafts: np.ndarray, start: int, clock: BeatClock, fps: float) -> np.ndarray:
    """Scores (K,) of placed drafts (K, f, 24, 3) (world joints) of the unit starting at absolute
    frame `start`, after the partner's last placed frames `history` (H, 24, 3): how much more their
    motion beats fall on the beats than on shifted beats. All zeros while the beats' spacing is not known."""
    period = clock.period
    k, f = drafts.shape[:2]
    if period is None:
        return np.zeros(k)
    history = np.asarray(history, dtype=np.float64).reshape(-1, *drafts.shape[2:])
    moves = [motion_beats(np.concatenate([history, draft]), fps) for draft in drafts]
    origin = start - len(history)  # absolute frame of the window's first frame
    sigma = BAILANDO_SIGMA * fps / BAILANDO_FPS
    lo, hi = start - LOOK_BEFORE, start + f

    def score(shift: float) -> np.ndarray:
        base = clock.between(int(np.floor(lo - shift * period)) - 1, hi)
        at = np.round(base + shift * period)
        at = at[(at >= lo) & (at < hi)] - origin
        return np.array([beat_hits(m, at, sigma).sum() for m in moves])

    return score(0.0) - np.mean([score(s) for s in NULL_SHIFTS], axis=0)
