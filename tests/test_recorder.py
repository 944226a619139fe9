"""The live recorder: small appended chunks, joined into the .npz contract, recovery after a kill."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dany.engine.motion.files import load_take
from dany.engine.runtime.unit import UnitResult
from dany.live.recorder import Recorder, chunk_dir, recover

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
        guidance="" if mode == "skipped" else "one-pass",
        lam=0.5,
        dropped_inputs=k,
        music=rng.normal(size=(F, 419)).astype(np.float32) if music else None,
    )


def test_chunks_join_into_the_motion_contract_with_per_frame_and_per_unit_extras(tmp_path):
    path = tmp_path / "take.npz"
    rec = Recorder(path, 30.0, interval_s=None)
    units = [unit(k) for k in range(3)] + [unit(3, mode="skipped")]
    for u in units[:2]:
        rec.add(u)
    rec.note("stopped: frame 32")
    assert rec.flush()
    for u in units[2:]:
        rec.add(u)
    rec.set_stats({"rejected": {"non_finite": 2}})
    assert rec.flush()
    chunks = sorted(p.name for p in chunk_dir(path).iterdir())
    assert chunks == ["chunk_000001.npz", "chunk_000002.npz", "meta.json"]  # temporaries renamed
    assert not path.exists()  # joined at the end
    assert rec.close()
    assert not chunk_dir(path).exists() and not list(tmp_path.glob("*.part*"))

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
        assert list(f["unit_guidance"]) == ["one-pass", "one-pass", "one-pass", ""]
        np.testing.assert_array_equal(f["unit_dropped_inputs"], [0, 1, 2, 3])
        assert list(f["notices"]) == ["stopped: frame 32"]
        assert json.loads(str(f["stats_json"])) == {"rejected": {"non_finite": 2}}
        assert str(f["recording_id"]) == rec.id


def test_flushes_append_only_what_is_new(tmp_path):
    path = tmp_path / "take.npz"
    rec = Recorder(path, 30.0, interval_s=None)
    assert not rec.flush() and not chunk_dir(path).exists()  # nothing performed yet: no file
    rec.add(unit(0))
    assert rec.flush()
    assert not rec.flush()  # unchanged
    rec.add(unit(1, music=False))
    assert rec.flush()
    assert rec.units == 2 and rec._pending == []  # written units are not kept in memory
    with np.load(chunk_dir(path) / "chunk_000002.npz") as f:
        assert len(f["lead"]) == F and list(f["unit_index"]) == [1]
    rec.close()
    take = load_take(path)
    assert len(take) == 2 * F
    assert take.music is None  # one unit without music: no music array rather than a wrong one


def test_nothing_recorded_leaves_no_file(tmp_path):
    rec = Recorder(tmp_path / "take.npz", 30.0, interval_s=None)
    rec.note("stopped")
    assert not rec.close()
    assert list(tmp_path.iterdir()) == []


def test_the_first_background_flush_comes_within_two_seconds_of_the_first_unit(tmp_path):
    path = tmp_path / "take.npz"
    rec = Recorder(path, 30.0).start()  # the default interval
    try:
        time.sleep(0.5)  # no unit yet: nothing is written
        assert not chunk_dir(path).exists()
        rec.add(unit(0))
        added = time.monotonic()
        while not (chunk_dir(path) / "chunk_000001.npz").exists() and time.monotonic() - added < 5.0:
            time.sleep(0.02)
        took = time.monotonic() - added
        assert took <= 2.5, f"first chunk after {took:.2f} s"
        rec.add(unit(1))
    finally:
        rec.close()  # the last chunk and the join hold everything
    assert len(load_take(path)) == 2 * F


def test_a_failed_write_is_retried_in_order(tmp_path, monkeypatch):
    path = tmp_path / "take.npz"
    rec = Recorder(path, 30.0, interval_s=None)
    rec.add(unit(0))

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Recorder, "_write_chunk", full_disk)
    with pytest.raises(OSError):
        rec.flush()
    monkeypatch.undo()
    rec.add(unit(1))
    assert rec.flush() and rec.close()
    with np.load(path) as f:
        assert list(f["unit_index"]) == [0, 1]


def test_flush_cost_does_not_grow_with_the_session(tmp_path):
    """An hour at 30 fps is 13500 units; a flush after it costs what one after a minute does."""
    rec = Recorder(tmp_path / "hour.npz", 30.0, interval_s=None)
    proto = unit(0)
    per_flush = 8  # ~2 s of units
    for k in range(13500):
        frames = np.arange(k * F, (k + 1) * F)
        rec.add(UnitResult(**{**proto.__dict__, "index": k, "frames": frames, "times": frames / 30.0}))
        if (k + 1) % per_flush == 0:
            rec.flush()
    minute = 225 // per_flush
    first, last = np.median(rec.flush_seconds[:minute]), np.median(rec.flush_seconds[-minute:])
    assert last < 3 * first + 0.002, (
        f"flush after a minute {first * 1e3:.2f} ms, after an hour {last * 1e3:.2f} ms"
    )
    started = time.perf_counter()
    assert rec.close()
    joined = time.perf_counter() - started
    with np.load(tmp_path / "hour.npz") as f:
        assert f["lead"].shape == (13500 * F, 24, 3) and f["music"].shape == (13500 * F, 419)
        np.testing.assert_array_equal(f["frame"][-F:], np.arange(13499 * F, 13500 * F))
    assert joined < 60.0


KILLED = """
import sys, time
import numpy as np
sys.path.insert(0, {tests!r})
from test_recorder import unit
from dany.live.recorder import Recorder
rec = Recorder({path!r}, 30.0, interval_s={interval}).start()
for k in range({units}):
    rec.add(unit(k))
