"""Offline generation: the stream engine run over a recorded lead, unit after unit."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from dany.engine.model.danymodel import DanyModel
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.stream import StreamEngine, UnitResult


@dataclass
class Troupe:
    """A troupe's partners after the first over a whole lead: joints (T, P-1, 24, 3), aligned (T, P-1)."""

    partners: np.ndarray
    aligned: np.ndarray
    lambdas: np.ndarray  # (P,) every partner's lambda, partner 0 first, as at the last unit


def generate(
    model: DanyModel,
    lead: np.ndarray,
    music: np.ndarray | None = None,
    controls: Controls | None = None,
    *,
    seed: int = 0,
    device: str = "cpu",
    forecast: bool = False,
    traced: bool = False,
    partners: int = 1,
    lambdas: Sequence[float] | None = None,
    seeds: Sequence[int] | None = None,
    together: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[UnitResult]]:
    """Partner (T, 24, 3) and per-frame aligned flags (T,) for a lead at the model frame rate.

    With `partners` > 1 the others are in each result's `troupe` (`troupe_of` gathers them).
    """
    engine = StreamEngine(
        model,
        controls,
        seed=seed,
        device=device,
        forecast=forecast,
        traced=traced,
        partners=partners,
        lambdas=lambdas,
        seeds=seeds,
        together=together,
    )
    return run_engine(engine, lead, music, progress=progress)


def run_engine(
    engine: StreamEngine,
    lead: np.ndarray,
    music: np.ndarray | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[UnitResult]]:
    """Any stream engine over a recorded lead, unit by unit.

    The last partial unit is completed by holding the lead's last pose, then trimmed. A
    forecasting engine's first step also gives the first unit (`opening`), and its last
    unit comes from the step before, so the lead's last unit is not stepped.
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
    for k in range(n_units - 1 if engine.forecast else n_units):
        sl = slice(k * f, (k + 1) * f)
        result = engine.step(lead_p[sl], None if music_p is None else music_p[sl])
        if engine.forecast and k == 0:
            results.append(engine.opening)
        results.append(result)
        if progress is not None:
            progress(k + 1, n_units)
    if engine.forecast and n_units == 1:  # one unit: its partner is the opening, nothing to forecast
        engine.step(lead_p[:f], None if music_p is None else music_p[:f])
        results = [engine.opening]
    partner = np.concatenate([r.partner for r in results])[:t]
    aligned = np.repeat([r.aligned for r in results], f)[:t]
    return partner, aligned, results


def troupe_of(results: list[UnitResult], frames: int) -> Troupe | None:
    """The partners after the first of generated units, over `frames` frames; None for one partner."""
    if not results or not results[0].troupe:
        return None
    f = len(results[0].partner)
    partners = np.concatenate([np.stack([m.partner for m in r.troupe], axis=1) for r in results])[:frames]
    aligned = np.concatenate([np.repeat([[m.aligned for m in r.troupe]], f, axis=0) for r in results])[
        :frames
    ]
    lambdas = np.array([m.lam for m in results[-1].members], dtype=np.float64)
    return Troupe(partners.astype(np.float32), aligned, lambdas)
