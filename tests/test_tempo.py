"""Model time: a clock that follows the music's tempo, and the engine run on it offline."""

from __future__ import annotations

import numpy as np
import pytest

from dany.engine.music.beatgrid import render_percussion
from dany.engine.music.features import MusicConfig, music_features
from dany.engine.music.layout import BEAT, SAMPLE_RATE, TEMPOGRAM
from dany.engine.music.takemusic import beat_column
from dany.engine.runtime import tempo
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.offline import generate, generate_in_tempo

FPS = 30.0
UNIT = 8


def beats_every(period: float, start: float, end: float) -> np.ndarray:
    return np.arange(start, end, period)


def stepped(before: float, after: float, change: float, end: float) -> np.ndarray:
    """Beat frames every `before` frames until `change`, every `after` frames from there."""
    head = beats_every(before, 5.0, change)
    return np.concatenate([head, head[-1] + after * np.arange(1, int((end - head[-1]) / after) + 1)])


def test_a_tempo_ratio_becomes_a_rate_the_pairs_were_trained_at():
    assert tempo.folded(2.0) == pytest.approx(1.0)
    assert tempo.folded(0.6) == pytest.approx(1.2)
    assert tempo.rate_for(1.2) == pytest.approx(1.2)
    assert tempo.rate_for(2.0) == 1.0  # double time: every other beat
    assert tempo.rate_for(1.6) == pytest.approx(0.8)  # folded into the range
    assert tempo.rate_for(1.45) == tempo.FASTEST  # folded it would slow down: held at the fastest
    assert tempo.rate_for(0.7) == tempo.SLOWEST
    assert tempo.rate_for(1.04) == 1.0  # within the band


def test_a_steady_tempo_leaves_model_time_the_rooms():
    beats = beats_every(16.0, 3.0, 900.0)
    positions = tempo.model_clock(900, beats, FPS, UNIT)
    assert len(positions) % UNIT == 0 and len(positions) >= 900
    np.testing.assert_array_equal(positions[:900], np.arange(900.0))
    # a drift within the band (3 % faster) is the same tempo
    drift = stepped(16.0, 15.5, 450.0, 900.0)
    np.testing.assert_array_equal(tempo.model_clock(900, drift, FPS, UNIT)[:900], np.arange(900.0))
    # beats on whole frames (110 BPM: 16.36 frames, gaps of 16 and 17) and a beat missed are steady too
    rounded = np.round(beats_every(30 * 60 / 110, 3.0, 900.0))
    rounded = np.delete(rounded, 20)
    np.testing.assert_array_equal(tempo.model_clock(900, rounded, FPS, UNIT)[:900], np.arange(900.0))


def test_the_clock_follows_a_tempo_step_within_two_seconds():
    change = 450.0
    beats = stepped(16.0, 12.8, change, 1200.0)  # 1.25x faster from frame 450
    positions = tempo.model_clock(1200, beats, FPS, UNIT)
    step = np.diff(positions)
    room = positions[:-1]
    assert np.all(step[room < change] == 1.0)  # nothing moves before the change is heard
    assert np.median(1.0 / step[room > change + 3 * FPS]) == pytest.approx(1.25, abs=1e-3)
    half_way = room[(room > change) & (1.0 / step > 1.125)][0]
    assert (half_way - change) / FPS < 2.0
    # the room's frames map back onto the clock: 1.25 model frames a room frame after the step
    back = tempo.room_positions(positions, 1200)
    assert np.diff(back)[-100:] == pytest.approx(1.25, abs=1e-6)
    # slower: 0.8x, and a tempo past the trained warps is held at them
    slow = np.diff(tempo.model_clock(1200, stepped(16.0, 20.0, change, 1200.0), FPS, UNIT))
    assert np.median(1.0 / slow[-200:]) == pytest.approx(0.8, abs=1e-3)
    fast = np.diff(tempo.model_clock(1200, stepped(16.0, 11.0, change, 1200.0), FPS, UNIT))
    assert np.median(1.0 / fast[-200:]) == pytest.approx(tempo.FASTEST, abs=1e-3)
    # the music stops at frame 800: a few beats later the clock is the room's again
    ended = tempo.model_clock(1200, beats[beats < 800], FPS, UNIT)
    late = np.diff(ended)[ended[:-1] > 800 + tempo.QUIET_BEATS * 12.8 + 2 * FPS]  # and eased back
    assert len(late) and late == pytest.approx(1.0, abs=1e-9)


def test_the_music_is_heard_on_the_clock():
    change = 300.0
    beats = stepped(15.0, 12.0, change, 900.0)
    positions = tempo.model_clock(900, beats, FPS, UNIT)
    audio = render_percussion(beats / FPS, 900 / FPS, SAMPLE_RATE)
    heard = tempo.audio_in_model_time(audio, SAMPLE_RATE, FPS, positions)
    hop = SAMPLE_RATE / FPS
    assert len(heard) == round(len(positions) * hop)
    n = int(change * hop) - 2 * int(hop)
    np.testing.assert_array_equal(heard[:n], audio[:n])  # the same audio before the change
    model_beats = tempo.beats_in_model_time(beats, positions)
    gaps = np.diff(model_beats)
    # after the step the beats come at the piece's pace again on the model clock
    assert np.median(gaps[-10:]) == pytest.approx(15.0, abs=0.05)
    assert np.median(gaps[:10]) == pytest.approx(15.0)


