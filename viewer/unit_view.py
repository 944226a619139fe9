"""A live source that plays each finished unit's frames at the model rate as it comes (`dany live --view`)."""

from __future__ import annotations

import math
import time

from dany.engine.runtime.unit import UnitResult
from dany.viewer.scene import ViewState
from dany.viewer.window import LiveSource


class UnitView(LiveSource):
    """The newest unit (`show`), drawn frame by frame as its time goes by."""

    def __init__(self, fps: float, unit_frames: int, *, clock=time.monotonic) -> None:
        super().__init__()
        self.fps, self.unit_frames, self.clock = fps, unit_frames, clock
        self._unit: tuple[UnitResult, float] | None = None

    def show(self, record: UnitResult) -> None:
        with self._lock:
            self._unit = (record, self.clock())

    def latest(self) -> ViewState:
        if self.paused and self._frozen is not None:
            return self._frozen
        with self._lock:
            unit = self._unit
        if unit is None:
            return ViewState(note="waiting for the lead")
        record, shown = unit
        elapsed = self.clock() - shown
        fps = self.fps * _pace(record, self.fps)  # on the model clock (--follow-tempo) its own frames' rate
        j = min(max(int(elapsed * fps), 0), self.unit_frames - 1)
        # Lagged: lead frame j arrived about (7 - j) frames before the unit was ready; a
        # forecast unit is ready about a frame before its lead frame 0 arrives.
        ahead = (j + 1) / fps if record.forecast else -(self.unit_frames - 1 - j) / fps
        latency = 1000.0 * (elapsed - ahead)
        return ViewState(
            lead=record.lead[j],
            partner=record.partner[j],
            troupe=tuple(m.partner[j] for m in record.troupe),
            aligned=record.aligned,
            lam=record.lam,
            frame=int(record.frames[j]),
            time=float(record.times[j]),
            latency_ms=latency,
            tempo_bpm=record.tempo_bpm if math.isfinite(record.tempo_bpm) else None,
            forecast_error_mm=record.forecast_error_mm if math.isfinite(record.forecast_error_mm) else None,
            note="" if record.mode == "full" else record.mode,
        )


def _pace(record: UnitResult, fps: float) -> float:
    """The unit's frames per model-rate frame: 1, or the model clock's rate (`dany live --follow-tempo`)."""
    times = record.times
    if times is None or len(times) < 2 or not times[-1] > times[0]:
        return 1.0
    pace = (len(times) - 1) / (fps * float(times[-1] - times[0]))
    return 1.0 if abs(pace - 1.0) < 1e-6 else pace
