"""Music for training and for judging: fitting a recording to a beat grid, time warps, beat alignment."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dany.engine.evaluation.musicality import (
    NULL_SHIFTS,
    alignment_row,
    beat_f1,
    null_alignment,
    shifted,
    stepped_beats,
    tempo_stepped,
)
from dany.engine.motion.skeleton import FEET
from dany.engine.motion.take import Take
from dany.engine.motion.timewarp import time_warp, warp_take
from dany.engine.music.beatgrid import BeatGrid, render_percussion
from dany.engine.music.features import MusicConfig, load_audio, music_features
from dany.engine.music.fitting import TrackBeats, fit_to_grid, stretch_rate
from dany.engine.music.layout import ONSET_PEAK

FPS = 30.0
SR = 24000
KICK = Path(__file__).resolve().parent / "data" / "808kick120bpm.mp3"


def bouncing(beat_frames: np.ndarray, n: int) -> np.ndarray:
    """A dancer (T,24,3) whose body bobs down and comes to rest on each beat frame (speed minima there)."""
    t = np.arange(n, dtype=np.float64)
    speed = np.ones(n)
    for b in beat_frames:
        speed -= 0.9 * np.exp(-0.5 * ((t - b) / 1.5) ** 2)
    y = np.cumsum(speed) * 0.01
    joints = np.zeros((n, 24, 3))
    joints[:, :, 1] = y[:, None]
    return joints


def test_beat_f1_counts_one_to_one_matches_inside_the_window():
    ref = np.arange(0, 10, 0.5)
    assert beat_f1(ref + 0.03, ref) == (1.0, 1.0, 1.0)
    p, r, f = beat_f1(ref + 0.2, ref)  # every beat outside +-70 ms
    assert f == 0.0
    doubled = np.sort(np.concatenate([ref, ref + 0.25]))
    p, r, f = beat_f1(doubled, ref)
    assert (p, r) == (0.5, 1.0) and f == pytest.approx(2 / 3)


def test_motion_on_the_beat_beats_the_shifted_null_and_motion_off_it_does_not():
    beats = np.arange(15, 600, 15)  # 120 BPM at 30 fps
    on = bouncing(beats, 600)
    off = bouncing(shifted(beats, 0.5), 600)
    row = alignment_row([on], [off], [beats], FPS)
    assert row["bas"] > 0.7 and row["lift_over_null"] > 0.3
    assert row["lift_over_no_music"] > 0.3  # "without music" here: the off-beat dancer
    assert null_alignment(off, beats, FPS) > 0.3  # the off-beat dancer sits on a shifted grid
    assert len(NULL_SHIFTS) == 3


def stepping(step_frames: np.ndarray, n: int, lift: float = 0.12) -> np.ndarray:
    """A dancer (T,24,3) stepping with each foot in turn: a foot rises `lift` m and comes down on each frame."""
    joints = np.zeros((n, 24, 3))
    joints[:, :, 1] = 0.5
    joints[:, list(FEET), 1] = 0.02
    last = 0
    for i, s in enumerate(np.asarray(step_frames, int)):
        side = i % 2  # FEET: left ankle, right ankle, left toe, right toe
        t = np.arange(last, s + 1)
        bump = lift * np.sin(np.pi * (t - last) / max(1, s - last))
        for j in (FEET[side], FEET[side + 2]):
            joints[t, j, 1] = 0.02 + bump
        last = s
    return joints


def test_steps_are_counted_in_bins_from_the_step_and_only_where_the_lead_was_danced():
    from dany.engine.evaluation.tempo_following import binned_steps

    steps = np.arange(10, 900, 15)  # 2 steps a second over 30 s
    counts = binned_steps(stepping(steps, 900), FPS, change_s=25.0, edges=(-6, 0, 1, 2, 4, 8))
    # -6..0 s: 12 steps; 0-1, 1-2: 2 each; 2-4: 4; 4-8 runs past the take's end (29 s): not danced
    assert counts[:4].tolist() == [12.0, 2.0, 2.0, 4.0] and np.isnan(counts[4])
    # a body that bobs on every beat but keeps its feet down makes no steps
    assert np.nansum(binned_steps(bouncing(steps, 900), FPS, change_s=15.0)) == 0.0


def test_a_partner_stepping_faster_from_a_second_after_the_step_follows_within_two_seconds():
    from dany.engine.evaluation.tempo_following import EDGES_S, FOLLOW_S, binned_steps, played_faster, pooled

    assert FOLLOW_S == 2.0
    change, n = 20.0, 1200  # 40 s
    control, step, lagging, at_once = [], [], [], []
    for k in range(8):  # eight pairs, each a few frames off the others
        calm = np.arange(5 + k, n, 15)  # 2 steps a second throughout
        quick = np.concatenate([calm[calm < 630], np.arange(630 + k, n, 12)])  # 2.5 from 1 s after
        slow = np.concatenate([calm[calm < 780], np.arange(780 + k, n, 12)])  # 2.5 from 6 s after
        control.append(binned_steps(stepping(calm, n), FPS, change))
        step.append(binned_steps(stepping(quick, n), FPS, change))
        lagging.append(binned_steps(stepping(slow, n), FPS, change))
        at_once.append(binned_steps(played_faster(stepping(calm, n), change * FPS, 1.25), FPS, change))
    res = pooled(np.array(step), np.array(control), 1.25, at_once=np.array(at_once))
    # the controls played 1.25x faster from the step: 1.25x at once, in the first 2 s too
    assert res["at_once_late"] == pytest.approx(1.25, abs=0.04)
    assert res["at_once_early"] == pytest.approx(1.25, abs=0.15)
    assert res["before"] == pytest.approx(1.0, abs=0.02) and res["runs"] == 8
    assert res["late"] == pytest.approx(1.25, abs=0.04)  # from 2 s on: the asked rate
    assert res["late_lo"] <= res["late"] <= res["late_hi"] and res["late_hi"] - res["late_lo"] < 0.1
    assert 1.0 < res["early"] < 1.25  # half of the first 2 s at the old pace
    assert res["control"][EDGES_S.index(4.0)] == pytest.approx(2.0, abs=0.1)
    assert res["step"][EDGES_S.index(4.0)] == pytest.approx(2.5, abs=0.1)  # 4-6 s
    # one that takes 6 s falls short of the asked rate from 2 s on, and is flat in the first 2 s
    late = pooled(np.array(lagging), np.array(control), 1.25)
    assert late["early"] == pytest.approx(1.0, abs=0.05) and late["late"] < 1.2


def test_played_faster_keeps_the_frames_before_the_change_and_runs_out_sooner():
    from dany.engine.evaluation.tempo_following import played_faster

    ramp = np.arange(100, dtype=np.float64)[:, None]  # each frame says where it came from
    out = played_faster(ramp, change=40.0, rate=1.25)
    assert len(out) == 40 + 48  # 59 frames after the change, played in 47.2
    np.testing.assert_array_equal(out[:41, 0], ramp[:41, 0])
    np.testing.assert_allclose(out[40:, 0], 40 + 1.25 * np.arange(48))


def test_varispeed_plays_the_rest_faster_and_keeps_the_length():
    from dany.engine.evaluation.musicality import varispeed_stepped

    audio = np.linspace(0.0, 1.0, 1001, dtype=np.float32)  # a ramp: each sample says where it came from
    out = varispeed_stepped(audio, 100, change_s=4.0, rate=1.25)
    assert len(out) == len(audio)
    np.testing.assert_array_equal(out[:400], audio[:400])
    np.testing.assert_allclose(out[400:880], (400 + 1.25 * np.arange(480)) / 1000, atol=1e-6)  # 1.25 on each
    assert np.all(out[881:] == 0.0)  # the recording ran out sooner


def test_a_lead_that_hears_the_step_dances_on_faster_from_it():
    from dany.engine.evaluation.musicality import there_and_back
    from dany.engine.evaluation.tempo_following import stepped_lead

    lead = np.arange(100, dtype=np.float64)[:, None] * np.ones((1, 3))
    quick = stepped_lead(lead, 120.0, 1.25)
    steady = there_and_back(lead)
    assert quick.shape == steady.shape
    np.testing.assert_array_equal(quick[:121], steady[:121])
    source = np.concatenate([steady, lead[::-1]])[:, 0]
    np.testing.assert_allclose(
        quick[200::4, 0], source[220::5][: len(quick[200::4])]
    )  # 5 of its frames every 4


def test_percussion_for_a_tempo_step_plays_the_new_grid_to_the_end():
    from dany.engine.evaluation.tempo_following import change_points, percussion_piece

    take = Take("t", stepping(np.arange(10, 300, 12), 300), FPS, stepping(np.arange(16, 300, 12), 300))
    frames = 900
    changes = change_points(frames, FPS)
    assert changes == [12.0, 18.0]
    piece = percussion_piece(take, frames, changes, 1.25, SR)
    period = np.median(np.diff(piece.beats))
    for change in changes:
        audio, beats = piece.stepped[change]
        assert len(audio) == len(piece.audio) == 30 * SR
        after = np.diff(beats[beats > change * FPS + period])
        assert np.allclose(after, period / 1.25, atol=1e-6)  # 1.25x faster from the step to the end
        assert beats.max() > (30.0 - 60.0 / 1.25 / 100) * FPS - period
        assert np.array_equal(beats[beats < change * FPS], piece.beats[piece.beats < change * FPS])


def test_time_warp_plays_the_same_motion_faster():
    x = np.linspace(0, 1, 101)[:, None]
    fast = time_warp(x, 1.25)
    assert len(fast) == 81 and fast[-1, 0] == pytest.approx(1.0)
    np.testing.assert_allclose(np.diff(fast[:, 0]), 0.0125, atol=1e-9)
    lead = np.zeros((100, 24, 3), np.float32)
    take = warp_take(Take("t", lead, FPS, lead.copy()), 0.8)
    assert len(take) == 124 and take.partner.shape == take.lead.shape and take.name == "t@0.8"


def test_stretch_rate_picks_one_or_two_steps_per_beat():
    assert stretch_rate(100.0, 110.0) == pytest.approx(1.1)
    assert stretch_rate(104.0, 175.0) == pytest.approx(175.0 / 208.0)  # a beat for every two steps


def test_a_fitted_recording_puts_its_beats_on_the_grid():
    audio = load_audio(KICK, SR)  # the 808 loop: a kick every 0.5 s
    track = TrackBeats.track(audio, SR)
    assert track.bpm == pytest.approx(120.0, rel=0.03)
    grid = BeatGrid(bpm=150.0, phase_s=0.3, beat_times=np.arange(0.3, 6.0, 0.4))
    fitted = fit_to_grid(track, grid, 6.0)
    assert len(fitted) == 6 * SR
    again = TrackBeats.track(fitted, SR)
    assert again.bpm == pytest.approx(150.0, rel=0.05)
    # the fitted kicks land near the grid's beats
    _, _, f1 = beat_f1(again.beat_times, grid.beat_times, tolerance=0.08)
    assert f1 > 0.7


def test_percussion_and_fitted_music_are_not_the_same_soundtrack():
    grid = BeatGrid(bpm=150.0, phase_s=0.3, beat_times=np.arange(0.3, 4.0, 0.4))
    track = TrackBeats.track(load_audio(KICK, SR), SR)
    perc = render_percussion(grid.beat_times, 4.0, SR)
    music = fit_to_grid(track, grid, 4.0, first_beat=3)
    assert len(perc) == len(music) and not np.allclose(perc, music)


def test_training_variants_warp_each_take_under_every_soundtrack_and_cache_them(tmp_path, monkeypatch):
    from dany.engine.motion.files import read_npz
    from dany.engine.training import variants

    take = read_npz(Path(__file__).resolve().parents[1] / "data" / "cmu_salsa" / "take_10.npz")
    take = Take("t10", take.lead[:150], take.fps, take.partner[:150])
    cfg = variants.VariantConfig(time_warps=(1.0, 1.25))
    out = variants.training_variants([take], [KICK], tmp_path, cfg)
    # percussion, the kick loop, the loop over percussion, a synthesised piece, one varispeed
    assert [t.name for t in out] == [f"t10{w}#{s}" for w in ("", "@1.25") for s in range(5)]
    assert all(t.music.shape == (len(t), 419) for t in out)
    assert len(out[5]) == 120 and out[5].lead is out[9].lead  # one warped dance under five soundtracks
    for a, b in ((0, 1), (0, 3), (3, 4), (8, 9)):
        assert not np.allclose(out[a].music, out[b].music)

    def no_features(*_a, **_k):
        raise AssertionError("recomputed a cached soundtrack")

    monkeypatch.setattr(variants, "music_features", no_features)
    again = variants.training_variants([take], [KICK], tmp_path, cfg)
    np.testing.assert_array_equal(again[2].music, out[2].music)
    np.testing.assert_array_equal(again[9].music, out[9].music)


def test_a_recording_without_beats_is_a_one_line_error_naming_it(tmp_path):
    import soundfile as sf

    from dany.engine.errors import AudioError
    from dany.engine.training.variants import training_variants

    silent = tmp_path / "silence.wav"
    sf.write(silent, np.zeros(3 * SR, np.float32), SR)
    with pytest.raises(AudioError, match="too few"):
        TrackBeats.track(np.zeros(3 * SR, np.float32), SR)
    lead = np.zeros((200, 24, 3), np.float32)
    with pytest.raises(AudioError, match=f"^{silent}: "):
        training_variants([Take("t", lead, FPS, lead)], [silent], None)


def test_stepped_beats_are_where_the_stepped_music_puts_its_clicks():
    config = MusicConfig()
    beats = np.arange(0.25, 11.5, 0.5)  # 120 BPM
    audio = render_percussion(beats, 12.0, config.sample_rate)
    stepped = tempo_stepped(audio, config.sample_rate, 6.0, 1.25)
    moved = stepped_beats(beats, 6.0, 1.25)
    assert np.allclose(np.diff(moved[moved > 6.5]), 0.4)  # 150 BPM after the step
    onsets = np.flatnonzero(music_features(stepped, config)[:, ONSET_PEAK]) / config.fps
    heard = moved[(moved > 1.0) & (moved < len(stepped) / config.sample_rate - 0.2)]
    nearest = np.abs(onsets[None, :] - heard[:, None]).min(axis=1)
    assert nearest.max() <= 2.5 / config.fps  # each moved beat is a kick of the stepped audio


def test_a_tempo_step_counts_as_heard_once_the_tempo_stays_near_the_new_one_or_its_octave():
    from dany.engine.evaluation.musicality import tempo_heard_after

    fps = 30.0
    tempo = np.full(20 * 30, 110.0)
    tempo[10 * 30 : 11 * 30] = 120.0  # on its way
    tempo[11 * 30 :] = 275.0  # the new tempo (137.5) heard an octave up
    tempo[12 * 30] = 200.0  # one stray frame: the hold starts again after it
    assert tempo_heard_after(tempo, fps, 10.0, 1.25) == pytest.approx(2 + 1 / fps)
    assert np.isnan(tempo_heard_after(np.full(20 * 30, 110.0), fps, 10.0, 1.25))  # never heard
    assert np.isnan(tempo_heard_after(np.full(20 * 30, np.nan), fps, 10.0, 1.25))  # no tempo before