def test_generating_in_model_time_at_a_steady_tempo_is_generating(tiny_model):
    n = 160  # 11 beats: the piece's tempo is known from the 9th
    rng = np.random.default_rng(0)
    lead = np.cumsum(rng.normal(0, 0.004, (n, 24, 3)), axis=0).astype(np.float32) + np.float32([0, 1, 0])
    beats = beats_every(15.0, 2.0, n)
    audio = render_percussion(beats / FPS, n / FPS, SAMPLE_RATE)
    feats = music_features(audio, MusicConfig(fps=30), n_frames=n)
    feats[:, BEAT] = beat_column(beats, n)
    ctl = Controls(lam=0.5)
    plain, aligned, _ = generate(tiny_model, lead, feats, ctl, seed=3, forecast=True)
    timed, flags, _, clock = generate_in_tempo(tiny_model, lead, audio, beats, ctl, seed=3, forecast=True)
    np.testing.assert_array_equal(clock.positions[:n], np.arange(float(n)))
    np.testing.assert_allclose(timed, plain, atol=1e-5)
    np.testing.assert_array_equal(flags, aligned)


def test_audio_pushed_live_is_heard_on_the_clock_as_offline():
    """`Varispeed` in chunks of any size gives what `audio_in_model_time` gives for the whole file, and
    says where each model sample came from; at rate 1 it passes the samples as they are."""
    audio = np.random.default_rng(0).normal(0, 0.1, 3 * SAMPLE_RATE).astype(np.float32)
    positions = np.arange(int(3 * FPS * 1.25) - 2) / 1.25  # a clock at 1.25 throughout
    offline = tempo.audio_in_model_time(audio, SAMPLE_RATE, FPS, positions)
    live, out, at = tempo.Varispeed(), [], 0
    for size in np.random.default_rng(1).integers(1, 3000, 200):
        out.append(live.push(audio[at : at + size], 1.25))
        at += size
    heard = np.concatenate(out)
    n = min(len(heard), len(offline))
    assert n > 0.95 * len(offline)
    np.testing.assert_allclose(heard[:n], offline[:n], atol=1e-6)
    assert live.room_at(np.array([0.0, 1250.0])) == pytest.approx([0.0, 1000.0])
    same = tempo.Varispeed()
    np.testing.assert_array_equal(
        np.concatenate([same.push(audio[:999], 1.0), same.push(audio[999:], 1.0)]), audio
    )


def test_frames_on_the_clock_are_recorded_on_the_rooms_frames():
    """`RoomFrames`: at rate 1 the frames go through untouched; at 1.25 every room frame (1/30 s apart)
    lies between the model frames around it, and a gap starts the room's frames again."""
    room = tempo.RoomFrames(FPS)
    t = 10.0 + np.arange(8) / FPS
    motion = np.arange(8.0)[:, None] * [1.0, 2.0]
    times, numbers, out = room.take(t, {"x": motion}, {"k": np.arange(8)})
    assert times.tolist() == t.tolist() and numbers.tolist() == list(range(8))
    np.testing.assert_array_equal(out["x"], motion)
    fast = t[-1] + np.arange(1, 9) / (1.25 * FPS)  # the next unit at 1.25: 6.4 room frames
    times, numbers, out = room.take(
        fast, {"x": 7.0 + np.arange(1.0, 9.0)[:, None] * [1.0, 2.0]}, {"k": 8 + np.arange(8)}
    )
    assert np.diff(np.concatenate([[t[-1]], times])) == pytest.approx(1 / FPS)
    assert numbers.tolist() == [8, 9, 10, 11, 12, 13]
    np.testing.assert_allclose(
        out["x"][:, 0], 7.0 + 1.25 * np.arange(1, 7), atol=1e-9
    )  # 1.25 model frames a room frame
    assert np.abs(out["k"] - (7.0 + 1.25 * np.arange(1, 7))).max() <= 0.5  # the nearest model frame's
    later = fast[-1] + 5.0 + np.arange(8) / FPS  # a pause of 5 s
    times, numbers, _ = room.take(later, {"x": motion}, {"k": np.arange(8)})
    assert times.tolist() == later.tolist() and numbers[0] == 14


