"""Couple metrics: where the partner stands and faces relative to the lead.

Joints (T, 24, 3), metres, y up, SMPL-24 order; lead and partner of one take
have the same length. Distances are horizontal (the x-z floor plane).
"""

from __future__ import annotations

import numpy as np

from dany.engine.motion.handhold import HOLDS
from dany.engine.motion.skeleton import FEET, HEAD, PELVIS, heading, torso_xz

OVERLAP_DISTANCE = 0.15  # m: torsos closer than this interpenetrate
HELD_DISTANCE = 0.15  # m: a partner hand this close to the lead's opposite one holds it


def _pair(lead: np.ndarray, partner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lead, partner = np.asarray(lead, np.float64), np.asarray(partner, np.float64)
    if len(lead) != len(partner):
        raise ValueError(f"lead and partner need the same length, got {len(lead)} and {len(partner)}")
    return lead, partner


def torso_distance(lead: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """Per frame (T,), m: horizontal distance between the torso centroids (mean of pelvis..spine3)."""
    lead, partner = _pair(lead, partner)
    return np.linalg.norm(torso_xz(partner) - torso_xz(lead), axis=-1)


def hands_held(lead: np.ndarray, partner: np.ndarray, *, distance: float = HELD_DISTANCE) -> float:
    """Share of frames on which a partner hand is within ``distance`` (m, 3-D) of the lead's opposite
    hand (the partner's right to the lead's left, or left to right: a couple facing each other
    holding hands); NaN for no frames. The CMU pairs: 0.04-0.28 per take."""
    lead, partner = _pair(lead, partner)
    if not len(lead):
        return float("nan")
    near = [np.linalg.norm(partner[:, a] - lead[:, b], axis=-1) < distance for a, b in HOLDS]
    return float(np.logical_or.reduce(near).mean())


def torso_overlap(
    lead: np.ndarray, partner: np.ndarray, *, distance: float = OVERLAP_DISTANCE
) -> tuple[float, float]:
    """(overlap share, minimum gap m): share of frames with `torso_distance` < ``distance``, and its minimum.

    Real couples in closed hold stay about 0.25 m or more apart; torsos closer
    than 0.15 m pass through each other. NaN for an empty take.
    """
    d = torso_distance(lead, partner)
    if not len(d):
        return float("nan"), float("nan")
    return float((d < distance).mean()), float(d.min())


def stature(joints: np.ndarray) -> float:
    """A dancer's height (m): median head-joint height minus the lowest foot-joint height of the take.

    The head joint sits about 0.1-0.15 m under the top of the head, so this is a
    little under the standing height; the ratio to it is what matters.
    """
    p = np.asarray(joints, np.float64)
    return float(np.median(p[:, HEAD, 1]) - p[:, list(FEET), 1].min())


def couple_distance(lead: np.ndarray, partner: np.ndarray) -> float:
    """Median horizontal pelvis-pelvis distance over frames, in the lead's statures (`stature`).

    The lead's stature, not the partner's, so every method is measured with the
    same ruler on a take. NaN for an empty take.
    """
    lead, partner = _pair(lead, partner)
    if not len(lead):
        return float("nan")
    d = np.linalg.norm((partner[:, PELVIS] - lead[:, PELVIS])[:, [0, 2]], axis=-1)
    return float(np.median(d) / stature(lead))


def facing_error(lead: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """Per frame (T,), degrees in [0, 180]: angle between the partner's facing and its direction to the lead.

    Facing is `skeleton.heading` (from the hip and shoulder lines; 0 = +z), the
    direction to the lead is the horizontal pelvis -> lead pelvis vector. 0: the
    partner faces the lead; 180: it turns its back. NaN on frames where the
    pelvises coincide horizontally.
    """
    lead, partner = _pair(lead, partner)
    to_lead = (lead[:, PELVIS] - partner[:, PELVIS])[:, [0, 2]]
    bearing = np.arctan2(to_lead[:, 0], to_lead[:, 1])
    diff = np.angle(np.exp(1j * (bearing - heading(partner))))
    out = np.degrees(np.abs(diff))
    out[np.linalg.norm(to_lead, axis=-1) < 1e-9] = np.nan
    return out


def _median(err: np.ndarray) -> float:
    """Median of the frames that define an angle (degrees); NaN when none does."""
    err = err[~np.isnan(err)]
    return float(np.median(err)) if len(err) else float("nan")


def facing(lead: np.ndarray, partner: np.ndarray) -> float:
    """Median over frames of `facing_error` (degrees); NaN when no frame defines it."""
    return _median(facing_error(lead, partner))


def bearing_error(lead: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """Per frame (T,), degrees in [0, 180]: where the partner stands, as the angle between the lead's
    facing and the lead's direction to the partner, which is how squarely the lead faces it
    (`facing_error` with the roles swapped). 0: right in front of the lead (where a couple dancing
    face to face stands); 90: at its side; 180: behind it. NaN where the pelvises coincide."""
    return facing_error(partner, lead)


def bearing(lead: np.ndarray, partner: np.ndarray) -> float:
    """Median over frames of `bearing_error` (degrees); NaN when no frame defines it."""
    return _median(bearing_error(lead, partner))
