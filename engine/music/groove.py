"""Music synthesised on a beat grid, each piece with a kit of its own: more for the models to hear.

The CMU takes have no recorded music, and the training soundtracks were one rendered kick/hi-hat
(`beatgrid.render_percussion`) and one recording fitted to the footwork. A model that has heard
one drum kit steps to that kit: heard through a tempo change its sound moved a little (a hi-hat
on a kick's tail, a pitch a third lower) and the partner stepped less. A `Kit` is drawn at random
(kick pitch and decay, hi-hat length and level, eighths or sixteenths, a backbeat clap, a bass
line, chord stabs on a progression; any of them may be absent, but not all that mark the beat),
and `render_groove` plays it on the grid. `speed` plays the same kit varispeed, as a DJ's pitch
fader does: every pitch times `speed`, every decay divided by it (the grid is already the
faster one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_SCALE_STEPS = (0, 2, 3, 5, 7, 8, 10)  # degrees a progression moves by (semitones, natural minor)


@dataclass(frozen=True)
class Kit:
    """One piece's sounds; gains 0 leave a part out."""

    kick_gain: float
    kick_hz: float  # the sweep's start; it falls to a third of it
    kick_decay_s: float
    hat_gain: float
    hat_decay_s: float
    hat_subdivision: int  # hats per beat: 1 on the off-beat, 2 on the sixteenths between
    clap_gain: float  # on every other beat
    clap_decay_s: float
    bass_gain: float  # on every other beat, the chord's root two octaves down
    chord_gain: float
    chord_decay_s: float
    chord_every: int  # a stab every this many beats
    root_hz: float
    progression: tuple[int, ...]  # semitones above the root, one chord per four beats
    minor: bool
    level: float  # the piece's peak

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Kit:
        kick = float(rng.uniform(0.5, 1.0)) if rng.random() < 0.8 else 0.0
        bass = float(rng.uniform(0.3, 0.8)) if rng.random() < 0.6 or not kick else 0.0
        # the hats stay under what marks the beat: the loudest onsets are the dance's steps
        hat = float(rng.uniform(0.1, 0.6) * max(kick, bass)) if rng.random() < 0.8 else 0.0
        return cls(
            kick_gain=kick,
            kick_hz=float(rng.uniform(90.0, 220.0)),
            kick_decay_s=float(rng.uniform(0.04, 0.2)),
            hat_gain=hat,
            hat_decay_s=float(rng.uniform(0.006, 0.04)),
            hat_subdivision=int(rng.choice((1, 1, 2))),
            clap_gain=float(rng.uniform(0.2, 0.7)) if rng.random() < 0.5 else 0.0,
            clap_decay_s=float(rng.uniform(0.04, 0.12)),
            bass_gain=bass,
            chord_gain=float(rng.uniform(0.1, 0.5)) if rng.random() < 0.6 else 0.0,
            chord_decay_s=float(rng.uniform(0.1, 0.6)),
            chord_every=int(rng.choice((1, 2, 4))),
            root_hz=float(220.0 * 2.0 ** (rng.integers(-5, 7) / 12.0)),
            progression=tuple(int(rng.choice(_SCALE_STEPS)) for _ in range(4)),
            minor=bool(rng.random() < 0.5),
            level=float(rng.uniform(0.3, 0.9)),
        )


def _kick(kit: Kit, sr: int, speed: float) -> np.ndarray:
    decay = kit.kick_decay_s / speed
    t = np.arange(int(min(0.5, 5 * decay) * sr)) / sr
    start = kit.kick_hz * speed
    freq = start / 3 + (start - start / 3) * np.exp(-t / (0.03 / speed))
    return np.sin(2 * np.pi * np.cumsum(freq) / sr) * np.exp(-t / decay)


def _noise_burst(decay_s: float, sr: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(int(5 * decay_s * sr)) / sr
    return np.diff(rng.standard_normal(len(t) + 1)) / 2.0 * np.exp(-t / decay_s)


def _tone(freqs: list[float], decay_s: float, sr: int) -> np.ndarray:
    t = np.arange(int(min(1.5, 4 * decay_s) * sr)) / sr
    attack = np.minimum(1.0, t / 0.005)
    wave = sum(np.sin(2 * np.pi * f * t) + 0.3 * np.sin(4 * np.pi * f * t) for f in freqs)
    return wave / max(1, len(freqs)) * attack * np.exp(-t / decay_s)


def _add(out: np.ndarray, sound: np.ndarray, t0: float, sr: int) -> None:
    start = int(round(t0 * sr))
    if 0 <= start < len(out):
        seg = sound[: len(out) - start]
        out[start : start + len(seg)] += seg


def render_groove(
    beat_times: np.ndarray, duration_s: float, sample_rate: int, kit: Kit, *, speed: float = 1.0
) -> np.ndarray:
    """Mono float32 track of round(duration_s * sample_rate) samples: the kit played on the beats."""
    if speed <= 0:
        raise ValueError(f"speed must be positive, got {speed}")
    sr = sample_rate
    out = np.zeros(int(round(duration_s * sr)))
    beats = np.sort(np.asarray(beat_times, dtype=np.float64))
    rng = np.random.default_rng(int(kit.kick_hz * 1000))  # the same noise for the same kit
    kick = _kick(kit, sr, speed)
    hat = _noise_burst(kit.hat_decay_s / speed, sr, rng)
    clap = _noise_burst(kit.clap_decay_s / speed, sr, rng)
    third = 3 if kit.minor else 4
    for k, t0 in enumerate(beats):
        gap = beats[k + 1] - t0 if k + 1 < len(beats) else (beats[k] - beats[k - 1] if k else 0.5)
        root = kit.root_hz * speed * 2.0 ** (kit.progression[(k // 4) % len(kit.progression)] / 12.0)
        if kit.kick_gain:
            _add(out, kit.kick_gain * kick, t0, sr)
        if kit.hat_gain:
            for j in range(kit.hat_subdivision):
                _add(out, kit.hat_gain * hat, t0 + gap * (0.5 + j) / kit.hat_subdivision, sr)
        if kit.clap_gain and k % 2 == 1:
            _add(out, kit.clap_gain * clap, t0, sr)
        if kit.bass_gain and k % 2 == 0:
            _add(out, kit.bass_gain * _tone([root / 4], 0.25 / speed, sr), t0, sr)
        if kit.chord_gain and k % kit.chord_every == 0:
            chord = [root, root * 2.0 ** (third / 12.0), root * 2.0 ** (7 / 12.0)]
            _add(out, kit.chord_gain * _tone(chord, kit.chord_decay_s / speed, sr), t0, sr)
    peak = np.abs(out).max(initial=0.0)
    if peak > 0:
        out *= kit.level / peak
    return out.astype(np.float32)
