"""Hands held: a partner hand that comes near the lead's opposite hand takes it, smoothly, arm intact."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import cmu_take

from dany.engine.evaluation.metrics import hands_held
from dany.engine.motion.handhold import ARMS, HOLDS, HandHold
from dany.engine.motion.placement import Floor, Placement, Placer
from dany.engine.motion.pose import to_model

FPS = 30.0


@pytest.fixture(scope="module")
def couple() -> tuple[np.ndarray, np.ndarray]:
    """take_10's first 8 s: lead and real follower."""
    take = cmu_take("take_10", 240)
    return take.lead.astype(np.float32), take.partner.astype(np.float32)


def _held(lead: np.ndarray, partner: np.ndarray, hold: HandHold) -> np.ndarray:
    return np.stack([hold(p, q) for p, q in zip(partner, lead, strict=True)])


def _bones(frames: np.ndarray) -> np.ndarray:
    return np.stack(
        [
            np.linalg.norm(frames[:, a] - frames[:, b], axis=-1)
            for hand, (shoulder, elbow, wrist) in ARMS.items()
            for a, b in ((shoulder, elbow), (elbow, wrist), (wrist, hand))
        ],
        axis=-1,
    )


def test_hands_held_counts_a_partner_hand_on_the_lead_opposite_one(couple):
    lead, partner = couple
    assert 0.05 < hands_held(lead, partner) < 0.3  # take_10's couple: 0.10
    placed = partner.copy()
    (hand, other), _ = HOLDS
    placed[:, hand] = lead[:, other] + np.array([0.05, 0.0, 0.0], dtype=np.float32)
    assert hands_held(lead, placed) == 1.0
    for hand, other in HOLDS:
        placed[:, hand] = lead[:, other] + np.array([0.2, 0.0, 0.0], dtype=np.float32)
    assert hands_held(lead, placed) == 0.0


def test_a_partner_placed_beside_the_lead_takes_its_hands(couple):
    """The real follower's own frames placed (take_10's first 8 s) hold hands on 8 % of the frames
    without the hold (the real couple 12.5 %: the hands go where the real follower's went, but the
    body stands elsewhere) and on 41 % with it."""
    lead, partner = couple
    frames = to_model(partner, FPS)
    with_hold = Placer(Placement(), FPS)(frames, lead)
    without = Placer(Placement(), FPS)
    without.hands = HandHold(FPS, reach=1e-3, grip=0.0)
    without_hold = without(frames, lead)
    assert hands_held(lead, with_hold) > max(
        3 * hands_held(lead, without_hold), 0.5 * hands_held(lead, partner)
    )
    # only the arms move: the rest of the body is where it was placed
    arms = sorted({j for joints in ARMS.values() for j in joints[1:]} | set(ARMS))
    rest = [j for j in range(24) if j not in arms]
    np.testing.assert_array_equal(with_hold[:, rest], without_hold[:, rest])


def test_a_hold_keeps_the_arm_and_takes_the_hand_without_a_jump(couple):
    lead, partner = couple
    hold = HandHold(FPS)
    held = _held(lead, partner, hold)
    np.testing.assert_allclose(_bones(held), _bones(partner), atol=1e-4)  # bone lengths kept
    moved = np.linalg.norm(held - partner, axis=-1).max(axis=-1)  # (T,) how far the hold moved a joint
    assert moved.max() > 0.05  # it did take hands
    # taking and letting go is eased: a held hand moves no faster than the faster of its own
    # decoded hand and the lead hand it holds (measured p99 0.18-0.20 m a frame, both 0.19-0.21)

    def steps(x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.diff(x, axis=0), axis=-1)

    for hand, other in HOLDS:
        own, theirs = steps(partner[:, hand]), steps(lead[:, other])
        assert np.percentile(steps(held[:, hand]), 99) <= max(
            np.percentile(own, 99), np.percentile(theirs, 99)
        )
        assert steps(held[:, hand]).max() <= max(own.max(), theirs.max()) + 1e-6
    # frames whose hands never came within reach (and whose hold had let go) are untouched
    far = [
        t
        for t in range(len(lead))
        if all(np.linalg.norm(partner[t, a] - lead[t, b]) > hold.reach for a, b in HOLDS) and moved[t] == 0.0
    ]
    assert far and np.array_equal(held[far], partner[far])


def test_a_copied_hold_goes_on_as_the_original(couple):
    lead, partner = couple
    hold = HandHold(FPS)
    first = _held(lead[:120], partner[:120], hold)
    trial = copy.deepcopy(hold)
    tried = _held(lead[120:], partner[120:], trial)
    np.testing.assert_array_equal(_held(lead[120:], partner[120:], hold), tried)
    whole = _held(lead, partner, HandHold(FPS))
    np.testing.assert_array_equal(np.concatenate([first, tried]), whole)


def test_a_glitched_lead_frame_leaves_the_hands_finite(couple):
    lead, partner = couple
    lead = lead.copy()
    lead[50] = np.nan
    lead[51, 22] = 1e6
    held = _held(lead, partner, HandHold(FPS))
    assert np.isfinite(held).all()
    with pytest.raises(ValueError):
        HandHold(FPS, reach=0.2, grip=0.3)


def test_in_a_troupe_only_the_partner_in_front_takes_the_lead_hands(couple):
    lead, partner = couple
    frames = np.repeat(to_model(partner, FPS)[None], 3, axis=0)
    together = Floor(Placement(), FPS, 3, together=True)
    assert [p.hands is not None for p in together.placers] == [False, True, False]  # slots -60, 0, 60 deg
    placed = together(frames, lead)
    free = Floor(Placement(), FPS, 3, together=True)
    free.placers[1].hands = None
    unheld = free(frames, lead)
    np.testing.assert_array_equal(placed[[0, 2]], unheld[[0, 2]])
    assert hands_held(lead, placed[1]) > hands_held(lead, unheld[1])
    # batched solos each dance with the lead alone, hands and all
    assert all(p.hands is not None for p in Floor(Placement(), FPS, 3, together=False).placers)
