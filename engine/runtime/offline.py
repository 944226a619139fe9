"""Offline generation: the stream engine run over a recorded lead, unit after unit."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dany.engine.model.danymodel import DanyModel
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.stream import StreamEngine, UnitResult


def generate(
    model: DanyModel,
    lead: np.ndarray,
    music: np.ndarray | None = None,
    controls: Controls | None = None,
    *,
    seed: int = 0,
    device: str = "cpu",
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[UnitResult]]:
    """Partner (T, 24, 3) and per-frame aligned flags (T,) for a lead at the model frame rate."""
    engine = StreamEngine(model, controls, seed=seed, device=device)
    return run_engine(engine, lead, music, progress=progress)


def run_engine(
    engine: StreamEngine,
    lead: np.ndarray,
    music: np.ndarray | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[UnitResult]]:
    """Any stream engine over a recorded lead, unit by unit.

    The last partial unit is completed by holding the lead's last pose, then trimmed.
    """
    f = engine.cfg.unit_frames
    t = len(lead)
    n_units = -(-t // f)
    pad = n_units * f - t
    lead_p = np.concatenate([lead, np.repeat(lead[-1:], pad, axis=0)]) if pad else lead
    music_p = None
    if music is not None:
        music_p = np.concatenate([music, np.repeat(music[-1:], pad, axis=0)]) if pad else music
    results = []
    for k in range(n_units):
        sl = slice(k * f, (k + 1) * f)
        results.append(engine.step(lead_p[sl], None if music_p is None else music_p[sl]))
        if progress is not None:
            progress(k + 1, n_units)
    partner = np.concatenate([r.partner for r in results])[:t]
    aligned = np.repeat([r.aligned for r in results], f)[:t]
    return partner, aligned, results
