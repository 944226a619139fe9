"""Does the partner dance to the music? Beat alignment against the music, a shifted null, and no music.

- Music beats: librosa's offline beat tracker on the recording (`takemusic.offline_beats`),
  in frames at the model rate; for takes that carry only features, their beat column.
- Alignment: Bailando's Beat Align Score of the partner's motion beats against them
  (`beat_align_score`).
- Null: the same score against the music's beats shifted by a quarter, a half and
  three quarters of the median beat period (their mean). A partner that follows
  the music scores higher on the true beats than on shifted ones; motion that
  ignores the music scores about the same on both.
- Without music: the same partner (same seed) generated with no music, scored
  against the same beats. Its difference to the partner with music is what the
  music changed.
- The streaming tracker: beat F1 (mir_eval's F-measure: one-to-one matches within
  +-70 ms) of the causal features' beat column against the offline beats, and after a tempo
  step how long its tempo takes to hear the new one (`tempo_heard_after`).
- Tempo following (`tempo_following.py`): the recording played as is, then faster from a point
  on (`tempo_stepped`), its beats those of the recording moved with the music (`stepped_beats`),
  danced by a lead long enough to see it (`there_and_back`).
"""

from __future__ import annotations

from collections.abc import Sequence

import librosa
import numpy as np

from dany.engine.evaluation.metrics import beat_align_score
from dany.engine.music.features import MusicConfig, StreamingMusicFeatures
from dany.engine.music.layout import BEAT
from dany.engine.runtime.rhythm import NULL_SHIFTS

F1_TOLERANCE_S = 0.07  # mir_eval's beat F-measure window


def beat_period(beats: np.ndarray) -> float:
    """Median spacing of beat frames; NaN under two beats."""
    return float(np.median(np.diff(beats))) if len(beats) >= 2 else float("nan")


def shifted(beats: np.ndarray, fraction: float, period: float | None = None) -> np.ndarray:
    """The beats moved later by `fraction` of the beat period (frames, rounded)."""
    period = beat_period(beats) if period is None else period
    return np.round(np.asarray(beats, np.float64) + fraction * period).astype(int)


def null_alignment(joints: np.ndarray, beats: np.ndarray, fps: float) -> float:
    """Mean Beat Align Score of the motion against the beats shifted by `NULL_SHIFTS`."""
    period = beat_period(beats)
    if not np.isfinite(period):
        return float("nan")
    return float(np.nanmean([beat_align_score(joints, shifted(beats, f, period), fps) for f in NULL_SHIFTS]))


def beat_f1(estimated_s: Sequence[float], reference_s: Sequence[float], tolerance: float = F1_TOLERANCE_S):
    """(precision, recall, F1) of estimated beat times against reference times, one-to-one within tolerance."""
    est = np.sort(np.asarray(estimated_s, np.float64))
    ref = np.sort(np.asarray(reference_s, np.float64))
    if len(est) == 0 or len(ref) == 0:
        return 0.0, 0.0, 0.0
    used = np.zeros(len(est), dtype=bool)
    hits = 0
    for r in ref:  # greedy nearest unused estimate; beats are far apart compared with the window
        d = np.abs(est - r)
        d[used] = np.inf
        j = int(np.argmin(d))
        if d[j] <= tolerance:
            used[j] = True
            hits += 1
    precision, recall = hits / len(est), hits / len(ref)
    f1 = 0.0 if hits == 0 else 2 * precision * recall / (precision + recall)
    return precision, recall, f1


