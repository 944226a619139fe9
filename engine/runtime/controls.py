"""The knobs a user turns: each one's default, range and help, written once.

`Controls` (what the stream engine runs with), the command-line options, the live
`/ctl/*` clamps and every validation derive from `KNOBS`. This module imports
nothing heavy, so `dany --help` can build its options from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Knob:
    """One numeric control: its Controls field, command-line/OSC name, range and help."""

    field: str  # the Controls attribute
    name: str  # the option (--NAME) and, for live knobs, the OSC address /ctl/NAME
    kind: type  # float or int
    default: float
    low: float
    high: float
    help: str
    low_open: bool = False  # the range excludes `low`
    live: bool = False  # can change while dancing (/ctl/NAME)

    @property
    def range_text(self) -> str:
        left = "(" if self.low_open else "["
        return f"{left}{self.low:g}, {self.high:g}]" if self.kind is float else f"{self.low:g}..{self.high:g}"

    def check(self, value: float) -> None:
        """Raise ValueError (one line, naming the knob) unless `value` is in range."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{self.name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"{self.name} must be a finite number, got {value}")
        if self.kind is int and value != int(value):
            raise ValueError(f"{self.name} must be a whole number, got {value}")
        below = value <= self.low if self.low_open else value < self.low
        if below or value > self.high:
            raise ValueError(f"{self.name} must lie in {self.range_text}, got {value:g}")

    def clamp(self, value: float) -> float:
        """The nearest allowed value (for live controls: clamp and report, never refuse)."""
        clamped = min(max(value, self.low), self.high)
        return int(round(clamped)) if self.kind is int else float(clamped)


KNOBS: tuple[Knob, ...] = (
    Knob("lam", "lambda", float, 0.5, 0.0, 1.0, "share of units danced in unison with the lead", live=True),
    Knob(
        "alpha",
        "alpha",
        float,
        9.0,
        0.0,
        20.0,
        "guidance strength: how strongly lead and music steer",
        live=True,
    ),
    Knob(
        "chi",
        "chi",
        float,
        0.9,
        0.0,
        1.0,
        "weight of the joint (lead and music) condition vs the separate ones",
        live=True,
    ),
    Knob("steps", "steps", int, 4, 1, 50, "DMTD DDIM steps per unit: more is finer and slower", live=True),
    Knob("dpgd_steps", "dpgd-steps", int, 2, 1, 50, "DPGD DDIM steps per unit (the paper uses 10 offline)"),
    Knob(
        "candidates",
        "candidates",
        int,
        4,
        1,
        8,
        "drafts of each unit made with music, the one stepping on its beats kept (1: off)",
    ),
    Knob(
        "strength",
        "strength",
        float,
        0.8,
        0.0,
        1.0,
        "how far DMTD re-noises the pre-filled codes",
        low_open=True,
    ),
)
MAX_PARTNERS = 8  # a troupe's size: the slots around the lead stay wider than a torso apart
KNOB = {k.field: k for k in KNOBS}  # by Controls field
LIVE_KNOBS = {k.name: k for k in KNOBS if k.live}  # by OSC name: /ctl/<name>


@dataclass(frozen=True)
class Controls:
    """What the user can change while dancing; a change applies from the next unit."""

    lam: float = KNOB["lam"].default
    alpha: float = KNOB["alpha"].default
    chi: float = KNOB["chi"].default
    steps: int = KNOB["steps"].default
    dpgd_steps: int = KNOB["dpgd_steps"].default
    candidates: int = KNOB["candidates"].default
    strength: float = KNOB["strength"].default
    guidance: bool = True  # False: one joint-condition pass per step instead of four
    # guidance composed in one pass by the model's distilled DMTD where it has one for this alpha and
    # chi (docs/design.md, "Guidance in one pass"); False: DMTD's condition variants, composed
    distilled: bool = True
    pin_aligned: bool = True  # aligned units keep the lead's codes exactly (False: as the paper, guided only)

    def __post_init__(self) -> None:
        for knob in KNOBS:
            knob.check(getattr(self, knob.field))
        for f in ("steps", "dpgd_steps", "candidates"):
            object.__setattr__(self, f, int(getattr(self, f)))


PAPER_CONTROLS = Controls(
    steps=50, dpgd_steps=10, strength=1.0, pin_aligned=False, candidates=1
)  # aligned units guided, not pinned; one draft per unit
