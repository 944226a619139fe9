"""StreamEngine: the partner, one code unit at a time, causally.

Each step takes one complete unit of lead frames (and its music features, if any):
encode the lead unit, decide aligned or not (the streaming lambda rule), pre-fill
with DPGD and refine with DMTD under composed guidance over a sliding window whose
older partner units are held fixed, decode with the causal decoder's history (which
joins the units) and place the partner. Offline generation runs this same engine over
a recorded lead.
"""

from __future__ import annotations

import copy
import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from dany.engine.model.danymodel import DanyModel
from dany.engine.model.diffusion import cosine_alphas_cumprod, ddim_timesteps, inpaint, q_sample, sample
from dany.engine.model.dmtd import VARIANTS
from dany.engine.model.guidance import compose
from dany.engine.model.lam import LambdaSchedule
from dany.engine.model.tokens import from_tokens, history_mask, newest, newest_mask, to_tokens, token_mask
from dany.engine.motion.blend import ENGINE_JOIN, SeamBlender
from dany.engine.motion.placement import Floor
from dany.engine.motion.pose import MODEL_ROWS, ROOT_MOTION, body
from dany.engine.motion.skeleton import PELVIS
from dany.engine.music.layout import BEAT
from dany.engine.runtime.controls import KNOB, MAX_PARTNERS, Controls
from dany.engine.runtime.kernels import Kernels, Memory
from dany.engine.runtime.rhythm import BeatClock, on_beat
from dany.engine.runtime.unit import Member, UnitResult

TROUPE_DRAFT_ROWS = 8  # a troupe's drafts per own unit, all partners together (see `draft_count`)
FORECASTERS = ("repeat", "dpgd")  # how a forecasting engine guesses the lead's next unit


def one_pass(model: DanyModel, ctl: Controls) -> bool:
    """Whether DMTD's guidance runs as the model's distilled DMTD, in one row (docs/design.md,
    "Guidance in one pass"): asked for, and distilled at these alpha and chi."""
    return ctl.guidance and ctl.distilled and model.distilled_for(ctl.alpha, ctl.chi)


def guidance_mode(model: DanyModel, ctl: Controls) -> str:
    """How DMTD is guided under `ctl`, in a word: "one-pass" (the distilled DMTD), "variants" (DMTD's
    condition variants composed) or "none"; what `/engine/status` and `dany bench` call it."""
    if not ctl.guidance:
        return "none"
    return "one-pass" if one_pass(model, ctl) else "variants"


def guidance_text(model: DanyModel, ctl: Controls) -> str:
    """How DMTD is guided under `ctl`, for the commands' status lines."""
    mode = guidance_mode(model, ctl)
    if mode == "none":
        return "no guidance"
    if mode == "one-pass":
        return f"guidance in one pass (distilled at alpha {ctl.alpha:g}, chi {ctl.chi:g})"
    return "guidance from DMTD's variants"


class Dancer:
    """One partner's own part of the stream: its noise, lambda and lambda phase, its codes so far,
    and the join of its decoded units."""

    def __init__(self, seed: int, lam: float | None, window_units: int, phase: float = 0.0) -> None:
        self.lam = lam  # None: the controls' lambda
        self.gen = torch.Generator(device="cpu").manual_seed(seed)
        self.schedule = LambdaSchedule(phase)
        self.tokens: deque[torch.Tensor] = deque(maxlen=window_units)  # (2, C) normalised, per unit
        self.vectors: deque[torch.Tensor] = deque(maxlen=window_units)  # (2, C) code vectors
        self.aligned: deque[bool] = deque(maxlen=window_units)
        self.join = SeamBlender(weight=ENGINE_JOIN)

    def lam_for(self, ctl: Controls) -> float:
        """The lambda this partner dances under `ctl`: its own, or the controls'."""
        return ctl.lam if self.lam is None else self.lam

    def next_aligned(self, ctl: Controls) -> None:
        self.aligned.append(self.schedule.next(self.lam_for(ctl)))


@dataclass
class Coming:
    """Forecasting: the unit made ahead, its result placed against a guess of the lead (for whoever
    must have it at once), its model frames (P, f, 25, 3), and those placed against the real lead."""

    result: UnitResult
    frames: np.ndarray
    placed: list[np.ndarray] = field(default_factory=list)  # (P, 24, 3) per frame, in order


@dataclass
class Window:
    """A step's view of the sliding window for P partners: n units, tokens (P, 2n, C), upper units first."""

    n: int
    lead: torch.Tensor  # (1, 2n, C): the lead's codes as an aligned partner copies them
    aligned: torch.Tensor  # (P, n) bool
    music: torch.Tensor | None  # (1, n, F, D) standardised
    past: torch.Tensor  # (P, 2n, C): the held partner tokens (zeros for the newest unit)
    past_mask: torch.Tensor  # (1, 2n) bool: tokens of the held units
    noise: torch.Tensor  # (2, P, 2n, C): each partner's noise for the draft, then the refinement

    @property
    def token_aligned(self) -> torch.Tensor:
        return token_mask(self.aligned)


