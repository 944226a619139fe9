"""Recording a live session into the .npz motion contract, safely and often.

The engine thread hands over one `UnitResult` per unit (lead at the model rate, the
partner sent for it, aligned, lead times, compute latency, mode); `flush()` writes
everything so far with `engine.motion.files.save_take`, which goes through a temporary file and
an atomic rename, so a reader (or a crash mid-write) never sees half a file. An
optional thread flushes every `interval_s`, so a hard crash loses at most that much;
the command flushes once more on Ctrl-C, SIGTERM and errors.

Extra arrays beside the contract's lead/partner/aligned/fps/joint_names:
  time (T,) lead time of each frame on the sender's clock; frame (T,) model-frame index;
  held (T,) the lead had stopped and its last pose was held to complete the unit;
  unit_index, unit_compute_ms, unit_mode (str), unit_steps, unit_lam, unit_aligned,
  unit_dropped_inputs (U,); notices (N,) str; stats_json () str, input counters.
`music` (T, 419) is written when every unit had music features.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np

from dany.engine.motion.files import save_take
from dany.engine.motion.take import Take
from dany.engine.runtime.unit import UnitResult


class Recorder:
    """Accumulates units and writes them to `path`; safe to call from several threads."""

    def __init__(self, path: str | Path, fps: float, *, name: str = "live", interval_s: float | None = 10.0):
        self.path = Path(path)
        self.fps = float(fps)
        self.name = name
        self.interval_s = interval_s
        self._units: list[UnitResult] = []
        self._notices: list[str] = []
        self._stats: dict = {}
        self._lock = threading.Lock()  # guards the lists above
        self._write_lock = threading.Lock()  # one writer at a time
        self._dirty = False  # something changed since the last write
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def units(self) -> int:
        """Units recorded so far."""
        with self._lock:
            return len(self._units)

    def add(self, unit: UnitResult) -> None:
        """Record one unit (cheap: no copy, no I/O)."""
        with self._lock:
            self._units.append(unit)
            self._dirty = True

    def note(self, text: str) -> None:
        """Record a notice (lead stopped, sender changed, unit error ...)."""
        with self._lock:
            self._notices.append(text)
            self._dirty = True

    def set_stats(self, stats: dict) -> None:
        """Replace the input counters written with the next flush (a JSON-able dict)."""
        with self._lock:
            if stats != self._stats:
                self._stats, self._dirty = dict(stats), True

    def flush(self) -> bool:
        """Write everything recorded so far; False when there is nothing (new) to write."""
        with self._write_lock:
            with self._lock:
                if not self._units or not self._dirty:
                    return False
                units, notices, stats = list(self._units), list(self._notices), dict(self._stats)
                self._dirty = False
            try:
                take, extra = _arrays(units, notices, stats, self.fps, self.name)
                save_take(self.path, take, **extra)
            except BaseException:
                with self._lock:
                    self._dirty = True  # try again at the next flush
                raise
            return True

    def start(self) -> Recorder:
        """Start flushing every interval_s in the background (no-op without an interval)."""
        if self.interval_s and self._thread is None:
            self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
            self._thread.start()
        return self

    def close(self) -> bool:
        """Stop the background flushes and flush a last time; True when something was written."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        return self.flush()

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.flush()
            except OSError:  # a full disk now must not end the session; the final flush reports it
                continue


def _arrays(units: list[UnitResult], notices: list[str], stats: dict, fps: float, name: str):
    """The take and the extra arrays for a list of units."""
    lead = np.concatenate([u.lead for u in units]).astype(np.float32)
    partner = np.concatenate([u.partner for u in units]).astype(np.float32)
    f = len(units[0].frames)
    aligned = np.repeat(np.array([u.aligned for u in units], dtype=bool), f)
    music = None
    if all(u.music is not None for u in units):
        music = np.concatenate([u.music for u in units]).astype(np.float32)
    extra = {
        "time": np.concatenate([u.times for u in units]).astype(np.float64),
        "frame": np.concatenate([u.frames for u in units]).astype(np.int64),
        "held": np.concatenate([u.held for u in units]).astype(bool),
        "unit_index": np.array([u.index for u in units], dtype=np.int64),
        "unit_compute_ms": np.array([u.compute_ms for u in units], dtype=np.float64),
        "unit_mode": np.array([u.mode for u in units], dtype=str),
        "unit_steps": np.array([u.steps for u in units], dtype=np.int64),
        "unit_lam": np.array([u.lam for u in units], dtype=np.float64),
        "unit_aligned": np.array([u.aligned for u in units], dtype=bool),
        "unit_dropped_inputs": np.array([u.dropped_inputs for u in units], dtype=np.int64),
        "notices": np.array(notices, dtype=str) if notices else np.zeros(0, dtype="<U1"),
        "stats_json": np.asarray(json.dumps(stats, sort_keys=True)),
    }
    return Take(name, lead, fps, partner, music, aligned), extra
