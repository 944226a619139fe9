"""Where the partner stands: its own steps integrated, feet planted, never inside the lead; seams joined."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dany.engine.evaluation.metrics import foot_sliding_rate
from dany.engine.evaluation.metrics.couple import torso_distance
from dany.engine.motion.blend import SeamBlender
from dany.engine.motion.files import read_npz
from dany.engine.motion.placement import Placement, Placer, Pull
from dany.engine.motion.pose import root_xz, to_model
from dany.engine.motion.skeleton import torso_xz

TAKE = Path(__file__).resolve().parents[1] / "data" / "cmu_salsa" / "take_10.npz"
FPS = 30.0


@pytest.fixture(scope="module")
def couple() -> tuple[np.ndarray, np.ndarray]:
    take = read_npz(TAKE)
    return take.lead[:240].astype(np.float32), take.partner[:240].astype(np.float32)


def test_fit_learns_the_pairs_spacing(couple):
    lead, partner = couple
    from dany.engine.motion.take import Take

    p = Placement.fit([Take("t", lead, FPS, partner)])
    gaps = np.linalg.norm(torso_xz(partner) - torso_xz(lead), axis=-1)
    assert p.min_gap == pytest.approx(gaps.min(), abs=1e-6)
    assert p.distance == pytest.approx(np.median(np.linalg.norm(root_xz(partner) - root_xz(lead), axis=-1)))
    assert abs(abs(p.relative_heading) - np.pi) < 0.6  # face to face, roughly


def test_unit_by_unit_placement_equals_the_whole_take(couple):
    lead, partner = couple
    frames = to_model(partner, FPS)
    whole = Placer(Placement(), FPS)(frames, lead)
    placer = Placer(Placement(), FPS)
    units = np.concatenate([placer(frames[k : k + 8], lead[k : k + 8]) for k in range(0, len(lead), 8)])
    np.testing.assert_array_equal(units, whole)


def test_a_copied_placer_goes_on_without_touching_the_original(couple):
    """Drafts and forecast units are placed on copies: a copy places what the original would,
    and the original is left as it was."""
    import copy

    lead, partner = couple
    frames = to_model(partner, FPS)
    placer = Placer(Placement(), FPS)
    placer(frames[:120], lead[:120])
    root, floor, anchor = placer.planter.root, list(placer.lock.floor.lows), list(placer.lock.anchor)
    trial = copy.deepcopy(placer)
    tried = trial(frames[120:], lead[120:])
    assert trial.planter.root != root and list(trial.lock.floor.lows) != floor
    assert (placer.planter.root, list(placer.lock.floor.lows), placer.lock.anchor) == (root, floor, anchor)
    np.testing.assert_array_equal(placer(frames[120:], lead[120:]), tried)
    np.testing.assert_array_equal(np.array(placer.recent), np.array(trial.recent))


def test_the_partner_never_stands_inside_the_lead(couple):
    lead, partner = couple
    # a placement that wants the partner exactly where the lead is
    inside = Placement(lateral=0.0, forward=0.0, distance=0.0, min_gap=0.3)
    world = Placer(inside, FPS)(to_model(partner, FPS), lead)
    assert torso_distance(lead, world).min() >= 0.3 - 1e-4


def test_planted_feet_slide_no_more_than_the_real_partners(couple):
    lead, partner = couple
    world = Placer(Placement(), FPS)(to_model(partner, FPS), lead)
    real = foot_sliding_rate(partner, FPS)
    assert foot_sliding_rate(world, FPS) <= 1.3 * real


def test_the_placed_pelvis_does_not_jolt(couple):
    """The real follower's own frames placed: planting, the pull and the decoded steps take turns
    moving the root; without smoothing its pelvis jolt is 2.9x the real one (66.7 against 23.3),
    smoothed 2.2x (52.4)."""
    from dany.engine.evaluation.metrics import pelvis_jolt_p95
    from dany.engine.motion.placement import FootPlanter

    lead, partner = couple
    frames = to_model(partner, FPS)
    real = pelvis_jolt_p95(partner, FPS)
    smoothed = pelvis_jolt_p95(Placer(Placement(), FPS)(frames, lead), FPS)
    raw = Placer(Placement(), FPS)
    raw.planter = FootPlanter(FPS, smoothing_s=0.0)
    jolted = pelvis_jolt_p95(raw(frames, lead), FPS)
    assert jolted > 2.5 * real and smoothed < 0.85 * jolted


def test_a_pull_eased_between_planted_and_swing_does_not_jolt_the_pelvis(couple):
    """The pull's gain steps 16-fold (4 s planted, 0.25 s in the air) on the frame a foot lands or
    the last one lifts; eased over 0.1 s, the real follower's own frames placed jolt about half as
    much (measured 31.7 against 62.3 m/s^2, its own 23.3) and their feet slide no more."""
    from dany.engine.evaluation.metrics import pelvis_jolt_p95

    lead, partner = couple
    frames = to_model(partner, FPS)

    def placed(blend_s: float) -> np.ndarray:
        return Placer(Placement(), FPS, pull=Pull(4.0, 0.25, 0.25, blend_s=blend_s))(frames, lead)

    switched, eased = placed(0.0), placed(0.1)
    assert pelvis_jolt_p95(eased, FPS) < 0.7 * pelvis_jolt_p95(switched, FPS)
    assert pelvis_jolt_p95(eased, FPS) < 1.6 * pelvis_jolt_p95(partner, FPS)
    assert foot_sliding_rate(eased, FPS) <= foot_sliding_rate(switched, FPS) + 0.01
    # frame by frame, unit by unit and on a copy alike: the easing's state goes with the placer
    placer = Placer(Placement(), FPS, pull=Pull(4.0, 0.25, 0.25, blend_s=0.1))
    units = np.concatenate([placer(frames[k : k + 8], lead[k : k + 8]) for k in range(0, 120, 8)])
    np.testing.assert_array_equal(units, eased[:120])
    import copy

    np.testing.assert_array_equal(copy.deepcopy(placer)(frames[120:], lead[120:]), eased[120:])


def test_the_partner_travels_with_its_own_steps(couple):
    lead, partner = couple
    world = Placer(Placement(), FPS)(to_model(partner, FPS), lead)

    def path(j):
        return np.linalg.norm(np.diff(root_xz(j), axis=0), axis=-1).sum()

    assert 0.7 * path(partner) < path(world) < 1.3 * path(partner)
    # with the partner's steps frozen out, it only follows the pull: a much shorter path
    still = to_model(np.repeat(partner[:1], len(partner), axis=0), FPS)
    assert path(Placer(Placement(), FPS)(still, lead)) < 0.5 * path(partner)


def test_seams_are_continuous_in_position_and_velocity():
    t = np.arange(32, dtype=np.float32) / FPS
    curve = np.zeros((32, 24, 3), np.float32)
    curve[..., 0] = np.sin(2 * t)[:, None]
    jumped = curve.copy()
    jumped[8:16] += 0.05  # the second unit is 5 cm off
    jumped[16:24] -= 0.03
    blender = SeamBlender()
    out = np.concatenate([blender(jumped[k : k + 8]) for k in range(0, 32, 8)])
    step = np.abs(np.diff(out[:, 0, 0]))
    assert step.max() < 0.1  # the raw jump is 5 cm + motion; joined steps are the motion's size
    acc = np.abs(np.diff(out[:, 0, 0], 2))
    assert acc[[6, 14, 22]].min() > 0  # no frozen last frame before a seam
    assert acc.max() < 0.02


def test_a_partial_join_fades_out_that_share_of_the_seam_jump():
    unit = np.zeros((8, 24, 3), np.float32)
    first, second = unit.copy(), unit + 0.1  # the second unit starts 10 cm off, standing still
    for weight, seam_step in ((0.0, 0.1), (0.35, 0.065), (1.0, 0.0)):
        blender = SeamBlender(weight=weight)
        blender(first)
        joined = blender(second)
        assert float(joined[0, 0, 0] - first[-1, 0, 0]) == pytest.approx(seam_step, abs=1e-6)
        assert np.allclose(joined[-1], second[-1], atol=0.01)  # the fade is over by the unit's end
