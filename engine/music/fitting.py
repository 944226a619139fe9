"""Real music fitted to a take: time-stretched so its beats land on the couple's footwork beats.

The CMU takes were danced without recorded music, but their steps keep a regular
beat (`beatgrid.beat_grid`). A recording's own beats (librosa's offline tracker)
give its tempo; the recording is stretched (phase vocoder, pitch kept) so that one
of its beats lasts one step, or two steps when that is the smaller stretch, and
shifted so a chosen beat of it falls on the take's first footwork beat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import librosa
import numpy as np

from dany.engine.errors import AudioError
from dany.engine.music.beatgrid import BeatGrid


@dataclass(frozen=True, eq=False)
class TrackBeats:
    """A recording and its beats as the offline tracker finds them."""

    audio: np.ndarray  # mono float32
    sample_rate: int
    bpm: float
    beat_times: np.ndarray  # (B,) seconds

    @classmethod
    def track(cls, audio: np.ndarray, sample_rate: int) -> TrackBeats:
        tempo, beats = librosa.beat.beat_track(y=audio, sr=sample_rate, units="time")
        beats = np.asarray(beats, dtype=np.float64)
        if len(beats) < 8:
            raise AudioError(f"{len(beats)} beats found: too few to fit the recording to a dance")
        bpm = 60.0 / float(np.median(np.diff(beats)))
        del tempo  # the median beat spacing is the tempo the stretch must match
        return cls(np.asarray(audio, np.float32), sample_rate, bpm, beats)


def stretch_rate(track_bpm: float, step_bpm: float) -> float:
    """Playback rate (> 1: faster) that puts one track beat on one step, or on two, whichever stretches less."""
    options = (step_bpm / track_bpm, 0.5 * step_bpm / track_bpm)
    return min(options, key=lambda r: abs(math.log(r)))


def fit_to_grid(track: TrackBeats, grid: BeatGrid, duration_s: float, *, first_beat: int = 0) -> np.ndarray:
    """Audio of duration_s whose beats fall on the grid: track beat `first_beat` on the grid's first beat."""
    sr = track.sample_rate
    rate = stretch_rate(track.bpm, grid.bpm)
    beats = track.beat_times
    j = first_beat % max(1, len(beats) - 1)
    # The source span that becomes [0, duration_s] after stretching, with a margin for the vocoder.
    begin = beats[j] - grid.phase_s * rate
    end = begin + duration_s * rate + 0.5
    lo, hi = int(math.floor(max(0.0, begin) * sr)), int(math.ceil(min(len(track.audio) / sr, end) * sr))
    seg = track.audio[lo:hi]
    lead_in = max(0.0, -begin)  # seconds of silence before the track starts, in source time
    if lead_in > 0:
        seg = np.concatenate([np.zeros(int(round(lead_in * sr)), np.float32), seg])
    out = librosa.effects.time_stretch(seg, rate=rate) if abs(rate - 1.0) > 1e-3 else seg
    n = int(round(duration_s * sr))
    if len(out) < n:  # the track ran out: loop what there is
        reps = -(-n // max(1, len(out)))
        out = np.tile(out, reps)
    return np.ascontiguousarray(out[:n], dtype=np.float32)
