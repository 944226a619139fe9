"""StreamEngine: the partner, one code unit at a time, causally.

Each step takes one complete unit of lead frames (and its music features, if any):
encode the lead unit, decide aligned or not (the streaming lambda rule), pre-fill
with DPGD and refine with DMTD under composed guidance over a sliding window whose
older partner units are held fixed, decode with the causal decoder's history (which
joins the units) and place the partner. Offline generation runs this same engine over
a recorded lead.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
import torch

from dany.engine.model.danymodel import DanyModel
from dany.engine.model.diffusion import cosine_alphas_cumprod, ddim_timesteps, inpaint, q_sample, sample
from dany.engine.model.guidance import compose
from dany.engine.model.lam import LambdaSchedule
from dany.engine.model.tokens import history_mask, newest, newest_mask, to_tokens, token_mask
from dany.engine.motion.placement import Placer
from dany.engine.motion.pose import body
from dany.engine.motion.skeleton import PELVIS
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.unit import UnitResult

FORECASTERS = ("repeat", "dpgd")  # how a forecasting engine guesses the lead's next unit


@dataclass
class Window:
    """A step's view of the sliding window: n units, tokens (1, 2n, C), upper units first."""

    n: int
    lead: torch.Tensor  # the lead's codes as an aligned partner copies them
    aligned: torch.Tensor  # (1, n) bool
    music: torch.Tensor | None  # (1, n, F, D) standardised
    past: torch.Tensor  # the held partner tokens (zeros for the newest unit)
    past_mask: torch.Tensor  # (1, 2n) bool: tokens of the held units

    @property
    def token_aligned(self) -> torch.Tensor:
        return token_mask(self.aligned)