def tracked_tempo(samples: np.ndarray, config: MusicConfig, unit: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The streaming tracker as a sound card runs it, `unit` frames of audio at a time: its beat
    frames, and the tempo (BPM; NaN before it hears a pulse) it followed at each frame (read after
    each push, so for every frame of that push)."""
    features = StreamingMusicFeatures(config)
    block = unit * config.hop
    beats, tempo = [], []
    for start in range(0, len(samples), block):
        rows = features.push(samples[start : start + block])
        beats.append(rows[:, BEAT] > 0.5)
        tempo += [features.tempo_bpm] * len(rows)
    column = np.concatenate(beats) if beats else np.zeros(0, bool)
    return np.flatnonzero(column), np.asarray(tempo, np.float64)


HEARD_WITHIN = 0.04  # a tracked tempo this close to the new one (or its double or half) has heard it
HEARD_HOLD_S = 2.0  # ... and stays so this long


def tempo_heard_after(tempo: np.ndarray, fps: float, change_s: float, rate: float) -> float:
    """Seconds from a tempo step (the music `rate` times faster from `change_s`) until the tracked
    tempo (BPM per frame) stays within `HEARD_WITHIN` of `rate` times the median it held over the 8 s
    before (or of its double or half) for `HEARD_HOLD_S`; NaN when it never does or held none."""
    change = int(round(change_s * fps))
    before = tempo[max(0, change - int(8 * fps)) : change]
    before = before[np.isfinite(before)]
    if not len(before):
        return float("nan")
    target = rate * float(np.median(before))
    near = np.zeros(len(tempo), bool)
    for octave in (0.5, 1.0, 2.0):
        near |= np.abs(tempo / (octave * target) - 1.0) < HEARD_WITHIN  # NaN compares False
    hold = int(round(HEARD_HOLD_S * fps))
    for t in range(change, len(tempo) - hold + 1):
        if near[t : t + hold].all():
            return (t - change) / fps
    return float("nan")


def alignment_row(with_music: Sequence[np.ndarray], without: Sequence[np.ndarray] | None, beats, fps) -> dict:
    """Per method: alignment with music, against the null, without music, and the two lifts (means over takes)."""
    bas = np.nanmean([beat_align_score(p, b, fps) for p, b in zip(with_music, beats, strict=True)])
    null = np.nanmean([null_alignment(p, b, fps) for p, b in zip(with_music, beats, strict=True)])
    row = {"bas": float(bas), "bas_null": float(null), "lift_over_null": float(bas - null)}
    if without is not None:
        quiet = np.nanmean([beat_align_score(p, b, fps) for p, b in zip(without, beats, strict=True)])
        row.update(bas_without_music=float(quiet), lift_over_no_music=float(bas - quiet))
    return row


def tempo_stepped(audio: np.ndarray, sample_rate: int, change_s: float, rate: float) -> np.ndarray:
    """The recording as is until change_s, then the rest played `rate` times faster (pitch kept)."""
    cut = int(round(change_s * sample_rate))
    rest = librosa.effects.time_stretch(np.asarray(audio[cut:], np.float32), rate=rate)
    return np.concatenate([audio[:cut], rest]).astype(np.float32)


def varispeed_stepped(audio: np.ndarray, sample_rate: int, change_s: float, rate: float) -> np.ndarray:
    """The recording as is until change_s, then the rest played `rate` times faster by resampling (its
    pitch moves with it, as under a DJ's pitch fader or a turntable's); as long as the recording: faster,
    the end padded with silence, slower, cut."""
    audio = np.asarray(audio, np.float32)
    cut = int(round(change_s * sample_rate))
    rest = np.interp(cut + np.arange(0.0, len(audio) - cut, rate), np.arange(len(audio)), audio)
    out = np.zeros(len(audio), np.float32)
    out[:cut] = audio[:cut]
    rest = rest[: len(audio) - cut]  # slower: what does not fit is not played
    out[cut : cut + len(rest)] = rest
    return out


def stepped_beats(beats: np.ndarray, change: float, rate: float) -> np.ndarray:
    """A recording's beats (frames, or seconds with change in seconds) where `tempo_stepped` puts them:
    as they were before `change`, `rate` times closer after it. librosa's offline tracker assumes one
    tempo per recording, so on the stepped audio itself it misses the step (Vibe Ace, a 15 s take
    stepped 1.25x at 7.6 s: its beats 0.467 s apart before, 0.433 after, not 0.373)."""
    b = np.asarray(beats, np.float64)
    return np.where(b < change, b, change + (b - change) / rate)


def there_and_back(lead: np.ndarray) -> np.ndarray:
    """A lead (T, ...) danced forwards, backwards and forwards again (3T frames, no jump at the turns):
    a take long enough to see a step rate settle on either side of a tempo change."""
    lead = np.asarray(lead)
    return np.concatenate([lead, lead[::-1], lead])
