"""Motion beats and Bailando's Beat Align Score.

Bailando (`utils/beat_align_score.py`) works at 60 fps: the mean joint speed is
smoothed with a Gaussian of sigma 5 frames, motion beats are its strict local
minima, and each music beat scores exp(-d^2 / (2 * 3^2)) with d the distance in
frames to the nearest motion beat. Here both widths default to the same
durations at any frame rate (5/60 s and 3/60 s = 50 ms), so at 60 fps the
numbers are Bailando's; pass them in frames to override.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import argrelextrema

BAILANDO_FPS = 60.0
BAILANDO_SMOOTH = 5.0  # frames at 60 fps
BAILANDO_SIGMA = 3.0  # frames at 60 fps


def _frames(value: float | None, bailando_frames: float, fps: float) -> float:
    return bailando_frames * fps / BAILANDO_FPS if value is None else float(value)


def motion_speed(joints: np.ndarray) -> np.ndarray:
    """Mean over joints of the per-frame displacement |p[t+1] - p[t]| (T-1,), metres per frame."""
    joints = np.asarray(joints, dtype=np.float64)
    return np.linalg.norm(joints[1:] - joints[:-1], axis=-1).mean(axis=1)


def motion_beats(joints: np.ndarray, fps: float = 60.0, *, smooth: float | None = None) -> np.ndarray:
    """Frame indices of motion beats: strict local minima of the Gaussian-smoothed `motion_speed`.

    ``smooth`` is the Gaussian sigma in frames (default 5 frames at 60 fps, scaled
    to ``fps``). As in Bailando, index t refers to the step from frame t to t+1.
    """
    speed = gaussian_filter1d(motion_speed(joints), _frames(smooth, BAILANDO_SMOOTH, fps))
    return argrelextrema(speed, np.less)[0]


def beat_align_score(
    joints: np.ndarray,
    music_beats: np.ndarray,
    fps: float = 60.0,
    *,
    sigma: float | None = None,
    smooth: float | None = None,
) -> float:
    """Bailando's Beat Align Score: mean over music beats b of exp(-min_m (m - b)^2 / (2 sigma^2)).

    ``music_beats`` are frame indices at ``fps``; beats at or past the last speed
    sample (T-1) are dropped, as Bailando cuts the music to the motion's length.
    ``sigma`` is in frames (default 3 frames at 60 fps, scaled to ``fps``).
    Returns 0 when the motion has no beats; NaN when no music beat falls inside it.
    """
    joints = np.asarray(joints)
    beats = np.asarray(music_beats, dtype=np.float64)
    beats = beats[beats < len(joints) - 1]
    if len(beats) == 0:
        return float("nan")
    moves = motion_beats(joints, fps, smooth=smooth)
    if len(moves) == 0:
        return 0.0
    return float(np.mean(beat_hits(moves, beats, _frames(sigma, BAILANDO_SIGMA, fps))))


def beat_hits(moves: np.ndarray, music_beats: np.ndarray, sigma: float) -> np.ndarray:
    """Per music beat b, exp(-min_m (m - b)^2 / (2 sigma^2)) to the nearest motion beat m (frames);
    zeros when there are no motion beats."""
    beats = np.asarray(music_beats, dtype=np.float64)
    moves = np.asarray(moves, dtype=np.float64)
    if len(moves) == 0 or len(beats) == 0:
        return np.zeros(len(beats))
    nearest = np.min((moves[None, :] - beats[:, None]) ** 2, axis=1)
    return np.exp(-nearest / (2.0 * sigma**2))


def beat_frames(beat_onehot: np.ndarray) -> np.ndarray:
    """Frame indices of a per-frame beat one-hot (as in the music features' beat channel)."""
    return np.flatnonzero(np.asarray(beat_onehot) > 0.5)
