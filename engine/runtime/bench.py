"""Compute-time benchmarks of the stream engine and offline generation (no wall-time assertions).

Every figure is a distribution over units measured after a warm-up that is excluded
and reported; ratios are taken between figures measured in the same run, and the
configurations a table compares are timed in turns (`ROUNDS`), not one after another.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch

from dany.engine.model.danymodel import DanyModel
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.offline import generate
from dany.engine.runtime.stream import StreamEngine


@dataclass(frozen=True)
class ComputeRow:
    config: str  # model: "default" or "paper"
    steps: int  # DMTD steps (DPGD steps in the controls)
    # "one-pass" (the distilled DMTD, one row; the default where the model has it), "batched" (the
    # condition variants composed, in one pass), "sequential" (a pass per variant) or "none" (1 pass)
    guidance: str
    units: int
    warmup: int
    median_ms: float
    p95_ms: float
    p99_ms: float
    unit_ms: float  # the unit's duration: the real-time budget
    samples_ms: tuple[float, ...] = ()

    @property
    def budget_share(self) -> float:
        return self.median_ms / self.unit_ms

    @property
    def fits(self) -> bool:
        return self.p99_ms < self.unit_ms

    def as_dict(self) -> dict:
        return {**asdict(self), "budget_share": self.budget_share, "fits": self.fits}


def environment(device: str) -> dict:
    """What the numbers were measured on."""
    info = {
        "device": str(device),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }
    if torch.device(device).type == "cuda" and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return info


def _sync(device: str) -> None:
    """Wait for the device's queued work, so a timing covers it (CUDA runs asynchronously)."""
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


