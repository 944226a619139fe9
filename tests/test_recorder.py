"""The live recorder: the .npz contract, atomic and repeated flushes, background flushing."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from dany.engine.motion.files import load_take
from dany.engine.runtime.unit import UnitResult
from dany.live.recorder import Recorder

F = 8


def unit(k: int, *, music: bool = True, mode: str = "full") -> UnitResult:
    rng = np.random.default_rng(k)
    frames = np.arange(k * F, (k + 1) * F)
    return UnitResult(
        index=k,
        frames=frames,
        times=frames / 30.0,
        lead=rng.normal(size=(F, 24, 3)).astype(np.float32),
        partner=rng.normal(size=(F, 24, 3)).astype(np.float32),
        held=np.zeros(F, bool),
        aligned=k % 2 == 0,
        compute_ms=10.0 + k,
        mode=mode,
        steps=4,
        lam=0.5,
        dropped_inputs=k,
        music=rng.normal(size=(F, 419)).astype(np.float32) if music else None,
    )


def test_flush_writes_the_motion_contract_with_per_frame_and_per_unit_extras(tmp_path):
    path = tmp_path / "take.npz"
    rec = Recorder(path, 30.0, interval_s=None)
    units = [unit(k) for k in range(3)] + [unit(3, mode="skipped")]
    for u in units:
        rec.add(u)
    rec.note("stopped: frame 32")
    rec.set_stats({"rejected": {"non_finite": 2}})
    assert rec.flush()
    assert not list(tmp_path.glob("*.part*"))  # written through a temporary file, renamed

    take = load_take(path)  # the project's own reader accepts it
    np.testing.assert_array_equal(take.lead, np.concatenate([u.lead for u in units]))
    np.testing.assert_array_equal(take.partner, np.concatenate([u.partner for u in units]))
    np.testing.assert_array_equal(take.aligned, np.repeat([True, False, True, False], F))
    np.testing.assert_array_equal(take.music, np.concatenate([u.music for u in units]))
    assert take.fps == 30.0
    with np.load(path) as f:
        np.testing.assert_allclose(f["time"], np.arange(32) / 30.0)
        np.testing.assert_array_equal(f["frame"], np.arange(32))
        np.testing.assert_array_equal(f["unit_compute_ms"], [10.0, 11.0, 12.0, 13.0])
        assert list(f["unit_mode"]) == ["full", "full", "full", "skipped"]
        np.testing.assert_array_equal(f["unit_dropped_inputs"], [0, 1, 2, 3])
        assert list(f["notices"]) == ["stopped: frame 32"]
        assert json.loads(str(f["stats_json"])) == {"rejected": {"non_finite": 2}}


def test_repeated_flushes_grow_the_file_and_skip_when_nothing_changed(tmp_path):
    path = tmp_path / "take.npz"
    rec = Recorder(path, 30.0, interval_s=None)
    assert not rec.flush() and not path.exists()  # nothing performed yet: no file
    rec.add(unit(0))
    assert rec.flush()
    assert not rec.flush()  # unchanged
    rec.add(unit(1, music=False))
    assert rec.flush()
    take = load_take(path)
    assert len(take) == 2 * F
    assert take.music is None  # one unit without music: no music array rather than a wrong one


def test_background_flushes_and_close(tmp_path):
    path = tmp_path / "take.npz"
    rec = Recorder(path, 30.0, interval_s=0.05).start()
    try:
        rec.add(unit(0))
        deadline = time.monotonic() + 5.0
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert path.exists(), "the background thread never flushed"
        rec.add(unit(1))
    finally:
        rec.close()  # the last flush holds everything
    assert len(load_take(path)) == 2 * F


def test_a_failed_write_is_retried(tmp_path, monkeypatch):
    path = tmp_path / "take.npz"
    rec = Recorder(path, 30.0, interval_s=None)
    rec.add(unit(0))
    import dany.live.recorder as recorder_module

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recorder_module, "save_take", full_disk)
    with pytest.raises(OSError):
        rec.flush()
    monkeypatch.undo()
    assert rec.flush() and len(load_take(path)) == F