class StreamEngine:
    """Causal partner generation over a sliding window of the last W units."""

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
    ) -> None:
        self.forecast = forecast  # each step makes the next unit's partner (docs/design.md, Forecast)
        if forecaster not in FORECASTERS:
            raise ValueError(f"forecaster must be one of {', '.join(FORECASTERS)}, got {forecaster!r}")
        self.forecaster = forecaster
        self.batch_guidance = batch_guidance  # False: one forward per condition variant (benchmarks)
        self.model = model.eval().to(device)
        self.device = torch.device(device)
        self.cfg = model.cfg
        self.controls = controls or Controls()
        self._pending: Controls | None = None
        self.unit_ms = 1000.0 * self.cfg.unit_frames / self.cfg.fps
        self.deadline_ms = deadline_ms  # None: never fall back (offline)
        self.seed = seed
        self.abar = cosine_alphas_cumprod().to(self.device)
        self.reset()

    # ---- controls -------------------------------------------------------------------------
    def set_controls(self, controls: Controls | None = None, /, **changes) -> Controls:
        """Validate and queue new controls, or changes to them; they take effect at the next unit."""
        base = controls or self._pending or self.controls
        self._pending = replace(base, **changes)
        return self._pending

    def reset(self) -> None:
        """Forget the dance so far (a new piece): history, lambda phase, noise seed."""
        w = self.cfg.window_units
        f = self.cfg.unit_frames
        self.index = 0
        self.schedule = LambdaSchedule()
        self.gen = torch.Generator(device="cpu").manual_seed(self.seed)
        self.lead_frames: deque[np.ndarray] = deque(maxlen=w * f + 1)  # +1: the oldest frame's step
        self.lead_tokens: deque[torch.Tensor] = deque(maxlen=w)  # (2, C) per unit
        self.partner_tokens: deque[torch.Tensor] = deque(maxlen=w)
        self.partner_vectors: deque[torch.Tensor] = deque(maxlen=w)  # (2, C) code vectors
        self.music: deque[np.ndarray | None] = deque(maxlen=w)
        self.aligned: deque[bool] = deque(maxlen=w)
        self.placer = Placer(self.model.placement, self.cfg.fps)
        self.fallback_steps: int | None = None
        self._ahead: np.ndarray | None = None  # the forecast lead unit's decoded body, until it arrives
        self.opening: UnitResult | None = None  # forecasting: the first unit's partner, made lagged

    # ---- one unit -------------------------------------------------------------------------
    @torch.no_grad()
    def step(self, lead_unit: np.ndarray, music_unit: np.ndarray | None = None) -> UnitResult:
        """Partner frames for one complete unit of lead frames (8, 24, 3) in world metres.

        Lagged (the default): the partner of this same unit. Forecasting: the partner of
        the next unit, for the lead's codes as forecast from its codes so far; the first
        call also makes this unit's partner, the `opening`, so the history is whole.
        """
        f = self.cfg.unit_frames
        lead_unit = np.asarray(lead_unit, dtype=np.float32)
        if lead_unit.shape != (f, 24, 3):
            raise ValueError(f"a lead unit is ({f}, 24, 3), got {lead_unit.shape}")
        if music_unit is not None and music_unit.shape != (f, self.cfg.music_dim):
            raise ValueError(f"a music unit is ({f}, {self.cfg.music_dim}), got {music_unit.shape}")
        started = time.perf_counter()
        if self._pending is not None:
            self.controls, self._pending = self._pending, None
        ctl = self.controls
        steps, mode = ctl.steps, "full"
        if self.fallback_steps is not None and self.fallback_steps < steps:
            steps, mode = self.fallback_steps, "fewer-steps"
        music = None if music_unit is None else np.asarray(music_unit, dtype=np.float32)

        lead_idx, lead_frames = self._encode_lead(lead_unit)
        lead_token = self.model.tokens(self.model.vqvae.codes(lead_idx[None, None]))[0]
        error_mm = math.nan
        if self._ahead is not None:  # this unit was forecast and its partner already made
            error_mm = float(1000.0 * np.linalg.norm(self._ahead - body(lead_frames), axis=-1).mean())
            self.lead_tokens[-1], self.music[-1] = lead_token, music
            self._ahead = None
        else:
            aligned = self.schedule.next(ctl.lam)
            self.lead_tokens.append(lead_token)
            self.music.append(music)
            self.aligned.append(aligned)
            result = self._partner_unit(ctl, steps, mode, lead_unit, lead_idx, started)
            if not self.forecast:
                return result
            self.opening = result
            started = time.perf_counter()

        # Forecast: the lead's next codes, then the partner for them (see docs/design.md).
        ahead = self._forecast_lead(ctl)
        self.lead_tokens.append(ahead)
        self.music.append(music)  # the music of the unit to come is not here yet: the last unit's
        self.aligned.append(self.schedule.next(ctl.lam))
        self._ahead = self._decode_lead_newest()
        result = self._partner_unit(ctl, steps, mode, self.extrapolate(lead_unit), lead_idx, started)
        return replace(result, forecast=True, forecast_error_mm=error_mm)

    def _partner_unit(self, ctl, steps, mode, lead_world, lead_idx, started) -> UnitResult:
        """Generate, snap, decode and place the window's newest unit."""
        tokens = self._generate(ctl, steps)  # (2, C) normalised tokens of the new unit
        vectors = self.model.vectors(tokens[None])  # (1, 1, 2, C): a one-unit window
        idx = self.model.vqvae.quantize(vectors)[0, 0]  # (2,) nearest codes
        snapped = self.model.vqvae.codes(idx[None, None])[0, 0]  # (2, C)
        self.partner_vectors.append(snapped)
        self.partner_tokens.append(self.model.tokens(snapped[None, None])[0])

        partner = self._decode_and_place(lead_world)
        compute_ms = 1000.0 * (time.perf_counter() - started)
        self._adapt(compute_ms, ctl.steps, steps)
        result = UnitResult(
            index=self.index,
            aligned=bool(self.aligned[-1]),
            compute_ms=compute_ms,
            mode=mode,  # "full", or "fewer-steps" after a missed deadline
            lam=ctl.lam,
            steps=steps,
            partner=partner,
            partner_codes=(int(idx[0]), int(idx[1])),
            lead_codes=(int(lead_idx[0]), int(lead_idx[1])),
        )
        self.index += 1
        return result

    def _forecast_lead(self, ctl: Controls) -> torch.Tensor:
        """The lead's next unit (2, C) tokens, by `forecaster`: "repeat" (the lead's last unit again)
        or "dpgd" (DPGD fills the newest unit of the lead's window, its past known)."""
        if self.forecaster == "repeat":
            return self.lead_tokens[-1].clone()
        units = torch.stack([*self.lead_tokens, torch.zeros_like(self.lead_tokens[-1])])
        units = units[-self.cfg.window_units :]  # the lead's past, the unit to come unknown
        n = len(units)
        selected = to_tokens(units[None])
        known = history_mask(n, self.device)
        noise = torch.randn(selected.shape, generator=self.gen).to(self.device)

        def dpgd(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.model.dpgd(x_t, t, selected * known[..., None], known)

        out = sample(
            inpaint(dpgd, selected, known[..., None]), noise, ddim_timesteps(ctl.dpgd_steps), self.abar
        )
        vectors = self.model.vectors(newest(out))  # (1, 1, 2, C)
        snapped = self.model.vqvae.codes(self.model.vqvae.quantize(vectors))
        return self.model.tokens(snapped)[0]

    def _decode_lead_newest(self) -> np.ndarray:
        """The forecast lead unit's body (8, 24, 3), as an aligned partner would copy it, decoded."""
        f = self.cfg.unit_frames
        vectors = self.model.vectors(to_tokens(torch.stack(list(self.lead_tokens))[None]))
        return body(self.model.vqvae.decode(vectors)[0, -f:].cpu().numpy())

    def extrapolate(self, lead_unit: np.ndarray) -> np.ndarray:
        """The lead over the next unit, for placing a forecast partner: its last pose carried on
        at its last unit's mean floor velocity."""
        f = len(lead_unit)
        step = (lead_unit[-1, PELVIS] - lead_unit[0, PELVIS]) / max(1, f - 1)
        step[1] = 0.0
        return lead_unit[-1][None] + step * np.arange(1, f + 1, dtype=np.float32)[:, None, None]

    def _encode_lead(self, lead_unit: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
        """The lead unit's codes (2,) and its model frames (8, 25, 3) as an aligned partner copies them."""
        self.lead_frames.extend(lead_unit)
        frames = np.stack(self.lead_frames)
        window = self.model.lead_as_partner(frames)[len(frames) % self.cfg.unit_frames :]
        idx = self.model.encode(window[None])  # (1, n, 2)
        return idx[0, -1].to(self.device), window[-self.cfg.unit_frames :]

    def _window(self) -> Window:
        """The sliding window's inputs for the newest unit."""
        n = len(self.lead_tokens)
        lead = to_tokens(torch.stack(list(self.lead_tokens))[None])  # (1, 2n, C)
        aligned = torch.tensor(list(self.aligned), device=self.device)[None]
        music = None
        if all(m is not None for m in self.music):
            frames = torch.from_numpy(np.concatenate(list(self.music)))[None].to(self.device)
            music = self.model.music_units(frames)
        held = list(self.partner_tokens)[-(n - 1) :] if n > 1 else []  # (2, C) per held unit
        units = torch.stack([*held, torch.zeros_like(self.lead_tokens[-1])])  # zeros for the newest
        past = to_tokens(units[None])
        return Window(n, lead, aligned, music, past, history_mask(n, self.device))

    def _generate(self, ctl: Controls, steps: int) -> torch.Tensor:
        w = self._window()
        out = self._refine(w, self._prefill(w, ctl), ctl, steps)
        return newest(out)[0]

    def _prefill(self, w: Window, ctl: Controls) -> torch.Tensor | None:
        """DPGD: fill what is unknown; known = the held past units + the lead's codes if aligned."""
        known = w.past_mask | (newest_mask(w.n, self.device) & w.token_aligned)
        selected = torch.where(w.past_mask[..., None], w.past, w.lead * w.token_aligned[..., None])
        noise = torch.randn(w.lead.shape, generator=self.gen).to(self.device)

        def dpgd(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            return self.model.dpgd(x_t, t, selected, known)

        return sample(
            inpaint(dpgd, selected, known[..., None]), noise, ddim_timesteps(ctl.dpgd_steps), self.abar
        )

    def _refine(self, w: Window, prefill: torch.Tensor | None, ctl: Controls, steps: int) -> torch.Tensor:
        """DMTD: noise the pre-generated codes (pure noise without them), denoise under guidance."""
        timesteps = ddim_timesteps(steps, ctl.strength if prefill is not None else 1.0)
        noise = torch.randn(w.lead.shape, generator=self.gen).to(self.device)
        x = noise
        if prefill is not None:
            t0 = torch.full((1,), timesteps[0], dtype=torch.long, device=self.device)
            x = q_sample(prefill, t0, noise, self.abar)
        phi = w.token_aligned[..., None].float()
        denoise = self._dmtd_denoiser(w.lead, w.aligned, w.music, phi, ctl)
        known, mask = w.past, w.past_mask
        if ctl.pin_aligned:
            mask = mask | w.token_aligned  # past aligned units are held already, as generated
            known = torch.where(w.past_mask[..., None], w.past, w.lead)
        return sample(inpaint(denoise, known, mask[..., None]), x, timesteps, self.abar)

    def _dmtd_denoiser(self, lead, aligned, music, phi, ctl: Controls):
        # Condition tokens do not depend on x_t or t: built once per unit, not once per step.
        dmtd = self.model.dmtd
        if not ctl.guidance:
            keep = torch.zeros(1, dtype=torch.bool, device=self.device)
            cond = dmtd.conditions(lead, aligned, music, keep, keep | (music is None))
            return lambda x_t, t: dmtd.net(x_t, t, cond=cond)
        # The four condition variants (none, lead, music, both) in one batched pass; without
        # music the music-only and joint variants equal the unconditional and lead ones.
        variants = 4 if music is not None else 2
        drop_lead = torch.tensor([True, False, True, False][:variants], device=self.device)
        drop_music = torch.tensor([True, True, False, False][:variants], device=self.device)
        music_b = music.expand(variants, -1, -1, -1) if music is not None else None
        cond = dmtd.conditions(
            lead.expand(variants, -1, -1), aligned.expand(variants, -1), music_b, drop_lead, drop_music
        )

        def forward(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            if self.batch_guidance:
                return dmtd.net(x_t.expand(variants, -1, -1), t.expand(variants), cond=cond)
            return torch.cat([dmtd.net(x_t, t, cond=cond[i : i + 1]) for i in range(variants)])

        def denoise(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            out = forward(x_t, t)
            if variants == 4:
                u, l, m, lm = out.split(1)
            else:
                u, l = out.split(1)
                m, lm = u, l
            return compose(u, l, m, lm, phi, ctl.alpha, ctl.chi)

        return denoise

    def _decode_and_place(self, lead_world: np.ndarray) -> np.ndarray:
        f = self.cfg.unit_frames
        vectors = torch.stack(list(self.partner_vectors))[None]  # (1, n, 2, C)
        poses = self.model.vqvae.decode(vectors)[0, -f:].cpu().numpy()  # (8, 25, 3) model frames
        return self.placer(poses, lead_world)

    def _adapt(self, compute_ms: float, wanted: int, ran: int) -> None:
        """After a unit over the deadline, run fewer steps; earn them back when there is room."""
        if self.deadline_ms is None:
            return
        if compute_ms > self.deadline_ms:
            self.fallback_steps = max(1, ran // 2)
        elif self.fallback_steps is not None and compute_ms < 0.5 * self.deadline_ms:
            self.fallback_steps = None if ran * 2 >= wanted else ran * 2
