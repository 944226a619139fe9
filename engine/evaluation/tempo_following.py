"""Does the partner's step rate follow a change of tempo? Pooled over leads, step points and seeds.

One lead and a few seeds cannot say: the partner's step rate swings with the lead's figures by more
than a 1.25x step asks (docs/design.md, Tempo). So each held-out take is danced forwards, backwards
and forwards again (`there_and_back`), the music steps to `rate` times its tempo at 0.4 and at 0.6
of it (`CHANGES`), and every such run is paired with the same partner (same lead, same seed, same
clock) danced to the music without the step, which is the same motion up to the step. Steps (a foot
coming down after it rose, `touch_downs`) are counted in bins of seconds from the step (`EDGES_S`)
and pooled over the runs; the ratio of the stepped runs' steps to their controls' over each stretch
is what the step changed, the lead's own figures cancelling. The music issue asks the step rate to
follow within `FOLLOW_S` = 2 s: the ratio from then on (`late`) against the rate asked, with a 90 %
interval from resampling the pairs. The count itself is not rate-free (a lift played faster is seen
at fewer frames and more often stays under a step's rise), so each row also reads `at_once`: the
controls themselves played `rate` times faster from the step (`played_faster`), a partner that
follows at once with the very same motion; a partner that follows within 2 s reads about that.

Music: the takes' percussion (kick and hi-hat on each couple's footwork beat grid, re-rendered on
the stepped grid: a drum machine's step, onsets sharp), or a recording from its start, the rest
played faster from the step by the phase vocoder (`tempo_stepped`), its librosa beats moved with it;
either can step by varispeed instead (`varispeed_stepped`: a DJ's pitch fader). The lead dances as
recorded, or faster from the step too (`stepped_lead`: a lead who hears the step). Clock: room, the
engine as `dany live` runs it; model, on the clock that follows the beats (`runtime/tempo.py`,
`--follow-tempo`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from dany.engine.evaluation.baselines import run_engine
from dany.engine.evaluation.evaluate import EvalConfig
from dany.engine.evaluation.metrics.duet import touch_downs
from dany.engine.evaluation.musicality import stepped_beats, tempo_stepped, there_and_back, varispeed_stepped
from dany.engine.model.danymodel import DanyModel
from dany.engine.motion.take import Take
from dany.engine.motion.timewarp import resample_at
from dany.engine.runtime.stream import StreamEngine
from dany.engine.runtime.tempo import ModelTime

EDGES_S = (-6.0, 0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0)  # bins, seconds from the step
CHANGES = (0.4, 0.6)  # where in the danced lead the music steps
FOLLOW_S = 2.0  # the music issue: the step rate follows within 2 s
RESAMPLES = 2000  # bootstrap of the pairs for the ratio's interval
CLOCKS = ("room", "model")


def change_points(frames: int, fps: float) -> list[float]:
    """Seconds into a danced lead of `frames` where the music steps (`CHANGES` of it)."""
    return [round(c * frames / fps, 3) for c in CHANGES]


@dataclass
class Piece:
    """The music for one danced lead, steady and stepped: audio at `sample_rate` and beats (room frames)."""

    audio: np.ndarray
    beats: np.ndarray
    stepped: dict[float, tuple[np.ndarray, np.ndarray]]  # change (s) -> (audio, beats)


def percussion_piece(
    take: Take,
    frames: int,
    changes_s: Sequence[float],
    rate: float,
    sample_rate: int,
    *,
    varispeed: bool = False,
) -> Piece:
    """Percussion on the take's footwork beat grid over `frames` (the danced lead), and the same grid
    `rate` times faster from each change on, rendered again (a drum machine's tempo step), or with
    `varispeed` the steady track played faster (`varispeed_stepped`)."""
    from dany.engine.music.beatgrid import beat_grid, render_percussion

    fps, duration = take.fps, frames / take.fps
    grid = beat_grid(take.lead, take.partner, fps)
    steady = np.arange(grid.phase_s, duration, 60.0 / grid.bpm)
    audio = render_percussion(steady, duration, sample_rate)
    stepped = {}
    for change in changes_s:
        times = stepped_beats(steady, change, rate)
        more = times[-1] + (60.0 / grid.bpm / rate) * np.arange(1, int(duration * grid.bpm / 60 * rate))
        times = np.concatenate([times, more[more < duration]])
        sound = (
            varispeed_stepped(audio, sample_rate, change, rate)
            if varispeed
            else render_percussion(times, duration, sample_rate)
        )
        stepped[change] = (sound, times * fps)
    return Piece(audio, steady * fps, stepped)


def recording_piece(
    audio: np.ndarray,
    beats: np.ndarray,
    frames: int,
    fps: float,
    changes_s: Sequence[float],
    rate: float,
    sample_rate: int,
    *,
    varispeed: bool = False,
) -> Piece:
    """A recording (its librosa `beats`, frames) from its start over `frames`, and the same played `rate`
    times faster from each change on by the phase vocoder (pitch kept), or with `varispeed` by
    resampling (`varispeed_stepped`), its beats moved with it."""
    need = int(np.ceil(frames / fps * sample_rate))
    stepped = {}
    for change in changes_s:
        # only what the danced lead hears (`need` samples after the step at `rate`), and a second more,
        # which keeps the phase vocoder's last frames off what is heard
        heard = change * sample_rate + (need - change * sample_rate) * rate
        source = audio[: int(np.ceil(heard)) + sample_rate]
        step = varispeed_stepped if varispeed else tempo_stepped
        stepped[change] = (
            _fit(step(source, sample_rate, change, rate), need),
            stepped_beats(beats, change * fps, rate),
        )
    steady = _fit(audio, need)
    return Piece(steady, np.asarray(beats, np.float64), stepped)


def _fit(audio: np.ndarray, samples: int) -> np.ndarray:
    """The audio cut or padded with silence to `samples`, float32."""
    out = np.zeros(samples, np.float32)
    out[: min(samples, len(audio))] = audio[:samples]
    return out


def _faster_from(frames: int, change: float, rate: float) -> np.ndarray:
    """Source positions of `frames` frames: as they are before frame `change`, `rate` times faster from it."""
    at = np.arange(frames, dtype=np.float64)
    return np.where(at < change, at, change + (at - change) * rate)


def stepped_lead(lead: np.ndarray, change: float, rate: float) -> np.ndarray:
    """`there_and_back(lead)` danced `rate` times faster from frame `change` on (the lead hears the step
    too): as many frames, the dance carried on backwards once more where the faster one needs it."""
    source = np.concatenate([there_and_back(lead), lead[::-1]])
    return resample_at(source, _faster_from(3 * len(lead), change, rate))


def played_faster(joints: np.ndarray, change: float, rate: float) -> np.ndarray:
    """Frames (T, ...) as they are before frame `change` and `rate` times faster from it (fewer frames:
    the motion runs out sooner)."""
    n = len(joints)
    frames = int(np.floor(change + (n - 1 - change) / rate)) + 1 if change < n else n
    return resample_at(joints, _faster_from(frames, change, rate))


def binned_steps(joints: np.ndarray, fps: float, change_s: float, edges: Sequence[float] = EDGES_S):
    """Steps in each bin [edges[i], edges[i+1]) seconds from change_s; NaN where a bin is not wholly danced."""
    edges = np.asarray(edges, np.float64)
    at = touch_downs(joints, fps) / fps - change_s
    counts = np.histogram(at, bins=edges)[0].astype(np.float64)
    inside = (edges[:-1] >= -change_s) & (edges[1:] <= len(joints) / fps - change_s)
    counts[~inside] = np.nan
    return counts


def _ratio(step: np.ndarray, control: np.ndarray) -> float:
    """Pooled steps of the stepped runs over their controls' on the same bins (NaN: no control steps)."""
    both = np.isfinite(step) & np.isfinite(control)
    total = control[both].sum()
    return float(step[both].sum() / total) if total > 0 else float("nan")


def pooled(
    step: np.ndarray,
    control: np.ndarray,
    rate: float,
    edges=EDGES_S,
    *,
    at_once: np.ndarray | None = None,
    seed: int = 0,
) -> dict:
    """The figures of a row from paired counts (runs, bins): steps a second per bin, both ways, and the
    ratio in the first `FOLLOW_S` s after the step and from then on, with a 90 % interval for the latter;
    with `at_once` (the controls' counts played faster from the step) the same ratios of those."""
    edges = np.asarray(edges, np.float64)
    width = np.diff(edges)
    danced = np.isfinite(step).sum(axis=0)

    def per_second(counts: np.ndarray) -> list[float]:
        rates = np.nansum(counts, axis=0) / (np.maximum(danced, 1) * width)
        return [float(v) if n else float("nan") for v, n in zip(rates, danced, strict=True)]

    early = (edges[:-1] >= 0) & (edges[1:] <= FOLLOW_S)
    late = edges[:-1] >= FOLLOW_S
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(step), size=(RESAMPLES, len(step)))
    spread = np.array([_ratio(step[p][:, late], control[p][:, late]) for p in picks])
    lo, hi = np.nanpercentile(spread, [5, 95]) if np.isfinite(spread).any() else (np.nan, np.nan)
    return {
        "step": per_second(step),
        "control": per_second(control),
        "before": _ratio(step[:, edges[1:] <= 0], control[:, edges[1:] <= 0]),
        "early": _ratio(step[:, early], control[:, early]),
        "late": _ratio(step[:, late], control[:, late]),
        "late_lo": float(lo),
        "late_hi": float(hi),
        "asked": rate,
        "runs": len(step),
        "at_once_early": _ratio(at_once[:, early], control[:, early]) if at_once is not None else None,
        "at_once_late": _ratio(at_once[:, late], control[:, late]) if at_once is not None else None,
    }


