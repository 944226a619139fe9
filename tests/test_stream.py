"""The stream engine: causal, deterministic, same as offline generation, controls per unit."""

import numpy as np
import pytest
from conftest import cmu_take

from dany.engine.evaluation.metrics.smoothness import seam_ratios
from dany.engine.model.danymodel import DanyModel
from dany.engine.motion.blend import ENGINE_JOIN
from dany.engine.music.layout import BEAT
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.offline import generate
from dany.engine.runtime.stream import StreamEngine


@pytest.fixture(scope="module")
def model(tiny_model):
    return tiny_model


@pytest.fixture(scope="module")
def take():
    return cmu_take("take_10", 160)


def _units(x, f=8):
    return [x[k * f : (k + 1) * f] for k in range(len(x) // f)]


def test_offline_equals_stream(model, take):
    partner, aligned, _ = generate(model, take.lead, take.music, Controls(lam=0.5), seed=7)
    engine = StreamEngine(model, Controls(lam=0.5), seed=7)
    streamed = [
        engine.step(lu, mu).partner for lu, mu in zip(_units(take.lead), _units(take.music), strict=True)
    ]
    assert np.array_equal(partner, np.concatenate(streamed))
    assert aligned.mean() == pytest.approx(0.5, abs=0.05)


def test_same_seed_same_partner(model, take):
    a, _, _ = generate(model, take.lead, take.music, seed=1)
    b, _, _ = generate(model, take.lead, take.music, seed=1)
    assert np.array_equal(a, b)


def test_causal_future_lead_changes_nothing_before(model, take):
    lead2 = take.lead.copy()
    lead2[80:] += np.array([0.5, 0.0, 0.0], dtype=np.float32)  # the lead moves from unit 10 on
    a, _, _ = generate(model, take.lead, take.music, seed=0)
    b, _, _ = generate(model, lead2, take.music, seed=0)
    assert np.array_equal(a[:80], b[:80])
    assert not np.allclose(a[80:], b[80:])


def test_forecasting_makes_each_units_partner_a_unit_early_in_order(model, take):
    engine = StreamEngine(model, Controls(lam=0.5), seed=3, forecast=True)
    units, music = _units(take.lead), _units(take.music)
    made, placed = [], []  # as made a unit early (placed against a guess), and against its lead
    for k, (lu, mu) in enumerate(zip(units, music, strict=True)):
        ahead = music[k + 1][:, BEAT] if k + 1 < len(units) else None  # a recording's beats are known
        result = engine.step(lu, mu, ahead)
        placed.append(engine.opening if k == 0 else engine.settled)
        made.append(result)
    assert [r.index for r in made] == list(range(1, len(units) + 1))  # every unit once, in order
    assert [r.index for r in placed] == list(range(len(units)))
    assert np.isnan(made[0].forecast_error_mm) and all(r.forecast_error_mm > 0 for r in made[1:])
    # placing against the real lead moves the partner, not its dance
    assert [r.partner_codes for r in placed[1:]] == [r.partner_codes for r in made[:-1]]
    assert not np.allclose(placed[5].partner, made[4].partner)
    # offline runs the same engine, the last unit placed against the lead's last unit
    placed.append(engine.settle(units[-1]))
    partner, _, results = generate(model, take.lead, take.music, Controls(lam=0.5), seed=3, forecast=True)
    assert np.array_equal(partner, np.concatenate([r.partner for r in placed[:-1]])[: len(take.lead)])
    lead2 = take.lead.copy()
    lead2[80:] += np.array([0.5, 0.0, 0.0], dtype=np.float32)  # the lead moves from unit 10 on
    moved, _, moved_results = generate(model, lead2, take.music, Controls(lam=0.5), seed=3, forecast=True)
    assert np.array_equal(moved[:80], partner[:80])  # causal, frame by frame
    assert moved_results[10].partner_codes == results[10].partner_codes  # unit 10 made from unit 9's lead
    assert not np.allclose(moved[80:88], partner[80:88])  # but it stands against the lead of its instant


def test_a_forecast_partner_is_placed_frame_by_frame_as_the_lead_comes(model, take):
    """Frames placed one by one as the lead's arrive are the frames `settle` places at once, whether
    some or all of a unit's frames came before the step (live, all of them usually have)."""
    units = _units(take.lead)[:6]
    whole = StreamEngine(model, Controls(lam=0.5), seed=3, forecast=True)
    framewise = StreamEngine(model, Controls(lam=0.5), seed=3, forecast=True)
    assert framewise.place_frame(units[0][0]) is None  # nothing made ahead yet
    for k, unit in enumerate(units):
        whole.step(unit)
        if k > 0:
            n = 8 if k % 2 else 5
            frames = [framewise.place_frame(pose) for pose in unit[:n]]
            framewise.step(unit)  # settles the rest (none when all 8 came)
            np.testing.assert_array_equal(np.stack(frames, axis=1), whole.settled.partner[None, :n])
            np.testing.assert_array_equal(framewise.settled.partner, whole.settled.partner)
        else:
            framewise.step(unit)
        assert framewise.placed_frames == 0
    with pytest.raises(ValueError):
        framewise.place_frame(units[0][:2])


def test_partner_stands_opposite_the_lead_without_jumps(model, take):
    partner, _, _ = generate(model, take.lead, take.music, seed=0)
    dist = np.linalg.norm(partner[:, 0, [0, 2]] - take.lead[:, 0, [0, 2]], axis=1)
    real = np.linalg.norm(take.partner[:, 0, [0, 2]] - take.lead[:, 0, [0, 2]], axis=1)
    # placed as a couple, not on top of the lead nor across the room (these frames' real couple
    # stands 1.57 m apart at the median, 2.7 m at the start)
    assert 0.4 < np.median(dist) < 1.3 * np.median(real)
    step = np.linalg.norm(np.diff(partner, axis=0), axis=-1).max(axis=1)
    assert np.percentile(step, 99) < 0.25  # no joint jumps 25 cm between frames


def test_controls_apply_from_the_next_unit(model, take):
    engine = StreamEngine(model, Controls(lam=0.0), seed=0)
    units = _units(take.lead)
    assert not engine.step(units[0]).aligned
    engine.set_controls(lam=1.0)
    assert engine.controls.lam == 0.0  # not yet
    assert engine.step(units[1]).aligned
    assert all(engine.step(u).aligned for u in units[2:5])


def test_aligned_units_keep_the_lead_codes_unless_unpinned(model, take):
    engine = StreamEngine(model, Controls(lam=0.5), seed=0)
    results = [engine.step(u) for u in _units(take.lead)]
    assert all(r.partner_codes == r.lead_codes for r in results if r.aligned)
    free = StreamEngine(model, Controls(lam=0.5, pin_aligned=False), seed=0)
    assert all(free.step(u).partner.shape == (8, 24, 3) for u in _units(take.lead)[:3])


def test_deadline_fallback_reduces_steps(model, take):
    engine = StreamEngine(model, Controls(steps=8), seed=0, deadline_ms=0.001)  # every unit is late
    results = [engine.step(u) for u in _units(take.lead)[:4]]
    assert results[0].steps == 8 and results[0].mode == "full"
    assert results[1].steps == 4 and results[1].mode == "fewer-steps"
    assert results[3].steps == 1


def test_lead_only_without_music_and_bad_shapes(model, take):
    engine = StreamEngine(model, seed=0)
    r = engine.step(take.lead[:8], None)
    assert r.partner.shape == (8, 24, 3) and np.isfinite(r.partner).all()
    with pytest.raises(ValueError):
        engine.step(take.lead[:7])
    with pytest.raises(ValueError):
        engine.set_controls(lam=2.0)


def test_the_engine_joins_each_decoded_unit_to_the_frames_before_it():
    """The shipped model's partner accelerates less where units meet with the join than without."""
    model = DanyModel.load()
    take = cmu_take("take_10", 320)

    def seam_ratio(weight):
        engine = StreamEngine(model, Controls(lam=0.5), seed=3)
        for dancer in engine.dancers:
            dancer.join.weight = weight
        units = zip(_units(take.lead), _units(take.music), strict=True)
        return seam_ratios(np.concatenate([engine.step(lu, mu).partner for lu, mu in units]), 8, 30.0)[0]

    assert seam_ratio(ENGINE_JOIN) < 0.95 * seam_ratio(0.0)
