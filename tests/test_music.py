"""Music features: shape, offline/streaming agreement, beats of a 120 BPM kick, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dany.engine.errors import AudioError
from dany.engine.music.features import (
    MusicConfig,
    StreamingMusicFeatures,
    load_audio,
    music_features,
)
from dany.engine.music.layout import BEAT, CHROMA, MFCC, MUSIC_DIM, ONSET_PEAK, TEMPOGRAM

KICK_MP3 = Path(__file__).resolve().parent / "data" / "808kick120bpm.mp3"  # tests/data/README.md
CONFIG = MusicConfig()  # 24 kHz, 30 fps: hop 800
TOLERANCE = 1e-4  # measured: ~1e-14 on every column; discrete columns identical


def click_track(bpm: float, seconds: float, sample_rate: int, start: float = 0.25) -> np.ndarray:
    """Short decaying 1 kHz clicks every beat, starting at `start` seconds."""
    audio = np.zeros(int(seconds * sample_rate), dtype=np.float32)
    click = np.sin(2 * np.pi * 1000 * np.arange(480) / sample_rate) * np.exp(-np.arange(480) / 100)
    for t0 in np.arange(start, seconds - 0.05, 60.0 / bpm):
        i = int(round(t0 * sample_rate))
        audio[i : i + len(click)] += click.astype(np.float32)
    return audio


@pytest.fixture(scope="module")
def kick() -> np.ndarray:
    return load_audio(KICK_MP3, CONFIG.sample_rate)


@pytest.fixture(scope="module")
def kick_features(kick: np.ndarray) -> np.ndarray:
    return music_features(kick, CONFIG)


def stream(audio: np.ndarray, config: MusicConfig, chunks: list[int]) -> np.ndarray:
    """Push audio through the streaming extractor in the given repeating chunk sizes."""
    extractor = StreamingMusicFeatures(config)
    out, i, j = [], 0, 0
    while i < len(audio):
        n = chunks[j % len(chunks)]
        out.append(extractor.push(audio[i : i + n]))
        i, j = i + n, j + 1
    assert extractor.frames_out == sum(len(o) for o in out)
    return np.concatenate(out)


def test_shape_and_frame_count(kick: np.ndarray, kick_features: np.ndarray) -> None:
    feats = kick_features
    assert MUSIC_DIM == 419
    assert feats.shape == (int(np.ceil(len(kick) / CONFIG.hop)), 419)  # 10 s at 30 fps: 301 frames
    assert feats.dtype == np.float32 and np.isfinite(feats).all()
    assert music_features(kick, CONFIG, n_frames=100).shape == (100, 419)
    assert music_features(kick, CONFIG, n_frames=400).shape == (400, 419)
    assert np.allclose(music_features(kick, CONFIG, n_frames=100), feats[:100])
    # Chroma and tempogram are max-normalised per frame; onset peaks and beats are one-hot.
    assert feats[:, CHROMA].max() <= 1.0 + 1e-6 and feats[100:, TEMPOGRAM][:, 0].min() > 0.99
    assert set(np.unique(feats[:, [ONSET_PEAK, BEAT]])) <= {0.0, 1.0}


@pytest.mark.parametrize("chunks", [[1, 2, 3], [37, 1000, 5], [8 * 800], [12345]])
def test_streaming_matches_offline(kick: np.ndarray, kick_features: np.ndarray, chunks: list[int]) -> None:
    offline = kick_features
    # Sample-sized chunks cost a Python call each, so they get the first two seconds only.
    audio = kick[: 2 * CONFIG.sample_rate + 123] if max(chunks) < 10 else kick
    live = stream(audio, CONFIG, chunks)
    # Streaming emits only complete frames; offline also pads the last partial one.
    assert len(live) == len(audio) // CONFIG.hop
    np.testing.assert_allclose(live, offline[: len(live)], atol=TOLERANCE, rtol=0)
    assert np.array_equal(live[:, [ONSET_PEAK, BEAT]], offline[: len(live), [ONSET_PEAK, BEAT]])


@pytest.mark.parametrize("fps", [24, 25, 60])
def test_streaming_matches_offline_other_frame_rates(fps: int) -> None:
    config = MusicConfig(fps=fps)
    audio = click_track(120, 4.0, config.sample_rate)
    live = stream(audio, config, [333, 4000])
    np.testing.assert_allclose(live, music_features(audio, config)[: len(live)], atol=TOLERANCE, rtol=0)


def test_kick_120bpm_beats_half_a_second_apart(kick_features: np.ndarray) -> None:
    beats = np.flatnonzero(kick_features[:, BEAT]) / CONFIG.fps
    settled = beats[beats > 2.0]  # warm-up: the tracker needs two kicks in its tempogram window
    assert len(settled) >= 14
    np.testing.assert_allclose(np.diff(settled), 0.5, atol=1.5 / CONFIG.fps)
    # Kicks fall on whole half seconds in this file; beats mark them within a frame.
    assert np.abs(settled - np.round(settled * 2) / 2).max() <= 1.0 / CONFIG.fps + 1e-9


@pytest.mark.parametrize("bpm", [90.0, 150.0])
def test_click_track_beats_and_onsets(bpm: float) -> None:
    audio = click_track(bpm, 9.0, CONFIG.sample_rate)
    feats = music_features(audio, CONFIG)
    onsets = np.flatnonzero(feats[:, ONSET_PEAK]) / CONFIG.fps
    clicks = np.arange(0.25, 8.95, 60.0 / bpm)
    assert len(onsets) == len(clicks)
    assert np.abs(onsets - clicks).max() <= 2.0 / CONFIG.fps  # causal: at most two frames late
    beats = np.flatnonzero(feats[:, BEAT]) / CONFIG.fps
    settled = np.diff(beats[beats > 3.0])
    assert np.median(settled) == pytest.approx(60.0 / bpm, abs=1.0 / CONFIG.fps)


def test_silence_has_no_onsets_or_beats() -> None:
    feats = music_features(np.zeros(CONFIG.sample_rate * 3, np.float32), CONFIG)
    assert feats[:, ONSET_PEAK].sum() == 0 and feats[:, BEAT].sum() == 0
    assert np.isfinite(feats[:, MFCC]).all()


def test_config_rejects_fps_that_does_not_divide_rate() -> None:
    with pytest.raises(ValueError, match="multiple of fps"):
        MusicConfig(sample_rate=22050, fps=60)


def test_unreadable_or_missing_file_raises_audio_error(tmp_path) -> None:
    bad = tmp_path / "not_audio.mp3"
    bad.write_text("this is not an mp3\n")
    with pytest.raises(AudioError, match="not_audio.mp3: "):
        load_audio(bad, 24000)
    with pytest.raises(AudioError, match="no such file"):
        load_audio(tmp_path / "missing.ogg", 24000)
    import soundfile as sf

    corrupt = tmp_path / "nan.wav"
    samples = np.zeros(2400, np.float32)
    samples[100:110] = np.nan
    sf.write(corrupt, samples, 24000, subtype="FLOAT")
    with pytest.raises(AudioError, match="nan.wav: 10 samples are not numbers"):
        load_audio(corrupt, 24000)


def test_load_audio_resamples_to_mono_float32(kick: np.ndarray) -> None:
    assert kick.dtype == np.float32 and kick.ndim == 1
    assert len(kick) == pytest.approx(10.0 * CONFIG.sample_rate, abs=2)


def swing_track(bpm: float, seconds: float, rests: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """A loud click on every beat and two softer ones a third and two thirds of a beat after it
    (swing music's subdivisions), silent from `seconds` on; beats numbered in `rests` are left out.
    Returns the audio (seconds + 6 s long) and the beat times."""
    sr = CONFIG.sample_rate
    audio = np.zeros(int((seconds + 6.0) * sr), dtype=np.float32)
    n = np.arange(480)
    click = np.sin(2 * np.pi * 1000 * n / sr) * np.exp(-n / 100)
    period = 60.0 / bpm
    beats = np.arange(0.25, seconds - period, period)
    for k, t0 in enumerate(beats):
        for share, gain in ((0.0, 1.0), (1 / 3, 0.3), (2 / 3, 0.3)):
            if share == 0.0 and k in rests:
                continue
            i = int(round((t0 + share * period) * sr))
            audio[i : i + len(click)] += (gain * click).astype(np.float32)
    return audio, beats


def test_beats_stay_on_the_beat_through_swing_and_a_rest() -> None:
    # Subdivisions a third of a beat from it must not take the beat over, and a beat
    # whose click is missing (a rest) is still marked on the grid (the clock runs on).
    audio, clicks = swing_track(100.0, 24.0, rests=(30, 31))
    beats = np.flatnonzero(music_features(audio, CONFIG)[:, BEAT]) / CONFIG.fps
    settled = beats[(beats > 10.0) & (beats < 23.0)]  # the tempo settles (100 BPM, not 150) by ~9 s
    expected = clicks[(clicks > 10.0) & (clicks < 23.0)]
    assert len(settled) == len(expected)  # one beat per beat, the rests' included
    assert np.abs(settled - expected).max() <= 1.5 / CONFIG.fps


def test_beats_stop_when_the_music_does() -> None:
    audio, _ = swing_track(100.0, 10.0)
    beats = np.flatnonzero(music_features(audio, CONFIG)[:, BEAT]) / CONFIG.fps
    assert (beats > 9.0).sum() >= 1
    assert (beats > 16.0).sum() == 0  # 6 s of silence: the comb's 8 beats are empty after ~5 s


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e30])
def test_broken_samples_are_silence_and_the_beat_comes_back(kick: np.ndarray, bad: float) -> None:
    extractor = StreamingMusicFeatures(CONFIG)
    cut = 5 * CONFIG.sample_rate
    feats = np.concatenate(
        [extractor.push(kick[:cut]), extractor.push(np.full(400, bad)), extractor.push(kick[cut:])]
    )
    assert np.isfinite(feats).all() and extractor.bad_samples == 400
    beats = np.flatnonzero(feats[:, BEAT]) / CONFIG.fps
    assert ((beats > 6.0) & (beats < 10.0)).sum() >= 6  # the kick's beat goes on after the glitch


def test_the_beat_combs_reading_between_frames_reads_the_newest_onset_as_itself() -> None:
    from dany.engine.music.beattracker import _between

    onsets = np.array([0.0, 1.0, 2.0, 3.0])
    at = np.array([3.0, 2.5, 2.0, 0.0, -0.5])
    np.testing.assert_allclose(_between(onsets, at), [3.0, 2.5, 2.0, 0.0, 0.0])


def test_the_tracked_tempo_hears_a_tempo_step_within_a_few_seconds() -> None:
    """Percussion at 110 BPM, 1.25x faster (137.5) from 20 s: the streaming tracker's tempo holds 110
    before the step and reads 137.5 from 2.5 s after it (measured 1.3 s; the features' own tempogram,
    which the tracker read until 2026-12-25, 5.6 s)."""
    from dany.engine.evaluation.musicality import tracked_tempo
    from dany.engine.music.beatgrid import render_percussion

    before = np.arange(0.5, 20.0, 60 / 110)
    after = before[-1] + np.arange(1, 60) * 60 / 137.5
    audio = render_percussion(np.concatenate([before, after[after < 32.0]]), 32.0, CONFIG.sample_rate)
    _, tempo = tracked_tempo(audio, CONFIG)
    fps = CONFIG.fps
    assert np.abs(tempo[12 * fps : 20 * fps] / 110 - 1).max() < 0.04
    assert np.abs(tempo[int(22.5 * fps) :] / 137.5 - 1).max() < 0.04