print("added", flush=True)
time.sleep(60)
"""


def killed_session(path, units: int, interval: float, wait: float) -> None:
    code = KILLED.format(tests=os.path.dirname(__file__), path=str(path), interval=interval, units=units)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "added"
        time.sleep(wait)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)


def test_a_killed_session_is_recovered_at_the_next_start(tmp_path):
    path = tmp_path / "show.npz"
    killed_session(path, units=5, interval=0.2, wait=1.0)  # flushed, then SIGKILL: no clean end
    assert not path.exists() and (chunk_dir(path) / "chunk_000001.npz").exists()
    rec = Recorder(path, 30.0, interval_s=None)  # the next `dany live --record show.npz`
    assert rec.recovered is not None and rec.recovered.count("\n") == 0
    assert "recovered an interrupted recording (5 units, 1 s) into" in rec.recovered
    (recovered,) = tmp_path.glob("show.recovered-*.npz")
    assert str(recovered) in rec.recovered and not chunk_dir(path).exists()
    with np.load(recovered) as f:
        assert list(f["unit_index"]) == [0, 1, 2, 3, 4]
        np.testing.assert_array_equal(f["partner"], np.concatenate([unit(k).partner for k in range(5)]))
    rec.add(unit(0))
    rec.close()  # the new session's own file is not the recovered one
    assert path.exists() and recovered.exists()


def test_leftovers_of_a_write_cut_short_are_removed_and_said(tmp_path):
    path = tmp_path / "show.npz"
    (tmp_path / "show.npz.part.npz").write_bytes(b"")  # the old recorder's 0-byte temporary
    folder = chunk_dir(path)
    folder.mkdir()
    (folder / "chunk_000001.npz.part").write_bytes(b"PK\x03")  # killed inside the first flush
    message = recover(path)
    assert "removed show.npz.part.npz" in message and "removed show.npz.chunks, an empty leftover" in message
    assert list(tmp_path.iterdir()) == [] and message.count("\n") == 0
    assert recover(path) is None  # nothing left: nothing said


def test_killed_after_the_join_is_cleaned_up_without_a_copy(tmp_path):
    path = tmp_path / "show.npz"
    rec = Recorder(path, 30.0, interval_s=None)
    rec.add(unit(0))
    rec.flush()
    from dany.live.recorder import join_chunks

    join_chunks(rec.chunks, path, recording_id=rec.id)  # joined, then killed before the cleanup
    assert recover(path) is None
    assert not rec.chunks.exists() and [p.name for p in tmp_path.iterdir()] == ["show.npz"]
