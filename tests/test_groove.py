"""Synthesised training music: every kit pulses at the grid's tempo, and varispeed moves its pitch."""

from dataclasses import replace

import numpy as np
import pytest

from dany.engine.music.features import MusicConfig, music_features
from dany.engine.music.groove import Kit, render_groove
from dany.engine.music.layout import ONSET_STRENGTH

SR = MusicConfig().sample_rate


def _beats(bpm: float, duration: float) -> np.ndarray:
    return np.arange(0.25, duration - 0.1, 60.0 / bpm)


def _pulse(onset: np.ndarray, bpm: float) -> float:
    """Strength of the onset envelope's periodicity at a tempo (its Fourier magnitude there)."""
    t = np.arange(len(onset)) / 30.0
    return float(abs(np.exp(-2j * np.pi * bpm / 60.0 * t) @ (onset - onset.mean())))


def test_every_kit_pulses_at_the_grids_tempo():
    rng = np.random.default_rng(3)
    for bpm in (130.0, 175.0, 230.0):
        beats = _beats(bpm, 10.0)
        for _ in range(6):
            kit = Kit.draw(rng)
            audio = render_groove(beats, 10.0, SR, kit)
            assert audio.shape == (10 * SR,) and audio.dtype == np.float32
            assert np.abs(audio).max() == pytest.approx(kit.level, rel=1e-5)
            onset = music_features(audio, MusicConfig(), n_frames=300)[:, ONSET_STRENGTH]
            others = np.median([_pulse(onset, b) for b in np.arange(70.0, 300.0, 7.3)])
            # on the beat or on the eighths (hats between the beats can cancel the beat's own pulse)
            assert max(_pulse(onset, bpm), _pulse(onset, 2 * bpm)) > 5 * others, (bpm, kit)


def test_kits_differ_and_one_kit_sounds_the_same_every_time():
    rng = np.random.default_rng(0)
    a, b = Kit.draw(rng), Kit.draw(rng)
    beats = _beats(180.0, 4.0)
    assert not np.allclose(render_groove(beats, 4.0, SR, a), render_groove(beats, 4.0, SR, b))
    np.testing.assert_array_equal(render_groove(beats, 4.0, SR, a), render_groove(beats, 4.0, SR, a))


def _centroid(audio: np.ndarray) -> float:
    power = np.abs(np.fft.rfft(audio)) ** 2
    freqs = np.fft.rfftfreq(len(audio), 1.0 / SR)
    return float((power * freqs).sum() / power.sum())


def test_varispeed_plays_the_kit_higher_by_the_rate():
    # tones only (noise has no pitch to move): a bass and chords on every beat
    kit = replace(Kit.draw(np.random.default_rng(1)), kick_gain=0.0, hat_gain=0.0, clap_gain=0.0)
    kit = replace(kit, bass_gain=0.6, chord_gain=0.4, chord_every=1)
    beats = _beats(160.0, 6.0)
    plain = render_groove(beats, 6.0, SR, kit)
    faster = render_groove(beats / 1.25, 6.0 / 1.25, SR, kit, speed=1.25)
    assert _centroid(faster) / _centroid(plain) == pytest.approx(1.25, rel=0.05)
    with pytest.raises(ValueError, match="speed"):
        render_groove(beats, 6.0, SR, kit, speed=0.0)
