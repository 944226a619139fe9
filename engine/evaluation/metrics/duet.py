"""Duet metrics: the paper's MFID, follower-leader distance features (FID_cd, Div_cd),
beat echo distance, foot sliding, steps and aligned-unit position error.

Sequences are joint positions (T, 24, 3), metres, y up, SMPL-24 order; a test
set is a list of sequences (one per take) and its `aligned` masks (T,) bool,
True on frames the partner should match the lead (the lambda schedule).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from dany.engine.evaluation.metrics.beats import motion_beats
from dany.engine.evaluation.metrics.features import canonical_pose, kinetic_features
from dany.engine.evaluation.metrics.fid import FeatureStats, frechet_distance, mean_pairwise_distance
from dany.engine.motion.footlock import CONTACT_HEIGHT_M, FLOOR_WINDOW_S, FloorLevel
from dany.engine.motion.skeleton import FEET, LEFT_HAND, PELVIS, RIGHT_HAND, heading, root_relative
from dany.engine.motion.spacing import partner_offsets

MfidFeature = Literal["pose", "canonical_pose", "unit_kinetic"]


def _as_list(x: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    """A single array (T, ...) as a one-item list; a list of arrays unchanged."""
    if isinstance(x, np.ndarray) and x.ndim in (1, 3):
        return [x]
    return [np.asarray(s) for s in x]


def _check_same_length(*seqs: np.ndarray) -> None:
    lengths = {len(s) for s in seqs}
    if len(lengths) != 1:
        raise ValueError(f"sequences of one take must have the same length, got {sorted(lengths)}")


# --- MFID -------------------------------------------------------------------


@dataclass(frozen=True)
class MfidResult:
    """MFID and its two halves; a half is NaN when its frame set is empty."""

    mfid: float
    fid_lead: float  # generated vs lead on aligned frames (N_l)
    fid_partner: float  # generated vs real partner on the other frames (N_p)
    n_lead: int  # samples (frames or units) in the aligned half
    n_partner: int


def _mfid_samples(
    joints: np.ndarray, aligned: np.ndarray, feature: MfidFeature, fps: float, unit: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample features (N, D) of one sequence and their aligned flags (N,)."""
    if feature == "pose":
        return root_relative(joints).reshape(len(joints), -1), aligned
    if feature == "canonical_pose":
        return canonical_pose(joints).reshape(len(joints), -1), aligned
    n_units = len(joints) // unit
    if n_units == 0:
        return np.zeros((0, 72)), np.zeros(0, bool)
    feats = np.stack([kinetic_features(joints[u * unit : (u + 1) * unit], fps) for u in range(n_units)])
    # a unit counts as aligned when most of its frames are (all of them under a unit schedule)
    flags = aligned[: n_units * unit].reshape(n_units, unit).mean(axis=1) > 0.5
    return feats, flags


def mfid(
    generated: np.ndarray | Sequence[np.ndarray],
    lead: np.ndarray | Sequence[np.ndarray],
    partner: np.ndarray | Sequence[np.ndarray],
    aligned: np.ndarray | Sequence[np.ndarray],
    *,
    feature: MfidFeature = "pose",
    fps: float = 60.0,
    unit: int,
    normalize: bool = True,
) -> MfidResult:
    """The paper's MFID = 1/2 (FID(gen, lead | N_l) + FID(gen, partner | N_p)), its sums over the
    frame indices of N_l and N_p taken as the two halves weighted by their samples:

        MFID = (|N_l| FID(gen, lead | N_l) + |N_p| FID(gen, partner | N_p)) / (|N_l| + |N_p|)

    (the 1/2 of the paper where the halves are equal, lambda 0.5; "as lambda increases, the
    number of non-similar postures decreases, resulting in a decrease in the MFID").
    N_l are the aligned samples, N_p the others, pooled over all takes. A sample is:
    - ``pose``: one frame's root-relative joints (72-d), the model's own representation;
    - ``canonical_pose``: the same turned to face +z, so facing the lead does not count;
    - ``unit_kinetic``: `kinetic_features` of one code unit of ``unit`` frames, aligned
      when most of its frames are.
    With ``normalize`` each dimension is standardised with the mean/std of all lead
    and partner samples (both halves, whatever the mask), so the scale does not
    depend on lambda or on the method. When one half is empty (lambda 0 or 1),
    MFID is the other half.
    """
    gens, leads, partners, masks = (_as_list(x) for x in (generated, lead, partner, aligned))
    if not len(gens) == len(leads) == len(partners) == len(masks):
        raise ValueError("generated, lead, partner and aligned need one entry per take")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("gen_l", "lead_l", "gen_p", "partner_p", "real")}
    for g, l, p, m in zip(gens, leads, partners, masks, strict=True):
        m = np.asarray(m, dtype=bool)
        _check_same_length(g, l, p, m)
        fg, flags = _mfid_samples(g, m, feature, fps, unit)
        fl, _ = _mfid_samples(l, m, feature, fps, unit)
        fp, _ = _mfid_samples(p, m, feature, fps, unit)
        parts["gen_l"].append(fg[flags])
        parts["lead_l"].append(fl[flags])
        parts["gen_p"].append(fg[~flags])
        parts["partner_p"].append(fp[~flags])
        parts["real"] += [fl, fp]
    pooled = {k: np.concatenate(v) for k, v in parts.items()}
    stats = FeatureStats.fit(pooled["real"]) if normalize else None

    def half(a: np.ndarray, b: np.ndarray) -> float:
        if len(a) < 2:
            return float("nan")
        if stats is not None:
            a, b = stats.apply(a), stats.apply(b)
        return frechet_distance(a, b)

    fid_lead = half(pooled["gen_l"], pooled["lead_l"])
    fid_partner = half(pooled["gen_p"], pooled["partner_p"])
    sized = [(fid_lead, len(pooled["gen_l"])), (fid_partner, len(pooled["gen_p"]))]
    halves = [(v, n) for v, n in sized if not np.isnan(v)]
    if not halves:
        raise ValueError("MFID needs at least 2 samples in the aligned or the non-aligned set")
    return MfidResult(
        mfid=float(sum(v * n for v, n in halves) / sum(n for _, n in halves)),
        fid_lead=fid_lead,
        fid_partner=fid_partner,
        n_lead=len(pooled["gen_l"]),
        n_partner=len(pooled["gen_p"]),
    )


