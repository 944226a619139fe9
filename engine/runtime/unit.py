"""One finished unit of partner motion: the one record the engine, the live side and the viewer share.

`StreamEngine.step` fills what it computed (the partner, aligned, compute time, steps,
mode, lambda, codes). The live session adds where the unit sits in the lead stream
(model-frame indices, lead times, the lead itself, held frames), the input losses and
the music it was generated with, and hands the same record to the paced sender
(`/partner/joints`, `/engine/status`), the recorder (.npz) and the viewer. A viewer
that only hears `/engine/status` gets one with the status fields alone.

No heavy imports: the OSC side and the command line use it without torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dany.engine.motion.skeleton import NUM_JOINTS


@dataclass(frozen=True, eq=False)
class Member:
    """One partner of a troupe in one unit: what differs between the partners."""

    partner: np.ndarray  # (f, 24, 3) float32 world joints
    aligned: bool
    lam: float
    partner_codes: tuple[int, int] | None = None


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class UnitResult:
    """One unit (unit_frames frames, 8 by default) as computed, sent, recorded and shown."""

    index: int  # unit number: model frames index*f .. index*f + f-1
    aligned: bool
    compute_ms: float
    mode: str = "full"  # full | fewer-steps (after a missed deadline) | skipped | error (held, not computed)
    lam: float = math.nan  # the lambda in force for the unit
    steps: int = 0  # DMTD steps actually run (0: not computed)
    guidance: str = ""  # how DMTD was guided: "one-pass", "variants", "none" ("": not computed or not said)
    dropped_inputs: int = 0  # input messages lost so far (live)
    partner: np.ndarray | None = None  # (f, 24, 3) float32 world joints
    lead: np.ndarray | None = None  # (f, 24, 3) float32, the lead at the model rate (live)
    frames: np.ndarray | None = None  # (f,) int model-frame indices (live)
    times: np.ndarray | None = None  # (f,) float lead times of those frames (live)
    held: np.ndarray | None = None  # (f,) bool: the lead had stopped, its last pose held (live)
    music: np.ndarray | None = None  # (f, MUSIC_DIM) features the unit was generated with
    tempo_bpm: float = math.nan  # the music's tempo as the streaming beat tracker follows it (live)
    forecast: bool = False  # made a unit ahead, from the lead's forecast codes
    forecast_error_mm: float = math.nan  # forecasting: the last forecast lead unit's error
    partner_codes: tuple[int, int] | None = None  # (upper, lower) code indices
    lead_codes: tuple[int, int] | None = None
    troupe: tuple[Member, ...] = ()  # a troupe's partners 1.. (partner 0 is this record's own)
    # live timing, on this machine's monotonic clock (NaN offline): when the lead data that
    # completed the unit arrived, when the unit was ready for the sender, when its first frame
    # was due to go out (a unit ready after that went out late or not at all)
    arrival: float = math.nan
    ready: float = math.nan
    due: float = math.nan

    @property
    def members(self) -> tuple[Member, ...]:
        """Every partner of the unit as a Member, partner 0 (this record's own fields) first; none if not computed."""
        if self.partner is None:
            return ()
        return (Member(self.partner, self.aligned, self.lam, self.partner_codes), *self.troupe)

    @property
    def partners(self) -> list[np.ndarray]:
        """Every partner's frames, partner 0 first (one for a single partner; none if not computed)."""
        return [m.partner for m in self.members]

    def __post_init__(self) -> None:
        arrays = {
            "partner": self.partner,
            "lead": self.lead,
            "frames": self.frames,
            "times": self.times,
            "held": self.held,
            "music": self.music,
        }
        poses = {"partner": self.partner, "lead": self.lead}
        poses.update({f"troupe[{i + 1}]": m.partner for i, m in enumerate(self.troupe)})
        arrays.update(poses)
        lengths = {k: len(v) for k, v in arrays.items() if v is not None}
        bad = len(set(lengths.values())) > 1
        bad |= any(a is not None and np.shape(a)[1:] != (NUM_JOINTS, 3) for a in poses.values())
        if bad:
            shapes = ", ".join(f"{k} {np.shape(v)}" for k, v in arrays.items() if v is not None)
            raise ValueError(f"unit {self.index}: arrays of different lengths or shapes ({shapes})")
