"""Beat grid from footwork: tempo and phase of synthetic stepping, and the percussion render."""

from __future__ import annotations

import numpy as np
import pytest

from dany.engine.music.beatgrid import beat_grid, render_percussion

LEFT_FOOT, RIGHT_FOOT = (7, 10), (8, 11)  # ankle, toe


def stepping(bpm: float, seconds: float, fps: float, first: float, skip: tuple[int, ...] = ()) -> np.ndarray:
    """Joints (T,24,3) of a dancer stepping forward, feet alternating, landing on each beat.

    Beats whose count (0-7 in a bar of eight) is in `skip` have no step, as in salsa.
    """
    t = np.arange(int(seconds * fps)) / fps
    joints = np.zeros((len(t), 24, 3))
    joints[:, :, 1] = 0.9  # body above the floor; only the feet matter here
    period = 60.0 / bpm
    swing = 0.6 * period
    pos = {0: np.zeros(len(t)), 1: np.zeros(len(t))}
    lift = {0: np.zeros(len(t)), 1: np.zeros(len(t))}
    for k, land in enumerate(np.arange(first, seconds, period)):
        if k % 8 in skip:
            continue
        foot = k % 2
        s = np.clip((t - (land - swing)) / swing, 0.0, 1.0)
        pos[foot] += 0.3 * (1 - np.cos(np.pi * s)) / 2  # the foot travels 0.3 m, easing in and out
        lift[foot] += 0.05 * np.sin(np.pi * s)
    for foot, joint_ids in enumerate((LEFT_FOOT, RIGHT_FOOT)):
        for j in joint_ids:
            joints[:, j, 0] = 0.1 if foot == 0 else -0.1
            joints[:, j, 1] = lift[foot] + (0.0 if j in (10, 11) else 0.08)
            joints[:, j, 2] = pos[foot] + (0.12 if j in (10, 11) else 0.0)
    return joints.astype(np.float32)


@pytest.mark.parametrize("bpm, fps", [(96.0, 30.0), (120.0, 60.0), (164.0, 120.0), (187.0, 30.0)])
def test_recovers_tempo_and_phase_of_stepping(bpm: float, fps: float) -> None:
    first = 0.37
    lead = stepping(bpm, 16.0, fps, first)
    grid = beat_grid(lead, None, fps)
    assert grid.bpm == pytest.approx(bpm, rel=0.01)
    landings = np.arange(first, 16.0, 60.0 / bpm)
    # Each beat sits on a landing (the foot decelerates just before touching down); the
    # grid also covers the start of the take, before the first step.
    stepped = grid.beat_times[grid.beat_times > first - 0.1]
    err = np.abs(stepped[:, None] - landings[None, :]).min(axis=1)
    assert err.max() < 0.06 and len(stepped) == len(landings)
    assert 0.0 <= grid.phase_s < 60.0 / bpm and grid.beat_times[0] == pytest.approx(grid.phase_s)


def test_salsa_pattern_of_couple_reads_at_beat_rate() -> None:
    bpm, fps = 180.0, 60.0
    lead = stepping(bpm, 14.0, fps, 0.2, skip=(3, 7))  # steps on 1-2-3, 5-6-7
    partner = stepping(bpm, 14.0, fps, 0.2, skip=(3, 7))[:, :, ::-1].copy()
    grid = beat_grid(lead, partner, fps)
    assert grid.bpm == pytest.approx(bpm, rel=0.01)
    assert np.diff(grid.beat_times) == pytest.approx(60.0 / grid.bpm)


def test_rejects_motion_too_short_or_still() -> None:
    with pytest.raises(ValueError, match="too little"):
        beat_grid(np.zeros((300, 24, 3), np.float32), None, 30.0)
    with pytest.raises(ValueError, match="frames"):
        beat_grid(stepping(120, 5, 30, 0.1), stepping(120, 4, 30, 0.1), 30.0)


def test_render_percussion_length_and_peaks_on_beats() -> None:
    sr = 24000
    beats = np.arange(0.25, 4.0, 0.5)
    audio = render_percussion(beats, 4.2, sr)
    assert audio.shape == (int(round(4.2 * sr)),) and audio.dtype == np.float32
    assert np.abs(audio).max() <= 1.0
    env = np.abs(audio)
    for b in beats:
        i = int(b * sr)
        before = env[i - 240 : i - 10].max()  # the previous off-beat hat has died out by then
        assert env[i : i + 480].max() > 0.5 > 5 * before
    offbeat = int(0.5 * sr)  # hi-hat halfway between the first two beats
    assert env[offbeat : offbeat + 240].max() > 0.1
    assert render_percussion(np.array([]), 1.0, sr).shape == (sr,)
