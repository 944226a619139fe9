"""Music features for a take: from an audio file, or a percussion track on the couple's beat.

A whole recording is known before the dance starts, so its beat column holds its
beats as librosa's offline tracker finds them (`recording_features`), not as the
streaming tracker marks them while listening; every other feature is the streaming
extractor's. A live sound-card input has only the streaming tracker's beats.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import librosa
import numpy as np

from dany.engine.motion.take import Take
from dany.engine.music.beatgrid import beat_grid, render_percussion
from dany.engine.music.features import MusicConfig, load_audio, music_features
from dany.engine.music.layout import BEAT


def offline_beats(audio: np.ndarray, sample_rate: int, fps: float) -> np.ndarray:
    """Beat frame indices (at fps) of a recording by librosa's offline tracker."""
    _, beats = librosa.beat.beat_track(y=np.asarray(audio, np.float32), sr=sample_rate, units="time")
    return np.round(np.asarray(beats, np.float64) * fps).astype(int)


def known_beats(audio: np.ndarray, config: MusicConfig, n_frames: int | None = None) -> np.ndarray:
    """A whole recording's beat column (n_frames,) bool at config.fps by the offline tracker, audio
    at config.sample_rate; n_frames defaults to the recording's length in frames."""
    if n_frames is None:
        n_frames = max(1, int(round(len(audio) / config.hop)))
    return beat_column(offline_beats(audio, config.sample_rate, config.fps), n_frames)


def beat_column(beats: np.ndarray, n_frames: int) -> np.ndarray:
    """Beat frames (rounded to whole frames) as a beat column (n_frames,) bool; beats outside it dropped."""
    beats = np.round(np.asarray(beats, np.float64)).astype(int)
    column = np.zeros(n_frames, dtype=bool)
    column[beats[(beats >= 0) & (beats < n_frames)]] = True
    return column


def recording_features(
    audio: np.ndarray, config: MusicConfig, n_frames: int, beats: np.ndarray | None = None
) -> np.ndarray:
    """(n_frames, 419) features of a whole recording, its beat column from the offline tracker (or
    its `beats`, frames, where the caller has them already: `offline_beats`)."""
    feats = music_features(audio, config, n_frames=n_frames)
    feats[:, BEAT] = known_beats(audio, config, n_frames) if beats is None else beat_column(beats, n_frames)
    return feats


def percussion_for(take: Take) -> np.ndarray:
    """Audio of a kick/hi-hat track on the beat grid derived from the take's footwork."""
    cfg = MusicConfig(fps=int(round(take.fps)))
    grid = beat_grid(take.lead, take.partner, take.fps)
    return render_percussion(grid.beat_times, take.duration, cfg.sample_rate)


def features_for(take: Take, audio_file: str | Path | None = None) -> np.ndarray:
    """(T, 419) features at the take's frame rate, from audio_file or the derived percussion."""
    cfg = MusicConfig(fps=int(round(take.fps)))
    audio = load_audio(audio_file, cfg.sample_rate) if audio_file else percussion_for(take)
    return recording_features(audio, cfg, len(take))


def attach_music(takes: Sequence[Take]) -> list[Take]:
    """Takes without music get features of the percussion on their own beat grid."""
    for take in takes:
        if take.music is None:
            take.music = features_for(take)
    return list(takes)
