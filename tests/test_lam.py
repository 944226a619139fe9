import numpy as np
import pytest

from dany.engine.model.lam import LambdaSchedule, aligned_units, seed_phase


@pytest.mark.parametrize("lam", [0.0, 0.2, 0.25, 0.5, 0.6, 0.8, 1.0])
@pytest.mark.parametrize("n", [8, 32])
def test_keeps_round_n_lambda_units(lam, n):
    flags = aligned_units(n, lam)
    assert flags.sum() == int(np.floor(n * lam + 0.5))


def test_extremes():
    assert not aligned_units(32, 0.0).any()
    assert aligned_units(32, 1.0).all()


@pytest.mark.parametrize("lam", [0.2, 0.3, 0.5, 0.6])
def test_evenly_spaced(lam):
    idx = np.flatnonzero(aligned_units(64, lam))
    gaps = np.diff(idx)
    # Uniform selection: gaps differ by at most one unit around 1/lambda.
    assert gaps.max() - gaps.min() <= 1
    assert abs(gaps.mean() - 1 / lam) < 0.25


def test_offline_and_streaming_rules_agree():
    for lam in [0.1, 0.2, 0.3, 0.5, 0.7, 0.9]:
        schedule = LambdaSchedule()
        stream = np.array([schedule.next(lam) for _ in range(200)])
        assert (stream == aligned_units(200, lam)).all()
        # A window starting later in the stream sees the same flags as the stream.
        assert (aligned_units(16, lam, start=37) == stream[37:53]).all()


def test_stream_share_follows_lambda_changes():
    schedule = LambdaSchedule()
    first = [schedule.next(0.2) for _ in range(50)]
    second = [schedule.next(0.8) for _ in range(50)]
    assert sum(first) == 10
    assert abs(sum(second) - 40) <= 1


def test_rejects_out_of_range_lambda():
    with pytest.raises(ValueError):
        LambdaSchedule().next(1.5)


def test_a_phase_moves_the_aligned_units_and_keeps_their_share():
    base = aligned_units(40, 0.6)
    shifted = aligned_units(40, 0.6, phase=0.5)
    assert (base != shifted).any()
    assert abs(int(shifted.sum()) - 24) <= 1
    schedule = LambdaSchedule(0.5)
    first = [schedule.next(0.6) for _ in range(40)]
    schedule.reset()
    assert [schedule.next(0.6) for _ in range(40)] == first == shifted.tolist()
    with pytest.raises(ValueError):
        LambdaSchedule(1.0)


def test_the_seeds_phases_copy_every_unit_as_often():
    # one phase copies the same units every time; the seeds' phases copy each unit in about lambda
    # of the seeds, so the moments copied at one lambda are not a fixed part of a take
    for lam in (0.2, 0.5, 0.6, 0.8):
        share = np.mean([aligned_units(40, lam, phase=seed_phase(s)) for s in range(20)], axis=0)
        assert np.abs(share - lam).max() <= 0.1, lam
    assert seed_phase(0) == 0.0