# --- follower-leader distance features ---------------------------------------


def duet_frame_features(lead: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """Per-frame follower-leader features (T, 9), metres and unit-free.

    [0] pelvis-pelvis distance; [1:5] hand-hand distances (partner L/R hand to
    lead L/R hand: LL, LR, RL, RR); [5:7] partner pelvis relative to the lead's,
    in the lead's heading frame: lateral (+ = lead's left) and forward (+ = in
    front of the lead); [7:9] cos and sin of the partner's heading minus the lead's.
    """
    lead = np.asarray(lead, dtype=np.float64)
    partner = np.asarray(partner, dtype=np.float64)
    _check_same_length(lead, partner)
    root = np.linalg.norm(partner[:, PELVIS] - lead[:, PELVIS], axis=-1)
    hands = [
        np.linalg.norm(partner[:, a] - lead[:, b], axis=-1)
        for a in (LEFT_HAND, RIGHT_HAND)
        for b in (LEFT_HAND, RIGHT_HAND)
    ]
    offset = partner_offsets(lead, partner)
    turn = heading(partner) - heading(lead)
    columns = [root, *hands, offset[:, 0], offset[:, 1], np.cos(turn), np.sin(turn)]
    return np.stack(columns, axis=-1)


def duet_unit_features(lead: np.ndarray, partner: np.ndarray, unit: int) -> np.ndarray:
    """`duet_frame_features` averaged over each whole code unit of ``unit`` frames: (T // unit, 9)."""
    frames = duet_frame_features(lead, partner)
    n = len(frames) // unit
    return frames[: n * unit].reshape(n, unit, -1).mean(axis=1)


def _pooled_units(leads: Sequence[np.ndarray], partners: Sequence[np.ndarray], unit: int) -> np.ndarray:
    if len(leads) != len(partners):
        raise ValueError("need one partner per lead")
    return np.concatenate([duet_unit_features(l, p, unit) for l, p in zip(leads, partners, strict=True)])


def fid_cd(
    lead: np.ndarray | Sequence[np.ndarray],
    generated: np.ndarray | Sequence[np.ndarray],
    partner: np.ndarray | Sequence[np.ndarray],
    *,
    unit: int,
) -> float:
    """FID_cd: Fréchet distance of `duet_unit_features` (lead, generated) vs (lead, real partner).

    Units are pooled over takes and standardised with the real pairs' stats.
    """
    leads, gens, partners = _as_list(lead), _as_list(generated), _as_list(partner)
    real = _pooled_units(leads, partners, unit)
    gen = _pooled_units(leads, gens, unit)
    stats = FeatureStats.fit(real)
    return frechet_distance(stats.apply(gen), stats.apply(real))


def div_cd(
    lead: np.ndarray | Sequence[np.ndarray],
    partner: np.ndarray | Sequence[np.ndarray],
    *,
    stats: FeatureStats | None = None,
    unit: int,
) -> float:
    """Div_cd: mean pairwise distance of standardised `duet_unit_features` over all units of all takes.

    Pass the real pairs' ``stats`` (``FeatureStats.fit`` on their unit features)
    to compare a method with the data; default: this set's own stats.
    """
    feats = _pooled_units(_as_list(lead), _as_list(partner), unit)
    stats = stats or FeatureStats.fit(feats)
    return mean_pairwise_distance(stats.apply(feats))


# --- timing and contact --------------------------------------------------------


def beat_echo_distance(
    lead: np.ndarray, partner: np.ndarray, fps: float = 60.0, *, smooth: float | None = None
) -> float:
    """BED: mean over the lead's motion beats of the distance (seconds) to the partner's nearest one.

    Motion beats as in `motion_beats` (Bailando's, smoothing scaled to fps).
    NaN when either dancer has no motion beat.
    """
    lb = motion_beats(lead, fps, smooth=smooth)
    pb = motion_beats(partner, fps, smooth=smooth)
    if len(lb) == 0 or len(pb) == 0:
        return float("nan")
    return float(np.abs(lb[:, None] - pb[None, :]).min(axis=1).mean() / fps)


def foot_sliding_rate(
    joints: np.ndarray,
    fps: float = 60.0,
    *,
    contact_height: float = 0.05,
    slide_speed: float = 0.5,
    floor_percentile: float = 5.0,
    feet: Sequence[int] = FEET,
) -> float:
    """Share of foot contacts during which the foot slides; NaN when no foot touches down.

    For each foot joint (ankles and toes) and each step t -> t+1: the joint is in
    contact when its height above its own floor level stays below
    ``contact_height`` (m) at both frames, and it slides when its horizontal speed
    exceeds ``slide_speed`` (m/s; 0.5 m/s is the common 2.5 cm per frame at 20 fps).
    A joint's floor level is the ``floor_percentile`` of its height over the
    sequence: no floor calibration needed, ankles and toes each get their own
    resting height, and a single low glitch does not move it.
    Rate = sliding contacts / contacts. Real dancers slide and pivot too (the CMU
    salsa takes score 0.3-0.4 for the lead, 0.4-0.55 for the follower), so compare
    with the real partner's rate.
    """
    p = np.asarray(joints, dtype=np.float64)[:, list(feet)]
    height = p[..., 1] - np.percentile(p[..., 1], floor_percentile, axis=0)
    contact = np.maximum(height[1:], height[:-1]) < contact_height
    speed = np.linalg.norm((p[1:] - p[:-1])[..., [0, 2]], axis=-1) * fps
    n_contact = contact.sum()
    if n_contact == 0:
        return float("nan")
    return float((contact & (speed > slide_speed)).sum() / n_contact)


def touch_downs(
    joints: np.ndarray,
    fps: float = 60.0,
    *,
    contact_height: float = CONTACT_HEIGHT_M,
    lift_height: float = 0.07,
    floor_s: float = FLOOR_WINDOW_S,
    feet: Sequence[int] = FEET,
) -> np.ndarray:
    """Frames (sorted) on which a foot comes down after a step: the dancer's steps.

    A foot is its ankle and toe (``feet`` in pairs: left ankle, right ankle, left toe,
    right toe), its height the lower of the two above the floor: the foot lock's
    `FloorLevel`, the lowest foot joint over the last ``floor_s`` seconds (so a drifting
    floor or a dancer on the balls of the feet needs no calibration). The foot touches
    within ``contact_height`` (m) of it, as the foot lock's joints do. It has stepped once it rose above ``lift_height`` since it last
    touched: a step is that touch-down. The gap between the two heights keeps a foot
    resting on the floor, or shuffled along it, from counting. The CMU salsa dancers
    make 1.65-2.9 steps a second (leads) and 1.25-2.4 (followers) at 30 fps.
    """
    heights = np.asarray(joints, dtype=np.float64)[:, list(feet), 1]
    level = FloorLevel(fps, contact_height, floor_s)
    half = len(feet) // 2
    lifted = [False] * half
    out = []
    for t, frame in enumerate(heights.tolist()):
        touch = level.touch_below(frame)
        floor = touch - contact_height
        for side in range(half):
            foot = min(frame[side], frame[side + half])
            if foot > floor + lift_height:
                lifted[side] = True
            elif foot < touch and lifted[side]:
                out.append(t)
                lifted[side] = False
    return np.asarray(out, dtype=np.int64)


def touch_down_rate(joints: np.ndarray, fps: float = 60.0, **kwargs) -> float:
    """Steps a second (`touch_downs` over the sequence's duration); NaN for an empty sequence."""
    n = len(joints)
    return float(len(touch_downs(joints, fps, **kwargs)) * fps / n) if n else float("nan")


def aligned_position_error(
    generated: np.ndarray | Sequence[np.ndarray],
    lead: np.ndarray | Sequence[np.ndarray],
    aligned: np.ndarray | Sequence[np.ndarray],
) -> float:
    """Mean per-joint position error (mm) of root-relative generated vs lead joints over aligned frames.

    Pooled over all aligned frames of all takes; NaN when there are none.
    """
    errors = []
    for g, l, m in zip(_as_list(generated), _as_list(lead), _as_list(aligned), strict=True):
        m = np.asarray(m, dtype=bool)
        _check_same_length(g, l, m)
        diff = root_relative(np.asarray(g, np.float64)[m]) - root_relative(np.asarray(l, np.float64)[m])
        errors.append(np.linalg.norm(diff, axis=-1).reshape(-1))
    pooled = np.concatenate(errors) if errors else np.zeros(0)
    return float(pooled.mean() * 1000.0) if len(pooled) else float("nan")
