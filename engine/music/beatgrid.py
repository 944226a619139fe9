"""A regular beat grid from a couple's footwork, and a percussion track to play it.

The CMU salsa takes have no recorded music. Steps land on the beat, so the
moments a foot comes to rest (its speed falling) form an onset envelope whose
periodicity is the tempo: the peak of the envelope's Fourier magnitude over the
BPM range, and the phase is the angle of the same coefficient. Fourier rather
than autocorrelation because the left and right feet move differently (one
travels, the other rocks in place), which puts a strong autocorrelation peak at
two steps; on the CMU takes the Fourier peak sits at the step rate (164-187 BPM)
and the two-step rate is a weaker sub-peak. The salsa pattern (steps on 1-2-3,
5-6-7) still peaks at the beat: six of eight beats add in phase.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from dany.engine.motion.skeleton import FEET

# Left foot (ankle, toe) and right foot (ankle, toe), from FEET = (7, 8, 10, 11).
_FOOT_JOINTS: tuple[tuple[int, int], ...] = ((FEET[0], FEET[2]), (FEET[1], FEET[3]))
_SMOOTH_S = 0.03  # speed smoothing; short enough for steps at 200 BPM (0.3 s apart)


@dataclass(frozen=True, eq=False)
class BeatGrid:
    """A constant-tempo grid: beats at phase_s + k * 60 / bpm inside the take."""

    bpm: float
    phase_s: float  # time of the first beat, in [0, 60 / bpm)
    beat_times: np.ndarray  # (B,) float64 seconds


def footfall_envelope(joints: np.ndarray, fps: float) -> np.ndarray:
    """Per-frame footfall strength (T,) of one dancer: the summed deceleration of each foot.

    A landing foot goes from moving to still, so its speed drops; lifting a foot
    (speed rising) is not a footfall and is ignored. Each foot is scaled to unit
    mean, so neither foot nor dancer drowns the other with bigger steps.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (24, 3):
        raise ValueError(f"joints must be (T, 24, 3), got {joints.shape}")
    if joints.shape[0] < 3:
        return np.zeros(joints.shape[0])
    sigma = max(_SMOOTH_S * fps, 0.5)
    env = np.zeros(joints.shape[0])
    for ankle, toe in _FOOT_JOINTS:
        foot = 0.5 * (joints[:, ankle] + joints[:, toe])  # (T, 3)
        speed = np.linalg.norm(np.gradient(foot, axis=0), axis=-1) * fps
        speed = gaussian_filter1d(speed, sigma)
        foot_env = np.maximum(0.0, -np.gradient(speed))
        mean = foot_env.mean()
        # Each foot to unit mean: in many figures one foot travels further than the
        # other, and unequal feet put a peak at half the step rate.
        env += foot_env / mean if mean > 0 else foot_env
    return env


def _fourier(env: np.ndarray, fps: float, bpms: np.ndarray) -> np.ndarray:
    """Fourier coefficient of the (mean-removed) envelope at each candidate BPM."""
    x = env - env.mean()
    t = np.arange(len(x)) / fps
    return np.exp(-2j * np.pi * np.outer(bpms / 60.0, t)) @ x  # (n_bpm,)


def beat_grid(
    lead: np.ndarray,
    partner: np.ndarray | None,
    fps: float,
    *,
    min_bpm: float = 70.0,
    max_bpm: float = 200.0,
) -> BeatGrid:
    """Estimate a constant tempo and phase from the lead's (and partner's) footwork.

    lead, partner: (T, 24, 3) joints in metres, SMPL-24 order, at `fps`.
    """
    if not 0 < min_bpm < max_bpm:
        raise ValueError(f"need 0 < min_bpm < max_bpm, got {min_bpm}, {max_bpm}")
    env = footfall_envelope(lead, fps)
    if partner is not None:
        if len(partner) != len(lead):
            raise ValueError(f"lead has {len(lead)} frames but partner has {len(partner)}")
        env = env + footfall_envelope(partner, fps)
    duration = len(env) / fps
    if duration * min_bpm / 60.0 < 2 or not env.any():
        raise ValueError(f"{duration:.2f} s of motion without steps is too little to find a tempo")
    # A coarse grid finds the peak, a fine one around it pins it to 0.01 BPM.
    coarse = np.arange(min_bpm, max_bpm + 0.5, 0.5)
    best = coarse[int(np.argmax(np.abs(_fourier(env, fps, coarse))))]
    fine = np.arange(max(min_bpm, best - 1.0), min(max_bpm, best + 1.0) + 0.005, 0.01)
    coef = _fourier(env, fps, fine)
    i = int(np.argmax(np.abs(coef)))
    bpm = float(fine[i])
    period = 60.0 / bpm
    # env ~ sum of pulses at phase + k*period gives angle(coef) = -2*pi*phase/period.
    phase = float((-np.angle(coef[i]) / (2 * np.pi) * period) % period)
    beat_times = np.arange(phase, duration, period)
    return BeatGrid(bpm=bpm, phase_s=phase, beat_times=beat_times)


def _kick(sample_rate: int) -> np.ndarray:
    """A synthetic bass drum: a sine sweeping 150 -> 45 Hz under a fast decay."""
    t = np.arange(int(0.25 * sample_rate)) / sample_rate
    freq = 45.0 + 105.0 * np.exp(-t / 0.03)
    phase = 2 * np.pi * np.cumsum(freq) / sample_rate
    return np.sin(phase) * np.exp(-t / 0.08)


def _hat(sample_rate: int) -> np.ndarray:
    """A synthetic closed hi-hat: differenced (high-passed) noise with a 15 ms decay."""
    n = int(0.06 * sample_rate)
    noise = np.random.default_rng(0).standard_normal(n + 1)
    t = np.arange(n) / sample_rate
    return 0.5 * np.diff(noise) / 2.0 * np.exp(-t / 0.015)


def render_percussion(beat_times: np.ndarray, duration_s: float, sample_rate: int) -> np.ndarray:
    """Mono float32 track of round(duration_s * sample_rate) samples: kick on beats, hi-hat between."""
    n = int(round(duration_s * sample_rate))
    out = np.zeros(n)
    beats = np.sort(np.asarray(beat_times, dtype=np.float64))
    offbeats = 0.5 * (beats[1:] + beats[:-1])
    for times, sound in ((beats, _kick(sample_rate)), (offbeats, _hat(sample_rate))):
        for t0 in times:
            start = int(round(t0 * sample_rate))
            if 0 <= start < n:
                seg = sound[: n - start]
                out[start : start + len(seg)] += seg
    peak = np.abs(out).max(initial=0.0)
    # Overlapping tails at fast tempi can pass 1; scale down only then, never up.
    if peak > 0.9:
        out *= 0.9 / peak
    return out.astype(np.float32)