class UnitTimer:
    """Times stream-engine units over a looped lead, with the sliding window already full.

    The window is filled once with cheap one-step units, so every timed unit pays for
    a whole window, as in a long performance; controls then change per measurement.
    The engine is the live one: traced (engine/runtime/kernels.py) and warmed up.
    """

    def __init__(
        self,
        model: DanyModel,
        lead: np.ndarray,
        music: np.ndarray | None,
        *,
        device: str = "cpu",
        partners: int = 1,
        traced: bool = True,
        controls: Controls | None = None,
        forecast: bool = False,
    ):
        """`controls`: what the engine is warmed up for (the draft count sets the batch shapes);
        `forecast`: each step makes the unit after (docs/design.md, Forecast), as `dany live` does."""
        fill = replace(controls or Controls(), steps=1, dpgd_steps=1)
        self.engine = StreamEngine(
            model, fill, seed=0, device=device, partners=partners, traced=traced, forecast=forecast
        )
        self.engine.warm_up(music is not None)  # as `dany live` does
        self.lead, self.music, self.device = lead, music, device
        self.f = model.cfg.unit_frames
        self.k = 0
        self.fill_units = model.cfg.window_units
        for _ in range(self.fill_units):
            self._step()

    def _step(self) -> float:
        i = self.k % (len(self.lead) // self.f)
        sl = slice(i * self.f, (i + 1) * self.f)
        self.k += 1
        t0 = time.perf_counter()
        self.engine.step(self.lead[sl], None if self.music is None else self.music[sl])
        _sync(self.device)
        return 1000.0 * (time.perf_counter() - t0)

    def measure(
        self,
        controls: Controls,
        *,
        units: int,
        warmup: int,
        max_seconds: float,
        batch_guidance: bool = True,
        at_least: int = 5,
    ) -> list[float]:
        """Per-unit compute times (ms) after `warmup` untimed units; stops early at max_seconds once
        `at_least` are timed."""
        self.engine.set_controls(controls)
        self.engine.batch_guidance = batch_guidance
        for _ in range(warmup):
            self._step()
        times: list[float] = []
        started = time.perf_counter()
        while len(times) < units:
            times.append(self._step())
            if time.perf_counter() - started > max_seconds and len(times) >= at_least:
                break
        return times


ROUNDS = 5  # configurations compared are timed in turns, a fifth of their units at a time


def _in_turns(
    measures: Sequence[Callable[..., list[float]]], units: int, max_seconds: float, rounds: int
) -> list[list[float]]:
    """Each measure's times, taken in `rounds` turns (a share of the units and the time limit each),
    so that configurations compared in one run share the machine's moods: its speed moves by 2x
    within an hour (docs/design.md, Speed), more than most differences between rows."""
    rounds = max(1, min(rounds, units))
    times: list[list[float]] = [[] for _ in measures]
    for r in range(rounds):
        share = units // rounds + (r < units % rounds)
        for out, measure in zip(times, measures, strict=True):
            out += measure(share, max_seconds / rounds, first=r == 0, at_least=max(1, 5 // rounds))
    return times


def _measure(timer: UnitTimer, controls: Controls, warmup: int, *, batch_guidance: bool = True):
    """`timer`'s measurement of `controls` for `_in_turns`: the whole warm-up on its first turn, one
    untimed unit on each later one (the controls just switched back)."""

    def measure(units: int, seconds: float, *, first: bool, at_least: int) -> list[float]:
        return timer.measure(
            controls,
            units=units,
            warmup=warmup if first else min(warmup, 1),
            max_seconds=seconds,
            batch_guidance=batch_guidance,
            at_least=at_least,
        )

    return measure


def compute_rows(
    models: dict[str, tuple[DanyModel, Controls]],
    steps: Sequence[int],
    guidance: Sequence[str],
    lead: np.ndarray,
    music: np.ndarray | None,
    *,
    units: int,
    warmup: int,
    max_seconds: float,
    device: str = "cpu",
    forecast: bool = False,
    progress: Callable[[str], None] | None = None,
    rounds: int = ROUNDS,
) -> list[ComputeRow]:
    """One row per (model, steps, guidance mode), a step count's modes timed in turns; "one-pass" only
    for models with a distilled DMTD for their controls' alpha and chi."""
    rows = []
    for name, (model, base) in models.items():
        unit_ms = 1000.0 * model.cfg.unit_frames / model.cfg.fps
        timer = UnitTimer(model, lead, music, device=device, forecast=forecast)
        modes = [m for m in guidance if m != "one-pass" or model.distilled_for(base.alpha, base.chi)]
        for s in steps:
            measures = [
                _measure(
                    timer,
                    replace(base, steps=s, guidance=mode != "none", distilled=mode == "one-pass"),
                    warmup,
                    batch_guidance=mode != "sequential",
                )
                for mode in modes
            ]
            timed = _in_turns(measures, units, max_seconds, rounds)
            for mode, times in zip(modes, timed, strict=True):
                if progress:
                    progress(f"{name} steps={s} {mode}")
                p = np.percentile(times, [50, 95, 99])
                rows.append(
                    ComputeRow(name, s, mode, len(times), warmup, *map(float, p), unit_ms, tuple(times))
                )
    return rows


def live_guidance(model: DanyModel) -> str:
    """The guidance mode `dany live` runs with this model by default."""
    default = Controls()
    return "one-pass" if model.distilled_for(default.alpha, default.chi) else "batched"


def _timed_rows(
    model: DanyModel,
    lead: np.ndarray,
    music: np.ndarray | None,
    variants: Sequence[tuple[str, Controls, int]],
    *,
    device: str,
    progress: Callable[[str], None] | None,
    forecast: bool = False,
    units: int,
    warmup: int,
    max_seconds: float,
    rounds: int = ROUNDS,
) -> list[tuple[int, float, float, float]]:
    """(units timed, median ms, p99 ms, unit ms) of each (label, controls, partners) variant, each on
    its own traced engine warmed up for it, the variants timed in turns."""
    timers = [
        UnitTimer(model, lead, music, device=device, partners=partners, controls=controls, forecast=forecast)
        for _, controls, partners in variants
    ]
    measures = [_measure(t, c, warmup) for t, (_, c, _) in zip(timers, variants, strict=True)]
    timed = _in_turns(measures, units, max_seconds, rounds)
    out = []
    for (label, _, _), timer, times in zip(variants, timers, timed, strict=True):
        if progress:
            progress(label)
        p50, p99 = np.percentile(times, [50, 99])
        out.append((len(times), float(p50), float(p99), timer.engine.unit_ms))
    return out


@dataclass(frozen=True)
class TroupeRow:
    """A troupe of `partners` around one lead, one batched pass per unit, the live default controls."""

    partners: int
    units: int
    median_ms: float
    p99_ms: float
    unit_ms: float

    def as_dict(self) -> dict:
        return asdict(self)


def troupe_rows(
    model: DanyModel,
    sizes: Sequence[int],
    lead: np.ndarray,
    music: np.ndarray | None,
    *,
    device: str = "cpu",
    progress: Callable[[str], None] | None = None,
    **timing,
) -> list[TroupeRow]:
    """One row per troupe size (timing: units, warmup, max_seconds)."""
    variants = [(f"troupe of {n}", Controls(), n) for n in sizes]
    timed = _timed_rows(model, lead, music, variants, device=device, progress=progress, **timing)
    return [TroupeRow(n, *t) for n, t in zip(sizes, timed, strict=True)]


@dataclass(frozen=True)
class DraftRow:
    """One partner with `candidates` drafts of each own unit (the live default otherwise), with music."""

    candidates: int
    units: int
    median_ms: float
    p99_ms: float
    unit_ms: float

    def as_dict(self) -> dict:
        return asdict(self)


def draft_rows(
    model: DanyModel,
    counts: Sequence[int],
    lead: np.ndarray,
    music: np.ndarray,
    *,
    device: str = "cpu",
    progress: Callable[[str], None] | None = None,
    **timing,
) -> list[DraftRow]:
    """One row per draft count (timing: units, warmup, max_seconds): what stepping on the beat costs."""
    variants = [(f"{k} drafts", Controls(candidates=k), 1) for k in counts]
    timed = _timed_rows(model, lead, music, variants, device=device, progress=progress, **timing)
    return [DraftRow(k, *t) for k, t in zip(counts, timed, strict=True)]


def realtime_factor(
    model: DanyModel,
    lead: np.ndarray,
    music: np.ndarray | None,
    controls: Controls,
    *,
    runs: int,
    device: str,
    batch: int = 8,
    forecast: bool = False,
) -> dict:
    """Offline generation speed: seconds of motion per second of compute (median of runs), for one
    partner (`dany generate`) and for a batch of `batch` solos (how `dany evaluate` runs seeds and
    lambdas): partner seconds per second. `forecast`: as the commands make it by default."""
    seconds = len(lead) / model.cfg.fps

    def median_s(**kw) -> float:
        took = []
        for _ in range(runs):
            t0 = time.perf_counter()
            generate(model, lead, music, controls, device=device, forecast=forecast, **kw)
            took.append(time.perf_counter() - t0)
        return float(np.median(took))

    med = median_s()
    batch_s = median_s(partners=batch, seeds=list(range(batch)), together=False)
    return {
        "motion_s": seconds,
        "runs": runs,
        "median_s": med,
        "realtime_factor": seconds / med,
        "seconds_per_minute": 60.0 * med / seconds,
        "batch": batch,
        "batch_median_s": batch_s,
        "batch_realtime_factor": batch * seconds / batch_s,
        "forecast": forecast,
    }
