"""Offline generation: the stream engine run over a recorded lead, unit after unit."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from dany.engine.model.danymodel import DanyModel
from dany.engine.music.layout import BEAT, SAMPLE_RATE
from dany.engine.runtime import tempo
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.stream import StreamEngine, UnitResult

# Leads this long or longer are generated with the model calls traced (runtime/kernels.py): making
# the graphs costs about 2 s, and on 151 s of lead they took 5-24 % less time than eager ones, the
# partner bit for bit the same (docs/design.md, Speed); on a 15 s take they cost 2.5x.
TRACE_FROM_S = 120.0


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
    traced: bool | None = None,
    partners: int = 1,
    lambdas: Sequence[float] | None = None,
    seeds: Sequence[int] | None = None,
    together: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[UnitResult]]:
    """Partner (T, 24, 3) and per-frame aligned flags (T,) for a lead at the model frame rate.

    With `partners` > 1 the others are in each result's `troupe` (`troupe_of` gathers them).
    `traced`: the model calls as graphs; by default for a lead of TRACE_FROM_S seconds or more.
    """
    if traced is None:
        traced = len(lead) >= TRACE_FROM_S * model.cfg.fps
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


def generate_in_tempo(
    model: DanyModel,
    lead: np.ndarray,
    audio: np.ndarray,
    beats: np.ndarray,
    controls: Controls | None = None,
    **kwargs,
) -> tuple[np.ndarray, np.ndarray, list[UnitResult], tempo.ModelTime]:
    """`generate` on model time (runtime/tempo.py): the partner's pace follows the music's tempo.

    `audio` is the music at SAMPLE_RATE from the lead's first frame, `beats` its beats (room
    frames at the model rate, e.g. the offline tracker's). The lead and the music go onto the
    clock, the engine runs there as anywhere, and the partner (T, 24, 3) and its aligned flags
    (T,) come back on the room's frames; the units' results and the clock are the model time's.
    """
    clock = tempo.ModelTime(len(lead), beats, model.cfg.fps, model.cfg.unit_frames)
    partner, aligned, results = generate(
        model, clock.lead(lead), clock.music(audio, SAMPLE_RATE), controls, **kwargs
    )
    return clock.room(partner), clock.flags(aligned), results, clock


def run_engine(
    engine: StreamEngine,
    lead: np.ndarray,
    music: np.ndarray | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[UnitResult]]:
    """Any stream engine over a recorded lead, unit by unit.

    The last partial unit is completed by holding the lead's last pose, then trimmed. A
    forecasting engine's first step also gives the first unit (`opening`); each later unit
    was made a step early and is placed against its own lead once that is in (`settled`, as
    the live session places it frame by frame), so the lead's last unit is only settled.
    """
    f = engine.cfg.unit_frames
    t = len(lead)
    n_units = -(-t // f)
    pad = n_units * f - t
    lead_p = np.concatenate([lead, np.repeat(lead[-1:], pad, axis=0)]) if pad else lead
    music_p = None
    if music is not None:
        music_p = np.concatenate([music, np.repeat(music[-1:], pad, axis=0)]) if pad else music
    engine.encode_ahead(lead_p)  # the lead is all here: its units' codes in a few batched calls
    results = []
    for k in range(n_units):
        sl = slice(k * f, (k + 1) * f)
        if not engine.forecast:
            results.append(engine.step(lead_p[sl], None if music_p is None else music_p[sl]))
        elif 0 < k == n_units - 1:  # made by the step before: nothing to forecast after it
            results.append(engine.settle(lead_p[sl]))
        else:  # a recording's beats are known: the unit made ahead steps on its own (as live)
            ahead = None if music_p is None or k + 1 == n_units else music_p[(k + 1) * f : (k + 2) * f, BEAT]
            engine.step(lead_p[sl], None if music_p is None else music_p[sl], ahead)
            results.append(engine.opening if k == 0 else engine.settled)
        if progress is not None:
            progress(k + 1, n_units)
    partner = np.concatenate([r.partner for r in results])[:t]
    aligned = np.repeat([r.aligned for r in results], f)[:t]
    return partner, aligned, results


def troupe_of(results: list[UnitResult], frames: int, clock: tempo.ModelTime | None = None) -> Troupe | None:
    """The partners after the first of generated units, over `frames` frames; None for one partner.
    With the `clock` they were made on (`generate_in_tempo`), brought back onto the room's frames."""
    if not results or not results[0].troupe:
        return None
    if clock is not None:
        troupe = troupe_of(results, len(clock.positions))
        return replace(troupe, partners=clock.room(troupe.partners), aligned=clock.flags(troupe.aligned))
    f = len(results[0].partner)
    partners = np.concatenate([np.stack([m.partner for m in r.troupe], axis=1) for r in results])[:frames]
    aligned = np.concatenate([np.repeat([[m.aligned for m in r.troupe]], f, axis=0) for r in results])[
        :frames
    ]
    lambdas = np.array([m.lam for m in results[-1].members], dtype=np.float64)
    return Troupe(partners.astype(np.float32), aligned, lambdas)
