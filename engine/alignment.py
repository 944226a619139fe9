"""How well the partner follows lambda: code agreement and position errors per lambda."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from engine.generate import generate
from engine.io import Take
from engine.model import DanyModel
from engine.pose import to_model
from engine.stream import Controls


@dataclass(frozen=True)
class AlignmentRow:
    lam: float
    aligned_share: float  # share of units aligned
    code_match: float  # aligned units whose generated codes equal the lead's (both halves)
    aligned_to_lead_mm: float  # root-relative error to the lead (as copied) on aligned units
    free_to_lead_mm: float  # the same on non-aligned units
    free_to_partner_mm: float  # root-relative error to the real partner on non-aligned units


def _mpjpe_mm(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=-1).mean() * 1000) if len(a) else float("nan")


def alignment_table(
    model: DanyModel,
    takes: Sequence[Take],
    lambdas: Sequence[float],
    controls: Controls | None = None,
    seed: int = 0,
) -> list[AlignmentRow]:
    """Generate a partner for each take at each lambda and measure it against lead and partner."""
    base = controls or Controls()
    rows = []
    for lam in lambdas:
        match, units, n_aligned = 0, 0, 0
        al, fr_lead, fr_partner = [], [], []
        for take in takes:
            ctl = Controls(**{**base.__dict__, "lam": lam})
            partner, aligned, results = generate(model, take.lead, take.music, ctl, seed=seed)
            gen = to_model(partner)
            lead = model.lead_as_partner(take.lead)
            units += len(results)
            for r in results:
                if r.aligned:
                    n_aligned += 1
                    match += r.partner_codes == r.lead_codes
            al.append((gen[aligned], lead[aligned]))
            fr_lead.append((gen[~aligned], lead[~aligned]))
            if take.partner is not None:
                fr_partner.append((gen[~aligned], to_model(take.partner)[~aligned]))

        def cat(pairs):
            if not pairs:
                return np.zeros((0, 24, 3)), np.zeros((0, 24, 3))
            return np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])

        rows.append(
            AlignmentRow(
                lam,
                n_aligned / max(1, units),
                match / n_aligned if n_aligned else float("nan"),
                _mpjpe_mm(*cat(al)),
                _mpjpe_mm(*cat(fr_lead)),
                _mpjpe_mm(*cat(fr_partner)),
            )
        )
    return rows


def format_table(rows: Sequence[AlignmentRow]) -> str:
    """A Markdown table of alignment rows."""
    lines = [
        "| lambda | aligned units | aligned codes = lead codes | aligned: error to lead (mm) "
        "| free: error to lead (mm) | free: error to real partner (mm) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.lam:g} | {r.aligned_share:.0%} | {r.code_match:.0%} | {r.aligned_to_lead_mm:.0f} "
            f"| {r.free_to_lead_mm:.0f} | {r.free_to_partner_mm:.0f} |"
        )
    return "\n".join(lines)