class StreamEngine:
    """Causal partner generation over a sliding window of the last W units, for one partner or a troupe.

    A troupe (partners > 1) shares the lead's encoding and the music, and every model
    pass runs all partners as one batch; each partner keeps its own seed (seed + i, or
    `seeds`), lambda, lambda phase (`phases`, 0 unless given) and history, so partner i of a
    troupe dances what it would dance alone (with one draft per unit: of several, the one kept
    depends on where the partner stands).
    Together, the partners are placed in slots around the lead and kept apart; with
    `together=False` each is placed as if it danced alone (batched solos, for evaluation).
    """

    def __init__(
        self,
        model: DanyModel,
        controls: Controls | None = None,
        *,
        seed: int = 0,
        deadline_ms: float | None = None,
        device: str | torch.device = "cpu",
        batch_guidance: bool = True,
        forecast: bool = False,
        forecaster: str = "repeat",
        partners: int = 1,
        lambdas: Sequence[float] | None = None,
        seeds: Sequence[int] | None = None,
        phases: Sequence[float] | None = None,
        together: bool = True,
        traced: bool = False,
    ) -> None:
        self.forecast = forecast  # each step makes the next unit's partner (docs/design.md, Forecast)
        if forecaster not in FORECASTERS:
            raise ValueError(f"forecaster must be one of {', '.join(FORECASTERS)}, got {forecaster!r}")
        if partners < 1 or (together and partners > MAX_PARTNERS):
            raise ValueError(f"partners must lie in 1..{MAX_PARTNERS} (together), got {partners}")
        if seeds is not None and len(seeds) != partners:
            raise ValueError(f"give one seed per partner ({partners}), got {len(seeds)}")
        if phases is not None and len(phases) != partners:
            raise ValueError(f"give one lambda phase per partner ({partners}), got {len(phases)}")
        if lambdas is not None:
            lambdas = [float(x) for x in lambdas]
            if len(lambdas) not in (1, partners):
                raise ValueError(f"give one lambda or one per partner ({partners}), got {len(lambdas)}")
            for lam in lambdas:
                KNOB["lam"].check(lam)
            lambdas = lambdas * partners if len(lambdas) == 1 else lambdas
        self.forecaster = forecaster
        self.partners, self.lambdas, self.together = partners, lambdas, together
        self.seeds = [int(x) for x in seeds] if seeds is not None else [seed + i for i in range(partners)]
        self.phases = [float(x) for x in phases] if phases is not None else [0.0] * partners
        self.batch_guidance = batch_guidance  # False: one forward per condition variant (benchmarks)
        self.model = model.eval().to(device)
        self.kernels = Kernels(self.model, traced=traced)  # traced: graphs for full windows (kernels.py)
        self.device = torch.device(device)
        self.cfg = model.cfg
        self.controls = controls or Controls()
        self._pending: Controls | None = None
        self.unit_ms = 1000.0 * self.cfg.unit_frames / self.cfg.fps
        self.deadline_ms = deadline_ms  # None: never fall back (offline)
        self.seed = seed
        self.abar = cosine_alphas_cumprod().to(self.device)
        self.reset()

    @property
    def partner_lambdas(self) -> list[float]:
        """Every partner's lambda in force, partner 0 first."""
        return [d.lam_for(self.controls) for d in self.dancers]

    # ---- controls -------------------------------------------------------------------------
    def set_controls(self, controls: Controls | None = None, /, **changes) -> Controls:
        """Validate and queue new controls, or changes to them; they take effect at the next unit.

        A new lambda is every partner's from then on (a troupe's own lambdas end)."""
        base = controls or self._pending or self.controls
        self._pending = replace(base, **changes)
        return self._pending

    def set_forecast(self, on: bool) -> None:
        """Make each unit a unit ahead (on) or once its lead is in (off), from the next step; the
        dance goes on. Switched on, the next step makes its own unit too (as the first does, the
        `opening`); switched off, the next step's partner is the unit already made ahead for it,
        placed against its lead (docs/design.md, Forecast)."""
        self.forecast = bool(on)

    def reset(self) -> None:
        """Forget the dance so far (a new piece): history, lambda phase, noise seed."""
        w = self.cfg.window_units
        f = self.cfg.unit_frames
        self.index = 0
        lams = self.lambdas or [None] * self.partners
        self.dancers = [Dancer(self.seeds[i], lams[i], w, self.phases[i]) for i in range(self.partners)]
        self.lead_gen = torch.Generator(device="cpu").manual_seed(self.seed)  # the dpgd forecaster's
        self.lead_frames: deque[np.ndarray] = deque(maxlen=w * f + 1)  # +1: the oldest frame's step
        self._recorded: deque[tuple[np.ndarray, torch.Tensor, np.ndarray]] = deque()  # `encode_ahead`
        self.lead_codes: deque[torch.Tensor] = deque(maxlen=w)  # (2,) code indices per unit
        self.music: deque[np.ndarray | None] = deque(maxlen=w)
        self.clock = BeatClock()  # the beats heard so far (docs/design.md, Steps on the beat)
        self._stepped = 0  # lead units stepped so far
        together = self.together and self.partners > 1
        self.floor = Floor(self.model.placement, self.cfg.fps, self.partners, together=together)
        self.fallback_steps: int | None = None
        self._ahead: np.ndarray | None = None  # the forecast lead unit's decoded body, until it arrives
        self._lead_rides = False  # forecasting: the lead's window waits to be decoded with the partners'
        self._coming: Coming | None = None  # forecasting: the unit made ahead, until it is placed
        self.opening: UnitResult | None = None  # forecasting: the first unit's partner, made lagged
        self.settled: UnitResult | None = None  # forecasting: the unit made ahead, placed against its lead

    @torch.no_grad()
    def warm_up(self, music: bool = True) -> None:
        """Make a traced engine's graphs for the steady state now (a full window, each count of
        partners that may need the models), so that no unit of a performance waits for one."""
        if not self.kernels.traced:
            return
        cfg, k = self.cfg, self.kernels
        w, c, d = cfg.window_units, cfg.vqvae.code_dim, cfg.denoiser.dim
        k.encode(torch.zeros(1, w * cfg.unit_frames, MODEL_ROWS, 3, device=self.device))
        drafts = self.draft_count(self.controls.candidates) if music else 1
        needing = range(1, self.partners + 1)  # how many partners may need the models in a unit
        batches = {p * d for p in needing for d in {1, drafts}}
        decodes = {self.partners} | {p * drafts for p in needing if drafts > 1}  # all, drafts of some
        for p in decodes | {p + 1 for p in decodes}:  # forecasting, the lead's window rides along
            k.decode(torch.zeros(p, w, 2, c, device=self.device))
        # DMTD's rows per draft: its guidance variants (a /ctl/alpha or /ctl/chi may leave the
        # distilled DMTD's), or one without guidance; the distilled DMTD's one, where it serves
        variants = 1 if not self.controls.guidance else 3 if music else 2
        denoisers = [(self.model.dmtd, variants, False)]
        if self.model.guided is not None and self.controls.guidance and self.controls.distilled:
            denoisers.append((self.model.guided, 1, True))
        for p in sorted(batches):
            x = torch.zeros(p, 2 * w, c, device=self.device)
            t = torch.zeros(p, dtype=torch.long, device=self.device)
            k.dpgd(x, t, x, torch.zeros(p, 2 * w, dtype=torch.bool, device=self.device))
            for dmtd, rows, guided in denoisers:
                k.dmtd(
                    x, t, dmtd.net.memory(torch.zeros(p * rows, 3 * w, d, device=self.device)), guided=guided
                )

    # ---- one unit -------------------------------------------------------------------------
    @torch.inference_mode()  # no autograd bookkeeping at all: 8 % faster than no_grad offline
    def step(
        self,
        lead_unit: np.ndarray,
        music_unit: np.ndarray | None = None,
        beats_ahead: np.ndarray | None = None,
    ) -> UnitResult:
        """Partner frames for one complete unit of lead frames (8, 24, 3) in world metres.

        Lagged: the partner of this same unit. Forecasting: the partner of the next unit,
        for the lead's codes as forecast from its codes so far; the first call also makes
        this unit's partner, the `opening`, so the history is whole. `beats_ahead`, when
        forecasting with music: the beat column (8,) of the unit to come where it is known
        before it is heard (a music file's beats), which its drafts step on; without it
        they step on beats extrapolated from the last ones (docs/design.md, Steps on the beat).
        A troupe's partners after the first are the result's `troupe`.
        """
        f = self.cfg.unit_frames
        lead_unit = np.asarray(lead_unit, dtype=np.float32)
        if lead_unit.shape != (f, 24, 3):
            raise ValueError(f"a lead unit is ({f}, 24, 3), got {lead_unit.shape}")
        if music_unit is not None and music_unit.shape != (f, self.cfg.music_dim):
            raise ValueError(f"a music unit is ({f}, {self.cfg.music_dim}), got {music_unit.shape}")
        if beats_ahead is not None and np.shape(beats_ahead) != (f,):
            raise ValueError(f"the beats ahead are a unit's beat column ({f},), got {np.shape(beats_ahead)}")
        started = time.perf_counter()
        self._lead_rides = False  # set again below when forecasting (a failed step may have left it)
        if self._pending is not None:
            if self._pending.lam != self.controls.lam:
                for dancer in self.dancers:
                    dancer.lam = None
            self.controls, self._pending = self._pending, None
        ctl = self.controls
        steps, mode = ctl.steps, "full"
        if self.fallback_steps is not None and self.fallback_steps < steps:
            steps, mode = self.fallback_steps, "fewer-steps"
        music = None if music_unit is None else np.asarray(music_unit, dtype=np.float32)
        if music is not None:
            self.clock.hear(music[:, BEAT], start=self._stepped * f)
        self._stepped += 1

        self.settled = self.settle(lead_unit)  # the unit made ahead for this lead unit, if one was
        lead_idx, lead_frames = self._encode_lead(lead_unit)
        error_mm = math.nan
        if self._ahead is not None:  # this unit was forecast and its partner already made
            error_mm = float(1000.0 * np.linalg.norm(self._ahead - body(lead_frames), axis=-1).mean())
            self.lead_codes[-1], self.music[-1] = lead_idx, music
            self._ahead = None
            if not self.forecast:
                # Forecasting has stopped: the unit made ahead is this unit's partner, as it went out.
                compute_ms = 1000.0 * (time.perf_counter() - started)
                return replace(self.settled, compute_ms=compute_ms, forecast_error_mm=error_mm)
        else:
            frames, idx = self._make_unit(lead_idx, music, ctl, steps, lead_unit)
            result = self._result(ctl, steps, mode, self.floor(frames, lead_unit), idx, lead_idx, started)
            if not self.forecast:
                return result
            self.opening = result
            started = time.perf_counter()

        # Forecast: the lead's next codes, then the partner for them (see docs/design.md, Forecast).
        # The music of the unit to come is not here yet: it gets the last unit's (and its beats
        # where they are known ahead).
        if music is not None and beats_ahead is not None:
            self.clock.hear(beats_ahead, start=self._stepped * f)
        guess = self.extrapolate(lead_unit)
        self._lead_rides = True  # the forecast lead's window is decoded with the partners' (_decode_newest)
        frames, idx = self._make_unit(self._forecast_lead(ctl), music, ctl, steps, guess)
        if self._lead_rides:  # no partner window was decoded with it: decoded alone
            self._decode_newest(torch.zeros(0))
        guessed = copy.deepcopy(self.floor)(frames, guess)  # the real one stays put
        result = self._result(ctl, steps, mode, guessed, idx, lead_idx, started)
        result = replace(result, forecast=True, forecast_error_mm=error_mm)
        self._coming = Coming(result, frames)
        return result

    # ---- a unit made ahead, placed as its lead arrives ------------------------------------
    @property
    def placed_frames(self) -> int | None:
        """Forecasting: the frames of the unit made ahead placed so far; None when none waits."""
        return None if self._coming is None else len(self._coming.placed)

    def place_frame(self, lead_frame: np.ndarray) -> np.ndarray | None:
        """Forecasting: every partner's next frame (P, 24, 3) of the unit made ahead, placed beside
        the lead frame (24, 3) of the same instant, just arrived; None when no frame is waiting.

        The partner's body was made a unit early; where it stands and faces is decided against
        the real lead, frame by frame, as the lead's frames come in (docs/design.md, Forecast)."""
        coming = self._coming
        if coming is None or len(coming.placed) == len(coming.frames[0]):
            return None
        lead_frame = np.asarray(lead_frame, dtype=np.float32)
        if lead_frame.shape != (24, 3):
            raise ValueError(f"a lead frame is (24, 3), got {lead_frame.shape}")
        poses = self.floor.frame(coming.frames[:, len(coming.placed)], lead_frame)
        coming.placed.append(poses)
        return poses

    def settle(self, lead_unit: np.ndarray) -> UnitResult | None:
        """Forecasting: the unit made ahead, every frame placed against its real lead unit (8, 24, 3)
        (those `place_frame` has not placed yet now); None when no unit was made ahead."""
        coming, self._coming = self._coming, None
        if coming is None:
            return None
        n = len(coming.placed)
        rest = self.floor(
            coming.frames[:, n:], np.asarray(lead_unit, dtype=np.float32)[n:]
        )  # causal: as frame by frame
        placed = (
            np.concatenate([np.stack(coming.placed, axis=1), rest], axis=1) if n else rest
        )  # (P, f, 24, 3)
        result = coming.result
        troupe = tuple(replace(m, partner=p) for m, p in zip(result.troupe, placed[1:], strict=True))
        return replace(result, partner=placed[0], troupe=troupe)

    def _make_unit(
        self, lead_idx: torch.Tensor, music: np.ndarray | None, ctl: Controls, steps: int, lead: np.ndarray
    ) -> tuple[np.ndarray, torch.Tensor]:
        """The window's next unit: the lead's codes for it (as danced or as forecast) and its music
        join the window, each partner takes its lambda decision, and every partner's unit is made
        (its drafts placed beside `lead`, the lead's world frames of the unit or the guess of them)."""
        self.lead_codes.append(lead_idx)
        self.music.append(music)
        for dancer in self.dancers:
            dancer.next_aligned(ctl)
        return self._partner_frames(ctl, steps, lead)

    def _partner_frames(self, ctl: Controls, steps: int, lead: np.ndarray) -> tuple[np.ndarray, torch.Tensor]:
        """Generate and snap the window's newest unit for every partner: its model frames
        (P, f, 25, 3) and code indices (P, 2). With music whose beats are known, each partner
        not copying the lead makes `candidates` drafts and keeps the one on the beat (rhythm.py)."""
        k = self._drafts(ctl)
        tokens, pinned = self._generate(ctl, steps, k)  # (P k, 2, C) normalised tokens of the new unit
        vectors = self.model.vectors(tokens)  # (P k, 1, 2, C): a one-unit window each
        idx = self.model.vqvae.quantize(vectors)[:, 0]  # (P k, 2) nearest codes
        idx[pinned.repeat_interleave(k)] = self.lead_codes[-1]  # residual snapping need not give them back
        snapped = self.model.vqvae.codes(idx[:, None])[:, 0]  # (P k, 2, C)
        rows = torch.arange(self.partners) * k
        free = [p for p in range(self.partners) if not bool(pinned[p])] if k > 1 else []
        drafts = None
        if free:
            drafts = self._decode_drafts(snapped, free, k)  # (len(free) k, f, 25, 3)
            start = self.index * self.cfg.unit_frames
            for i, p in enumerate(free):
                placer = self.floor.placers[p]
                placed = np.stack(
                    [self._try(self.dancers[p], placer, d, lead) for d in drafts[i * k : (i + 1) * k]]
                )
                rows[p] += int(
                    np.argmax(on_beat(np.array(placer.recent), placed, start, self.clock, self.cfg.fps))
                )
        normalised = self.model.tokens(snapped[rows][:, None])
        for p, dancer in enumerate(self.dancers):
            dancer.vectors.append(snapped[rows[p]])
            dancer.tokens.append(normalised[p])
        # every partner drafted: the kept drafts are decoded already (rows index `drafts` then)
        kept = drafts[rows.numpy()] if len(free) == self.partners else None
        return self._decode(kept), idx[rows]

    @staticmethod
    def _try(dancer: Dancer, placer, frames: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """World joints (f, 24, 3) of a draft's model frames (f, 25, 3) joined and placed as they would
        be, on copies of the dancer's join and placement (which stay as they are)."""
        frames = np.array(frames)
        frames[:, :ROOT_MOTION] = copy.deepcopy(dancer.join)(frames[:, :ROOT_MOTION])
        return copy.deepcopy(placer)(frames, lead)

    @property
    def _hearing(self) -> bool:
        """Whether every unit in the window came with music (the models hear it, the drafts step on it)."""
        return all(m is not None for m in self.music)

    def _drafts(self, ctl: Controls) -> int:
        """Drafts per partner for the newest unit: `draft_count` while the music's beats are known,
        else one. The same for every partner, and drawn (its noise) whether or not the partner's unit
        needs them, so a partner's stream does not depend on the others' (batched solos)."""
        if ctl.candidates == 1 or self.clock.period is None or not self._hearing:
            return 1
        return self.draft_count(ctl.candidates)

    def draft_count(self, candidates: int) -> int:
        """Drafts per partner of each own unit: `candidates`, but a troupe dancing together shares
        TROUPE_DRAFT_ROWS rows among its partners (at least one each), so its cost grows with its
        size no faster than a solo's drafts. Batched solos keep theirs: each equals its single run."""
        if self.together and self.partners > 1:
            return max(1, min(candidates, TROUPE_DRAFT_ROWS // self.partners))
        return candidates

    def _result(self, ctl, steps, mode, placed, idx, lead_idx, started) -> UnitResult:
        """The unit's record: every partner's placed frames (P, f, 24, 3) and codes (P, 2), the timing."""
        compute_ms = 1000.0 * (time.perf_counter() - started)
        self._adapt(compute_ms, ctl.steps, steps)
        members = [
            Member(placed[p], bool(d.aligned[-1]), d.lam_for(ctl), (int(idx[p, 0]), int(idx[p, 1])))
            for p, d in enumerate(self.dancers)
        ]
        first = members[0]
        result = UnitResult(
            index=self.index,
            aligned=first.aligned,
            compute_ms=compute_ms,
            mode=mode,  # "full", or "fewer-steps" after a missed deadline
            lam=first.lam,
            steps=steps,
            guidance=guidance_mode(self.model, ctl),
            partner=first.partner,
            partner_codes=first.partner_codes,
            lead_codes=(int(lead_idx[0]), int(lead_idx[1])),
            troupe=tuple(members[1:]),
        )
        self.index += 1
        return result

    def _lead_window(self) -> torch.Tensor:
        """The lead's units so far as tokens (1, 2n, C), from their codes."""
        return self.model.tokens(self.model.vqvae.codes(torch.stack(list(self.lead_codes))[None]))

    def _forecast_lead(self, ctl: Controls) -> torch.Tensor:
        """The lead's next unit's codes (2,), by `forecaster`: "repeat" (the lead's last unit again)
        or "dpgd" (DPGD fills the newest unit of the lead's window, its past known)."""
        if self.forecaster == "repeat":
            return self.lead_codes[-1].clone()
        past = from_tokens(self._lead_window())[0]  # (n, 2, C)
        units = torch.cat([past, torch.zeros_like(past[-1:])])
        units = units[-self.cfg.window_units :]  # the lead's past, the unit to come unknown
        n = len(units)
        selected = to_tokens(units[None])
        known = history_mask(n, self.device)
        noise = torch.randn(selected.shape, generator=self.lead_gen).to(self.device)

        def dpgd(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.kernels.dpgd(x_t, t, selected * known[..., None], known)

        out = sample(
            inpaint(dpgd, selected, known[..., None]), noise, ddim_timesteps(ctl.dpgd_steps), self.abar
        )
        return self.model.vqvae.quantize(self.model.vectors(newest(out)))[0, 0]

    def _decode_newest(self, vectors: torch.Tensor) -> np.ndarray:
        """The newest unit's model frames (B, f, 25, 3) of windows of code vectors (B, n, 2, C).

        While the forecast lead's window waits (`_lead_rides`), it is decoded in the same call
        (one call of B + 1 rows costs about a row more than B, where two calls cost a call more;
        the rows come out the same to float rounding) and its newest unit's body, as an aligned
        partner would copy it, is kept as `_ahead`, to measure the forecast by when the lead arrives."""
        f = self.cfg.unit_frames
        lead = self.model.vectors(self._lead_window()) if self._lead_rides else None
        if lead is not None and (len(vectors) == 0 or lead.shape[1:] == vectors.shape[1:]):
            vectors = torch.cat([vectors, lead]) if len(vectors) else lead
            self._lead_rides = False
        else:
            lead = None
        out = self.kernels.decode(vectors)[:, -f:].cpu().numpy()
        if lead is not None:
            self._ahead, out = body(out[-1]), out[:-1]
        return out

    def extrapolate(self, lead_unit: np.ndarray) -> np.ndarray:
        """The lead over the next unit as guessed from this one: its last pose carried on at the
        unit's mean floor velocity. A forecast partner stands against it until the real lead's
        frames are in (and for good where they never come)."""
        f = len(lead_unit)
        step = (lead_unit[-1, PELVIS] - lead_unit[0, PELVIS]) / max(1, f - 1)
        step[1] = 0.0
        return lead_unit[-1][None] + step * np.arange(1, f + 1, dtype=np.float32)[:, None, None]

    def _encode_lead(self, lead_unit: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
        """The lead unit's codes (2,) and its model frames (8, 25, 3) as an aligned partner copies them."""
        self.lead_frames.extend(lead_unit)
        if self._recorded:  # encoded ahead (`encode_ahead`): used while the lead is the one expected
            expected, idx, frames = self._recorded.popleft()
            if np.array_equal(expected, lead_unit):
                return idx, frames
            self._recorded.clear()
        window = self._lead_window_frames(np.stack(self.lead_frames))
        idx = self.kernels.encode(torch.as_tensor(window[None], dtype=torch.float32, device=self.device))
        return idx[0, -1].to(self.device), window[-self.cfg.unit_frames :]

    def _lead_window_frames(self, frames: np.ndarray) -> np.ndarray:
        """Model frames of the lead's window (whole units) from its world frames so far (and the
        one before the window, which gives the first frame's step)."""
        return self.model.lead_as_partner(frames)[len(frames) % self.cfg.unit_frames :]

    @torch.inference_mode()
    def encode_ahead(self, lead: np.ndarray, batch: int = 64) -> None:
        """Encode a recorded lead's units (T, 24, 3), T whole units, before stepping through them:
        each unit's window as the stream would, `batch` windows per model call instead of one.
        Offline only: every unit's codes are those of the stream to float rounding (a batched
        convolution may sum in another order; on the CMU takes no code differs). `step` uses
        them while its lead units are these, in order, from the engine's current state."""
        f, keep = self.cfg.unit_frames, self.lead_frames.maxlen
        history = np.stack(self.lead_frames) if self.lead_frames else np.zeros((0, 24, 3), np.float32)
        start = len(history)
        frames = np.concatenate([history, np.asarray(lead, dtype=np.float32)])
        windows = [
            self._lead_window_frames(frames[max(0, end - keep) : end])
            for end in range(start + f, len(frames) + 1, f)
        ]
        codes: list[torch.Tensor] = []
        for i in range(0, len(windows), batch):
            chunk = windows[i : i + batch]
            by_length: dict[int, list[int]] = {}
            for j, w in enumerate(chunk):
                by_length.setdefault(len(w), []).append(j)
            out: list[torch.Tensor | None] = [None] * len(chunk)
            for js in by_length.values():
                x = torch.as_tensor(np.stack([chunk[j] for j in js]), dtype=torch.float32, device=self.device)
                idx = self.model.encode(x)[:, -1]  # (B, 2)
                for j, row in zip(js, idx, strict=True):
                    out[j] = row
            codes += out
        units = np.asarray(lead, dtype=np.float32).reshape(-1, f, 24, 3)
        self._recorded = deque((u, c, w[-f:]) for u, c, w in zip(units, codes, windows, strict=True))

    def _window(self, dancers: list[Dancer], drafts: int = 1) -> Window:
        """The sliding window's inputs for these partners' newest unit, and their noise for it,
        `drafts` rows per partner (partner-major).

        Every partner draws the unit's noise from its own generator, whether or not its
        unit needs the models (see `_generate`): its stream does not depend on the others'.
        """
        n = len(self.lead_codes)
        lead = self._lead_window()  # (1, 2n, C)
        aligned = torch.tensor([list(d.aligned) for d in dancers], device=self.device).repeat_interleave(
            drafts, 0
        )
        music = None
        if self._hearing:
            frames = torch.from_numpy(np.concatenate(list(self.music)))[None].to(self.device)
            music = self.model.music_units(frames)
        zeros = lead.new_zeros(2, lead.shape[-1])
        held = [list(d.tokens)[-(n - 1) :] if n > 1 else [] for d in dancers]  # (2, C) per held unit
        past = to_tokens(torch.stack([torch.stack([*h, zeros]) for h in held])).repeat_interleave(drafts, 0)
        noise = torch.stack(
            [
                torch.cat([torch.randn(lead.shape, generator=d.gen) for d in dancers for _ in range(drafts)])
                for _ in range(2)
            ]
        ).to(self.device)
        return Window(n, lead, aligned, music, past, history_mask(n, self.device), noise)

    def _generate(self, ctl: Controls, steps: int, drafts: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """The newest unit's tokens (P drafts, 2, C), `drafts` rows per partner, and which partners
        are pinned (P,) bool.

        An aligned unit with `pin_aligned` is the lead's codes, exactly, whatever the
        models say: it skips them (after drawing its noise, so its stream stays the same).
        """
        w = self._window(self.dancers, drafts)
        out = newest(w.lead).expand(self.partners * drafts, -1, -1).clone()
        pinned = w.aligned[::drafts, -1] if ctl.pin_aligned else torch.zeros(self.partners, dtype=torch.bool)
        if not bool(pinned.all()):
            keep = (~pinned.repeat_interleave(drafts)).nonzero().squeeze(1)
            w = replace(w, aligned=w.aligned[keep], past=w.past[keep], noise=w.noise[:, keep])
            out[keep] = newest(self._refine(w, self._prefill(w, ctl), ctl, steps))
        return out, pinned

    def _prefill(self, w: Window, ctl: Controls) -> torch.Tensor | None:
        """DPGD: fill what is unknown; known = the held past units + the lead's codes if aligned."""
        known = w.past_mask | (newest_mask(w.n, self.device) & w.token_aligned)
        selected = torch.where(w.past_mask[..., None], w.past, w.lead * w.token_aligned[..., None])

        def dpgd(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.kernels.dpgd(x_t, t, selected, known)

        return sample(
            inpaint(dpgd, selected, known[..., None]), w.noise[0], ddim_timesteps(ctl.dpgd_steps), self.abar
        )

    def _refine(self, w: Window, prefill: torch.Tensor | None, ctl: Controls, steps: int) -> torch.Tensor:
        """DMTD: noise the pre-generated codes (pure noise without them), denoise under guidance."""
        timesteps = ddim_timesteps(steps, ctl.strength if prefill is not None else 1.0)
        x = w.noise[1]
        if prefill is not None:
            t0 = torch.full((len(x),), timesteps[0], dtype=torch.long, device=self.device)
            x = q_sample(prefill, t0, x, self.abar)
        denoise = self._dmtd_denoiser(w, ctl)
        known, mask = w.past, w.past_mask
        if ctl.pin_aligned:
            mask = mask | w.token_aligned  # past aligned units are held already, as generated
            known = torch.where(w.past_mask[..., None], w.past, w.lead)
        return sample(inpaint(denoise, known, mask[..., None]), x, timesteps, self.abar)

    def _dmtd_denoiser(self, w: Window, ctl: Controls):
        """DMTD's x0 prediction under composed guidance, for the window's P partners.

        The condition tokens, and every block's keys and values of them, do not depend on
        x_t or t: made once per unit, not once per step. Where the model's distilled DMTD
        was made for these alpha and chi, it gives the composed prediction in one row a
        draft. Otherwise only the newest unit's prediction is kept (the rest is held), so
        only the variants its composition weighs are run: the lead-only one for an aligned
        newest unit, the music-only one for the others. Without music the music variants
        equal the unconditional and the lead ones.
        """
        p, music = len(w.aligned), w.music
        if one_pass(self.model, ctl):  # the distilled DMTD: both conditions, guidance composed in one row
            memory = self._memory(w, [VARIANTS["lm"]], self.model.guided)
            return lambda x_t, t: self.kernels.dmtd(x_t, t, memory, guided=True)
        if not ctl.guidance:  # one variant: whatever conditions there are, kept
            memory = self._memory(w, [VARIANTS["lm"]])
            return lambda x_t, t: self.kernels.dmtd(x_t, t, memory)
        newest_aligned = w.aligned[:, -1]
        names = ["u", "l"]
        if music is not None:
            names = (
                ["u"] + ["l"] * bool(newest_aligned.any()) + ["m"] * bool((~newest_aligned).any()) + ["lm"]
            )
        v = len(names)
        memory = self._memory(w, [VARIANTS[name] for name in names])  # partner-major: row p * V + variant
        phi = w.token_aligned[..., None].float()

        def forward(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            if self.batch_guidance:  # each partner's x_t widens to its variants at the cross-attention
                return self.kernels.dmtd(x_t, t, memory)
            rows = [
                self.kernels.dmtd(
                    x_t[i // v : i // v + 1],
                    t[i // v : i // v + 1],
                    [(k[i : i + 1], m[i : i + 1]) for k, m in memory],
                )
                for i in range(p * v)
            ]
            return torch.cat(rows)

        def denoise(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            out = dict(zip(names, forward(x_t, t).unflatten(0, (p, v)).unbind(1), strict=True))
            u = out["u"]
            if music is None:
                return compose(u, out["l"], u, out["l"], phi, ctl.alpha, ctl.chi)
            return compose(u, out.get("l", u), out.get("m", u), out["lm"], phi, ctl.alpha, ctl.chi)

        return denoise

    def _memory(self, w: Window, variants: list[tuple[bool, bool]], dmtd=None) -> Memory:
        """Every block's cross-attention keys and values of each row's conditions under each variant
        ((keep lead, keep music) pairs), row p * V + variant, for `dmtd` (DMTD's own by default).
        Rows with the same aligned units (a partner's drafts; partners in the same lambda phase)
        share their conditions: each distinct one is made once, then given to its rows."""
        dmtd, v = self.model.dmtd if dmtd is None else dmtd, len(variants)
        masks, row_mask = torch.unique(w.aligned, dim=0, return_inverse=True)
        q = len(masks)
        keeps = torch.tensor(variants, device=self.device).repeat(q, 1)  # (Q V, 2)
        cond = dmtd.conditions(
            w.lead.expand(q * v, -1, -1),
            masks.repeat_interleave(v, 0),
            None if w.music is None else w.music.expand(q * v, -1, -1, -1),
            ~keeps[:, 0],
            ~keeps[:, 1],
        )
        rows = (row_mask[:, None] * v + torch.arange(v, device=self.device)).flatten()
        return [(k[rows], m[rows]) for k, m in dmtd.net.memory(cond)]

    def _decode(self, decoded: np.ndarray | None = None) -> np.ndarray:
        """Every partner's newest unit as model frames (P, f, 25, 3): decoded with its history (or
        `decoded` so already) and joined to the frames before it (the body rows; docs/design.md, Seams)."""
        if decoded is None:
            vectors = torch.stack([torch.stack(list(d.vectors)) for d in self.dancers])  # (P, n, 2, C)
            decoded = self._decode_newest(vectors)  # (P, 8, 25, 3) model frames
        poses = np.array(decoded)
        for p, dancer in enumerate(self.dancers):
            poses[p, :, :ROOT_MOTION] = dancer.join(poses[p, :, :ROOT_MOTION])
        return poses

    def _decode_drafts(self, snapped: torch.Tensor, free: list[int], k: int) -> np.ndarray:
        """Model frames (len(free) k, f, 25, 3) of the k drafts of each partner in `free` (rows of
        snapped (P k, 2, C)) of the newest unit, each decoded after that partner's history, before the join."""
        w = self.cfg.window_units
        vectors = torch.stack(
            [
                torch.stack([*list(self.dancers[p].vectors)[-(w - 1) :], snapped[p * k + j]])
                for p in free
                for j in range(k)
            ]
        )  # (len(free) k, n, 2, C)
        return self._decode_newest(vectors)

    def _adapt(self, compute_ms: float, wanted: int, ran: int) -> None:
        """After a unit over the deadline, run fewer steps; earn them back when there is room."""
        if self.deadline_ms is None:
            return
        if compute_ms > self.deadline_ms:
            self.fallback_steps = max(1, ran // 2)
        elif self.fallback_steps is not None and compute_ms < 0.5 * self.deadline_ms:
            self.fallback_steps = None if ran * 2 >= wanted else ran * 2
