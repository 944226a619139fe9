"""Steps on the beat: the beat clock, the draft score, the engine keeping the draft on the beat,
and a recording's known beats (offline, live from a file)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import cmu_take

from dany.engine.evaluation.metrics.beats import beat_align_score
from dany.engine.evaluation.musicality import null_alignment
from dany.engine.model.danymodel import DanyModel
from dany.engine.music.features import MusicConfig
from dany.engine.music.layout import BEAT
from dany.engine.music.takemusic import offline_beats, recording_features
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.offline import generate
from dany.engine.runtime.rhythm import BeatClock, on_beat
from dany.engine.runtime.stream import StreamEngine
from dany.live.osc_in import BeatBox
from dany.live.session import MusicAligner

FPS = 30
SR = 24000


def clicks(bpm: float, seconds: float, start: float = 0.25) -> np.ndarray:
    """A click track: short decaying 1 kHz bursts every beat."""
    audio = np.zeros(int(seconds * SR), np.float32)
    t = np.arange(int(0.05 * SR)) / SR
    click = (np.sin(2 * np.pi * 1000 * t) * np.exp(-t / 0.01)).astype(np.float32)
    for b in np.arange(start, seconds - 0.05, 60.0 / bpm):
        i = int(b * SR)
        audio[i : i + len(click)] += click
    return audio


def bob(beat_frames: np.ndarray, n: int, phase: int = 0) -> np.ndarray:
    """A dancer (n, 24, 3) whose body bobs and comes to rest `phase` frames after each beat frame."""
    y = np.zeros(n)
    for b in beat_frames:
        t = np.arange(n) - (b + phase)
        y += np.exp(-0.5 * ((t - 5) / 3.0) ** 2) * 0.1  # moves between the beats, rests on them
    joints = np.zeros((n, 24, 3))
    joints[:, :, 1] = y[:, None] + np.linspace(0, 1.6, 24)[None]
    return joints


def test_the_clock_keeps_the_beats_heard_and_extrapolates_past_them():
    clock = BeatClock()
    assert clock.period is None and len(clock.between(0, 100)) == 0
    column = np.zeros(8)
    for u in range(6):  # a beat every 12 frames: 0, 12, 24, 36
        column[:] = 0
        column[[b - 8 * u for b in range(0, 48, 12) if 8 * u <= b < 8 * u + 8]] = 1
        clock.hear(column, start=8 * u)
    assert clock.period == 12 and clock.heard == 48
    np.testing.assert_array_equal(clock.between(10, 40), [12, 24, 36])
    np.testing.assert_array_equal(clock.between(44, 64), [48, 60])  # not heard yet: extrapolated
    ahead = np.zeros(8)
    ahead[3] = 1  # a file's beat known a unit ahead, off the old spacing: it, not the guess
    clock.hear(ahead, start=48)
    np.testing.assert_array_equal(clock.between(44, 56), [51])
    clock.hear(ahead, start=48)  # then heard with its unit: counted once
    np.testing.assert_array_equal(list(clock.beats)[-2:], [36, 51])


def test_a_draft_resting_on_the_beat_scores_above_one_resting_off_it():
    beats = np.arange(4, 200, 12)
    clock = BeatClock()
    column = np.zeros(96)
    column[beats[beats < 96]] = 1
    clock.hear(column, start=0)
    start, f = 88, 8
    on, off = bob(beats, 120), bob(beats, 120, phase=6)
    history = on[start - 16 : start]
    drafts = np.stack([off[start : start + f], on[start : start + f]])
    scores = on_beat(history, drafts, start, clock, FPS)
    assert scores[1] > scores[0] + 0.5  # one beat in the unit, the on-beat draft hits it
    assert on_beat(history, drafts, start, BeatClock(), FPS).tolist() == [0.0, 0.0]  # no beats: no choice


def test_a_recordings_beat_column_is_librosas_offline_beats():
    audio = clicks(120, 8.0)
    feats = recording_features(audio, MusicConfig(fps=FPS), 240)
    beats = np.flatnonzero(feats[:, BEAT] > 0.5)
    np.testing.assert_array_equal(beats, offline_beats(audio, SR, FPS))
    assert np.median(np.diff(beats)) == 15  # 120 BPM at 30 fps


class _File:
    """A file-like source for the aligner: decoded samples, handed out as the test says."""

    def __init__(self, samples: np.ndarray, rate: int) -> None:
        self.samples, self.sample_rate, self.loop = samples, rate, False
        self.pending: list[np.ndarray] = []

    def read_available(self) -> np.ndarray:
        out = np.concatenate(self.pending) if self.pending else np.zeros(0, np.float32)
        self.pending = []
        return out


def test_live_music_from_a_file_carries_the_files_offline_beats():
    audio = clicks(100, 6.0)
    source = _File(audio, SR)
    aligner = MusicAligner(source, FPS, 8)
    hop = SR // FPS
    offline = recording_features(audio, MusicConfig(fps=FPS), 160)
    for u in (8, 16):  # 64 frames at a time, what the aligner holds
        source.pending = [audio[(u - 8) * 8 * hop : u * 8 * hop]]
        units = aligner.units(8).reshape(-1, 419)
        np.testing.assert_array_equal(units[:, BEAT], offline[(u - 8) * 8 : u * 8, BEAT])
        # forecasting, the unit after these is made now: its beats are the file's, known already
        np.testing.assert_array_equal(aligner.beats_ahead(1)[0], offline[u * 8 : u * 8 + 8, BEAT])
        ahead = aligner.beats_ahead(8)
        np.testing.assert_array_equal(ahead[3], offline[(u - 4) * 8 : (u - 3) * 8, BEAT])
    assert offline[:128, BEAT].sum() >= 6  # 100 BPM: a beat every 18 frames
    assert aligner.tempo_bpm == pytest.approx(100.0, rel=0.05)  # the status shows the beats stepped on


class _SoundCard(_File):
    """A live input: no samples known before the dance (so no offline beats)."""

    def __init__(self, rate: int) -> None:
        super().__init__(np.zeros(0, np.float32), rate)
        self.samples = None


def test_a_sound_card_knows_no_beats_ahead():
    source = _SoundCard(SR)
    aligner = MusicAligner(source, FPS, 8)
    source.pending = [clicks(100, 3.0)]
    aligner.units(2)
    assert aligner.beats_ahead(2) == [None, None]


def test_a_forecast_unit_steps_on_the_files_beats_for_it_not_on_a_guess(tiny_model):
    take = cmu_take("take_10", 96)
    music = recording_features(clicks(120, 3.5), MusicConfig(fps=FPS), len(take))
    music[:, BEAT] = 0
    music[np.arange(2, 64, 15), BEAT] = 1  # a beat every 15 frames for 8 units, then one at 68
    music[68, BEAT] = 1
    lead, units = take.lead.reshape(-1, 8, 24, 3), music.reshape(-1, 8, music.shape[-1])
    for ahead, expected in ((None, [77]), (units[8][:, BEAT], [68])):  # extrapolated 62 + 15, or known
        engine = StreamEngine(tiny_model, Controls(lam=0.0), forecast=True)
        for k in range(8):
            engine.step(lead[k], units[k], ahead if k == 7 else None)
        np.testing.assert_array_equal(engine.clock.between(64, 80), expected)


def test_beats_sent_over_osc_replace_the_beat_column_while_they_come():
    audio = clicks(100, 16.0)  # what the sound card hears: 100 BPM
    source, beats, now = _SoundCard(SR), BeatBox(), [0.0]
    aligner = MusicAligner(source, FPS, 8, beats=beats, clock=lambda: now[0])
    hop, f = SR // FPS, 8
    sent = np.arange(0.1, 6.0, 0.5)  # a DJ program's beats: 120 BPM, until 6 s
    again = np.arange(12.5, 16.0, 2 / 3)  # and from 12.5 s at 90 BPM
    columns = []
    for u in range(len(audio) // (f * hop)):
        start, now[0] = u * f / FPS, (u + 1) * f / FPS
        for t in np.concatenate([sent, again]):
            if start <= t < now[0]:
                beats.put(t)
        source.pending = [audio[u * f * hop : (u + 1) * f * hop]]
        columns.append(aligner.units(1)[0, :, BEAT])
        if u == 20:  # 5.6 s: the OSC beats' tempo is the status's
            assert aligner.tempo_bpm == pytest.approx(120.0)
        if u == 44:  # 11.9 s: the tracker's again, about 100 BPM from the clicks
            assert not aligner.beats_heard and aligner.tempo_bpm == pytest.approx(100.0, rel=0.1)
        if u == 52:  # 14.1 s: three beats back, followed at once, the old ones forgotten
            assert aligner.beats_heard and aligner.tempo_bpm == pytest.approx(90.0)
    column = np.concatenate(columns)
    heard = np.flatnonzero(column[: 6 * FPS] > 0.5)
    expected = np.floor(sent * FPS + 1e-6).astype(int)
    np.testing.assert_array_equal(heard, expected)  # each in the frame it came in
    # 2.5 s after the last one the streaming tracker's beats are back
    tracker = np.flatnonzero(column[9 * FPS : 12 * FPS] > 0.5)
    assert len(tracker) >= 3 and np.median(np.diff(tracker)) == pytest.approx(18, abs=2)
    assert aligner.beats_heard and aligner.tempo_bpm == pytest.approx(90.0)


@pytest.fixture(scope="module")
def danced():
    """A held-out CMU lead danced by the shipped model to a 100 BPM click track (beats known) with 1 and
    4 drafts per unit, 6 seeds (the few-step tiny model's drafts snap to the same codes whatever the
    noise; on 2 seeds the drafts' lift moved between 0.03 and 0.24 with the seeds, on 8 it is 0.23)."""
    model = DanyModel.load()
    take = cmu_take("take_03", 320)
    music = recording_features(clicks(100, 11.0), MusicConfig(fps=FPS), len(take))
    beats = np.flatnonzero(music[:, BEAT] > 0.5)
    out = {}
    for k in (1, 4):
        out[k] = [
            generate(model, take.lead, music, Controls(lam=0.0, candidates=k), seed=s)[0] for s in range(6)
        ]
    return out, beats


def test_drafts_put_the_partners_motion_beats_on_the_musics_beats(danced):
    out, beats = danced
    lift = {
        k: np.mean([beat_align_score(p, beats, FPS) - null_alignment(p, beats, FPS) for p in ps])
        for k, ps in out.items()
    }
    assert lift[4] > lift[1] + 0.1
    assert lift[4] > 0.1


def test_one_draft_is_the_partner_without_drafting(tiny_model):
    take = cmu_take("take_10", 160)
    music = recording_features(clicks(100, 5.5), MusicConfig(fps=FPS), len(take))
    a = generate(tiny_model, take.lead, music, Controls(candidates=1), seed=2)[0]
    b = generate(tiny_model, take.lead, None, Controls(candidates=4), seed=2)[0]  # no music: no drafts
    c = generate(tiny_model, take.lead, None, Controls(candidates=1), seed=2)[0]
    np.testing.assert_array_equal(b, c)
    assert a.shape == b.shape