def percussion_step(change: float = 600.0, frames: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """Beats (whole room frames) at 110 BPM, 1.25x faster from `change`, and their percussion."""
    period = 60 * FPS / 110
    head = np.arange(5.0, change, period)
    after = head[-1] + period / 1.25 * np.arange(1, int((frames - head[-1]) / (period / 1.25)) + 1)
    beats = np.round(np.concatenate([head, after]))
    return beats, render_percussion(beats / FPS, frames / FPS + 1, SAMPLE_RATE)


def test_once_the_clock_settles_what_was_heard_since_the_step_is_heard_again_at_its_rate():
    """The clock takes about 2 s to reach a new tempo; meanwhile the models hear the music faster
    (a burst), which the tempogram's 12.8 s window would carry for as long (the partner nearly stopped
    stepping 5-9 s after such a step). Settled, the clock hears the frames since the step again at
    its rate: the tempogram the models read then is the steady one's again, sooner (at 0.91 against
    0.68 as heard, the partner stepped as often as without the step; docs/design.md, Tempo)."""
    change = 600.0
    beats, audio = percussion_step(change)
    clock = tempo.ModelTime(1500, beats, FPS, UNIT)
    assert len(clock.moves) == 1  # one step, heard again once
    move = clock.moves[0]
    assert change - 20 <= move.since <= change and move.rate == pytest.approx(1.25, abs=0.03)
    assert clock.positions[move.frame] - change < 4 * FPS
    heard_again = clock.music(audio, SAMPLE_RATE)[:, TEMPOGRAM]
    clock.moves = []
    as_heard = clock.music(audio, SAMPLE_RATE)[:, TEMPOGRAM]
    np.testing.assert_array_equal(heard_again[: move.frame], as_heard[: move.frame])  # nothing given changed
    at = np.searchsorted(clock.positions, [change - 30, change + 5 * FPS, change + 9 * FPS])  # model frames
    steady = as_heard[at[0]]
    late = range(at[1], at[2])
    alike = [np.corrcoef(heard_again[m], steady)[0, 1] for m in late]
    before = [np.corrcoef(as_heard[m], steady)[0, 1] for m in late]
    assert np.mean(alike) > np.mean(before) + 0.05
    # heard again on one grid with what comes after it (the clock at the rate asked from the move on,
    # the join without a frame's slip): 0.82 (at least 0.77) when the two were 0.4 % apart and slipped
    assert clock.rates[move.frame] == pytest.approx(move.rate, abs=1e-12)
    assert np.mean(alike) > 0.88 and np.min(alike) > 0.85


def test_a_steady_or_drifting_tempo_and_a_missed_beat_are_never_heard_again():
    for beats in (
        np.delete(np.round(beats_every(30 * 60 / 110, 3.0, 900.0)), 20),
        stepped(16.0, 15.5, 450.0, 900.0),
    ):
        assert tempo.ModelTime(900, beats, FPS, UNIT).moves == []
    follower = tempo.TempoFollower()
    follower.hear([5.0, 21.0, 37.0, 69.0, 85.0])  # the beat at 53 missed
    follower.hear([97.8, 110.6])  # 1.25x faster from 85
    assert follower._since == 85.0


def test_onsets_heard_again_at_a_new_rate_lie_further_apart():
    """`StreamingMusicFeatures.retime`: a beat heard 12.8 frames apart on a clock at 1 comes 16 apart
    heard again at 1.25, the newest onset kept newest; what was heard before `since` keeps its
    spacing, and the two join without a slip (a frame's slip is a phase jump in the tempogram)."""
    from dany.engine.music.features import StreamingMusicFeatures
    from dany.engine.music.layout import TEMPOGRAM_FRAMES

    def period(onsets: np.ndarray) -> int:  # the beat's lag (12-24 frames) in the newest onsets
        x = onsets[-160:] - onsets[-160:].mean()
        return 12 + int(np.argmax([np.dot(x[lag:], x[:-lag]) for lag in range(12, 25)]))

    audio = render_percussion(np.arange(3.0, 600.0, 12.8) / FPS, 20.0, SAMPLE_RATE)
    stream = StreamingMusicFeatures(MusicConfig(fps=30))
    stream.push(audio[: 600 * 800])
    rooms = np.arange(600 - TEMPOGRAM_FRAMES + 1, 600, dtype=np.float64)  # where each onset was heard
    stream.heard_at(rooms)
    heard = stream._onsets.copy()
    assert period(heard) == 13
    stream.retime(400.4, 1.25)  # the tempo moved between two of the room's frames
    again = stream.onset_rooms
    assert period(stream._onsets) == 16
    assert again[-1] == rooms[-1] and np.diff(again[-100:]) == pytest.approx(0.8)
    assert stream._onsets[-1] == heard[-1]
    old = again < 400.4  # heard before the step: a frame apart as heard, read between the frames
    assert np.diff(again[old]) == pytest.approx(1.0)
    np.testing.assert_allclose(stream._onsets[old], np.interp(again[old], rooms, heard), atol=1e-9)
    # one line through the step: the frames either side of it as far apart as the two clocks put them
    i = int(np.sum(old)) - 1
    assert (400.4 - again[i]) + (again[i + 1] - 400.4) * 1.25 == pytest.approx(1.0)
