"""Seam and smoothness metrics: does the partner's motion jerk at code-unit seams?

Joints (T, 24, 3), metres, y up, SMPL-24 order. Accelerations are second
differences (`frame_acceleration`), m/s^2, at frames 1..T-2.
"""

from __future__ import annotations

import numpy as np

from dany.engine.evaluation.metrics.features import frame_acceleration
from dany.engine.motion.skeleton import PELVIS


def acceleration_norms(joints: np.ndarray, fps: float = 60.0) -> np.ndarray:
    """Acceleration magnitude (T-2, 24), m/s^2, of every joint at frames 1..T-2."""
    return np.linalg.norm(frame_acceleration(np.asarray(joints, np.float64), fps), axis=-1)


def phase_acceleration(joints: np.ndarray, unit: int, fps: float = 60.0, *, offset: int = 0) -> np.ndarray:
    """Mean acceleration per phase of a code unit: (unit,), m/s^2.

    Phase of frame t is ``(t - offset) % unit`` (``offset``: the first unit's first
    frame; 0 for an engine run). Entry p is the mean, over frames of phase p that
    have an acceleration (1..T-2), of the mean-over-joints acceleration norm.
    NaN for a phase with no such frame.
    """
    if len(joints) < 3:
        return np.full(unit, np.nan)
    per_frame = acceleration_norms(joints, fps).mean(axis=1)
    phases = (np.arange(1, len(per_frame) + 1) - offset) % unit
    out = np.full(unit, np.nan)
    for p in range(unit):
        sel = per_frame[phases == p]
        if len(sel):
            out[p] = sel.mean()
    return out


def seam_ratios(joints: np.ndarray, unit: int, fps: float = 60.0, *, offset: int = 0) -> tuple[float, float]:
    """(seam ratio, last-frame ratio) of `phase_acceleration`: phase 0 and phase unit-1 over the median phase.

    Seam ratio = a[0] / median(a): 1 when the seams are as smooth as the rest (the
    real CMU follower on any 8-frame grid: 1.10-1.16), >> 1 when the motion jerks
    where units meet. Last-frame ratio = a[unit-1] / median(a): near 0 shows the
    "frozen last frame" symptom (a unit's last frame repeats its motion with no
    acceleration). NaN when the median phase acceleration is 0 or undefined.
    """
    a = phase_acceleration(joints, unit, fps, offset=offset)
    med = float(np.nanmedian(a)) if np.isfinite(a).any() else float("nan")
    if not med > 0:
        return float("nan"), float("nan")
    return float(a[0] / med), float(a[unit - 1] / med)


def acceleration_p99(joints: np.ndarray, fps: float = 60.0, *, q: float = 99.0) -> float:
    """The ``q`` percentile (m/s^2) of acceleration magnitudes over all joints and frames; NaN under 3 frames."""
    if len(joints) < 3:
        return float("nan")
    return float(np.percentile(acceleration_norms(joints, fps), q))


def pelvis_jolt_p95(joints: np.ndarray, fps: float = 60.0, *, q: float = 95.0) -> float:
    """The ``q`` percentile (m/s^2) of the pelvis's horizontal acceleration over frames; NaN under 3 frames.

    Where a dancer stands is carried by the pelvis: a placement that corrects it in jumps shows
    here before anywhere else (the CMU followers: 22-27 m/s^2 at 30 fps, the leads 14-25)."""
    p = np.asarray(joints, np.float64)
    if len(p) < 3:
        return float("nan")
    floor = frame_acceleration(p, fps)[:, PELVIS, [0, 2]]
    return float(np.percentile(np.linalg.norm(floor, axis=-1), q))


def frame_jump_p999(joints: np.ndarray, *, q: float = 99.9) -> float:
    """The ``q`` percentile (m) over steps t -> t+1 of the largest joint displacement of that step.

    Per step: max over joints of |p[t+1] - p[t]|. Catches teleports and pops a
    mean would hide; NaN under 2 frames.
    """
    p = np.asarray(joints, np.float64)
    if len(p) < 2:
        return float("nan")
    jumps = np.linalg.norm(p[1:] - p[:-1], axis=-1).max(axis=1)
    return float(np.percentile(jumps, q))
