"""Music features for a take: from an audio file, or a percussion track on the couple's beat."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dany.engine.motion.take import Take
from dany.engine.music.beatgrid import beat_grid, render_percussion
from dany.engine.music.features import MusicConfig, load_audio, music_features


def percussion_for(take: Take) -> np.ndarray:
    """Audio of a kick/hi-hat track on the beat grid derived from the take's footwork."""
    cfg = MusicConfig(fps=int(round(take.fps)))
    grid = beat_grid(take.lead, take.partner, take.fps)
    return render_percussion(grid.beat_times, take.duration, cfg.sample_rate)


def features_for(take: Take, audio_file: str | Path | None = None) -> np.ndarray:
    """(T, 419) features at the take's frame rate, from audio_file or the derived percussion."""
    cfg = MusicConfig(fps=int(round(take.fps)))
    audio = load_audio(audio_file, cfg.sample_rate) if audio_file else percussion_for(take)
    return music_features(audio, cfg, n_frames=len(take))


def attach_music(takes: Sequence[Take]) -> list[Take]:
    """Takes without music get features of the percussion on their own beat grid."""
    for take in takes:
        if take.music is None:
            take.music = features_for(take)
    return list(takes)