def tempo_following(
    model: DanyModel,
    takes: Sequence[Take],
    pieces: Sequence[Piece],
    rate: float,
    cfg: EvalConfig | None = None,
    *,
    device: str = "cpu",
    lambdas: Sequence[float] = (0.0, 0.5),
    lead_steps: bool = False,
    progress: Callable[[int, int, str], None] | None = None,
) -> dict:
    """The study over `takes`, each danced there and back to its `pieces` (`percussion_piece`,
    `recording_piece`, made for the danced lead; with `lead_steps` the lead dances `rate` times faster
    from each step too): per lambda and clock, `pooled` over the takes, the step points and
    `cfg.samples` seeds. A model clock that never leaves 1 reuses the room's runs."""
    from dany.engine.music.features import MusicConfig
    from dany.engine.music.layout import SAMPLE_RATE
    from dany.engine.music.takemusic import recording_features

    cfg = cfg or EvalConfig()
    fps, unit = model.cfg.fps, model.cfg.unit_frames
    config = MusicConfig(fps=int(round(fps)))
    seeds = range(cfg.seed, cfg.seed + cfg.samples)

    def inputs(lead: np.ndarray, audio: np.ndarray, beats: np.ndarray, clock: str):
        if clock == "room":
            return lead, recording_features(audio, config, len(lead), beats), None
        time = ModelTime(len(lead), beats, fps, unit)
        if not time.moves and np.array_equal(time.positions, np.arange(len(time.positions))):
            return None  # the clock never leaves 1: the room's run, bit for bit
        return time.lead(lead), time.music(audio, SAMPLE_RATE), time

    # per take and clock: the steady music's inputs (None: the room's) and each step point's
    runs = []
    for take, piece in zip(takes, pieces, strict=True):
        lead = there_and_back(take.lead)
        leads = {c: stepped_lead(take.lead, c * fps, rate) if lead_steps else lead for c in piece.stepped}
        runs.append(
            {
                clock: (
                    inputs(lead, piece.audio, piece.beats, clock),
                    {c: inputs(leads[c], *piece.stepped[c], clock) for c in piece.stepped},
                )
                for clock in CLOCKS
            }
        )
    per_seed = sum(
        (steady is not None) + sum(given is not None for given in stepped.values())
        for r in runs
        for steady, stepped in r.values()
    )
    total, done = len(lambdas) * len(seeds) * per_seed, 0

    def dance(lam: float, seed: int, lead, music, time) -> np.ndarray:
        nonlocal done
        engine = StreamEngine(
            model, replace(cfg.controls, lam=lam), seed=seed, device=device, forecast=cfg.forecast
        )
        partner = run_engine(engine, lead, music)[0]
        done += 1
        if progress is not None:
            progress(done, total, f"tempo lambda {lam:g}")
        return partner if time is None else time.room(partner)

    rows = []
    for lam in lambdas:
        room = {}  # (take, seed, change or None) -> the room clock's partner, for a clock that stays at 1
        for clock in CLOCKS:
            step, control, at_once = [], [], []
            for k, run in enumerate(runs):
                steady, stepped = run[clock]
                for seed in seeds:
                    for change, given in ((None, steady), *stepped.items()):
                        partner = room[k, seed, change] if given is None else dance(lam, seed, *given)
                        if clock == "room":
                            room[k, seed, change] = partner
                        if change is None:
                            calm = partner
                        else:
                            step.append(binned_steps(partner, fps, change))
                            control.append(binned_steps(calm, fps, change))
                            at_once.append(binned_steps(played_faster(calm, change * fps, rate), fps, change))
            figures = pooled(np.array(step), np.array(control), rate, at_once=np.array(at_once))
            rows.append({"lambda": lam, "clock": clock, **figures})
    return {
        "rate": rate,
        "edges_s": list(EDGES_S),
        "changes": list(CHANGES),
        "follow_s": FOLLOW_S,
        "takes": [t.name for t in takes],
        "seeds": cfg.samples,
        "rows": rows,
    }
