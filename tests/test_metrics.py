"""Metrics on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg

from dany.engine.evaluation.metrics import (
    FeatureStats,
    acceleration_p99,
    aligned_position_error,
    bearing,
    beat_align_score,
    beat_echo_distance,
    couple_distance,
    div_cd,
    duet_frame_features,
    facing,
    fid_cd,
    foot_sliding_rate,
    frame_acceleration,
    frame_jump_p999,
    frechet_distance,
    gen_div,
    geometric_features,
    kinetic_features,
    mean_pairwise_distance,
    mfid,
    motion_beats,
    phase_acceleration,
    seam_ratios,
    stature,
    torso_distance,
    torso_overlap,
    touch_down_rate,
    touch_downs,
)
from dany.engine.motion.skeleton import rotate_y

# A standing T-pose facing +z, metres, SMPL-24 order.
REST = np.array(
    [
        [0, 0.9, 0], [0.06, 0.82, 0], [-0.06, 0.82, 0], [0, 1.0, 0], [0.1, 0.45, 0], [-0.1, 0.45, 0],
        [0, 1.12, 0], [0.1, 0.08, 0], [-0.1, 0.08, 0], [0, 1.18, 0], [0.1, 0.02, 0.12],
        [-0.1, 0.02, 0.12], [0, 1.4, 0], [0.07, 1.35, 0], [-0.07, 1.35, 0], [0, 1.55, 0.02],
        [0.18, 1.35, 0], [-0.18, 1.35, 0], [0.44, 1.35, 0], [-0.44, 1.35, 0], [0.7, 1.35, 0],
        [-0.7, 1.35, 0], [0.78, 1.35, 0], [-0.78, 1.35, 0],
    ]
)  # fmt: skip

UNIT = 8  # frames per code unit in these fixtures (the model's cfg.unit_frames)


def dance(frames: int, seed: int, amplitude: float = 0.1) -> np.ndarray:
    """A smooth random motion: every joint wobbles by a few sines around the rest pose."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 60.0
    freq = rng.uniform(0.3, 2.0, size=(1, 24, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(1, 24, 3))
    return REST[None] + amplitude * np.sin(2 * np.pi * freq * t + phase)


def bailando_kinetic(p: np.ndarray, fps: float, bugged: bool, w: int = 2) -> np.ndarray:
    """AIST++/Bailando's loops, written out, as the reference for the vectorised version."""
    p = p - p[:1, :1]
    dt, n = 1.0 / fps, len(p)
    out = []
    for j in range(p.shape[1]):
        h = v = e = 0.0
        for i in range(1, n):
            vel, cnt = np.zeros(3), 0
            for k in range(-w, w + 1):
                if i + k - 1 < 0 or i + k >= n:
                    continue
                vel += p[i + k, j] - p[i + k - 1, j]
                cnt += 1
            vel /= cnt * dt
            h += vel[0] ** 2 + vel[2] ** 2
            v += vel[1] ** 2
            acc, cnt = np.zeros(3), 0
            for k in range(-w, w + 1):
                if i + k - 1 < 0 or i + k + 1 >= n:
                    continue
                v2 = (p[i + k + 1, j] - p[i + k, j]) / dt
                v1 = p[i + k, j] - p[i + k - 1, j] / dt if bugged else (p[i + k, j] - p[i + k - 1, j]) / dt
                acc += (v2 - v1) / dt
                cnt += 1
            e += np.linalg.norm(acc / cnt)
        out += [h / (n - 1), v / (n - 1), e / (n - 1)]
    return np.array(out)


# --- Fréchet distance and diversity ---------------------------------------------


def test_identical_sets_give_fid_zero():
    x = np.random.default_rng(0).normal(size=(200, 12))
    scale = np.trace(np.cov(x, rowvar=False)) * 2
    assert abs(frechet_distance(x, x)) <= 1e-6 * scale


def test_shifted_sets_give_the_squared_shift():
    x = np.random.default_rng(1).normal(size=(300, 5))
    shift = np.array([1.0, -2.0, 0.5, 0.0, 0.0])
    assert frechet_distance(x, x + shift) == pytest.approx(shift @ shift, rel=1e-6)


def test_fid_matches_bailando_sqrtm_formula():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(100, 6)), rng.normal(1.0, 2.0, size=(80, 6))
    sa, sb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    d = a.mean(0) - b.mean(0)
    expected = d @ d + np.trace(sa) + np.trace(sb) - 2 * np.trace(linalg.sqrtm(sa @ sb).real)
    assert frechet_distance(a, b) == pytest.approx(expected, rel=1e-8)


def test_div_of_identical_sequences_is_zero_and_of_a_triangle_is_known():
    assert mean_pairwise_distance(np.ones((5, 3))) == 0.0
    triangle = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert mean_pairwise_distance(triangle, chunk=2) == pytest.approx((2 + np.sqrt(2)) / 3)
    motion = dance(60, seed=3)
    assert gen_div([[motion, motion, motion]]) == 0.0


def test_normalisation_uses_real_stats_by_default():
    real, gen = np.array([[0.0], [2.0]]), np.array([[10.0], [30.0]])
    assert FeatureStats.fit(real).mean[0] == 1.0
    assert FeatureStats.fit(real, gen, source="union").mean[0] == 10.5


# --- features ---------------------------------------------------------------------


def test_precedence_flag_changes_acceleration_as_described():
    # one coordinate p = 0, 1, 3, 6 at 2 fps (dt = 0.5)
    p = np.zeros((4, 24, 3))
    p[:, :, 0] = np.array([0.0, 1.0, 3.0, 6.0])[:, None]
    right = frame_acceleration(p, fps=2.0)[:, 0, 0]
    wrong = frame_acceleration(p, fps=2.0, bugged_accel=True)[:, 0, 0]
    # (v2 - v1) / dt with v1 = (p[k] - p[k-1]) / dt:  ((3-1)/.5 - (1-0)/.5)/.5, ((6-3)/.5 - (3-1)/.5)/.5
    np.testing.assert_allclose(right, [4.0, 4.0])
    # v1 = p[k] - p[k-1] / dt instead:  ((3-1)/.5 - (1 - 0/.5))/.5, ((6-3)/.5 - (3 - 1/.5))/.5
    np.testing.assert_allclose(wrong, [6.0, 10.0])


@pytest.mark.parametrize("bugged", [False, True])
def test_kinetic_features_match_bailando_loops(bugged):
    motion = dance(40, seed=4) + np.array([0.3, 0.0, -0.2])
    ours = kinetic_features(motion, fps=60.0, bugged_accel=bugged)
    np.testing.assert_allclose(ours, bailando_kinetic(motion, 60.0, bugged), rtol=1e-5)


def test_precedence_flag_only_changes_energy_expenditure():
    motion = dance(40, seed=5)
    right, wrong = kinetic_features(motion), kinetic_features(motion, bugged_accel=True)
    np.testing.assert_array_equal(right.reshape(24, 3)[:, :2], wrong.reshape(24, 3)[:, :2])
    assert np.all(right.reshape(24, 3)[:, 2] != wrong.reshape(24, 3)[:, 2])


def test_kinetic_features_of_uniform_motion():
    velocity = np.array([0.3, 0.4, 1.2])  # m/s: horizontal (0.3, 1.2), vertical 0.4
    t = np.arange(30)[:, None, None] / 30.0
    motion = REST[None] + velocity * t
    feats = kinetic_features(motion, fps=30.0).reshape(24, 3)
    np.testing.assert_allclose(feats[:, 0], 0.3**2 + 1.2**2, rtol=1e-5)
    np.testing.assert_allclose(feats[:, 1], 0.4**2, rtol=1e-5)
    np.testing.assert_allclose(feats[:, 2], 0.0, atol=1e-3)


def test_geometric_features_of_a_still_t_pose():
    feats = geometric_features(np.repeat(REST[None], 10, axis=0))
    assert feats.shape == (32,) and np.all((feats == 0) | (feats == 1))
    assert feats[[12, 13, 21, 22, 31]].sum() == 0  # nothing moves fast
    assert feats[6] == 0 and feats[7] == 0  # straight elbows are outside (0, 110) degrees
    assert feats[28] == 0  # upright torso is not within 70..110 degrees of vertical
    fast = geometric_features(REST[None] + np.arange(10)[:, None, None] * np.array([0.05, 0, 0]))
    assert fast[31] == 1  # root at 3 m/s > 2.3 humerus lengths per second


# --- beats --------------------------------------------------------------------------


def bouncing(frames: int, period: int, shift: int = 0) -> np.ndarray:
    """The whole body swings back and forth; it stops every period / 2 frames (plus shift)."""
    # stops fall half-way between frames, so one speed sample is the strict minimum
    t = np.arange(frames) - shift - 0.5
    x = 0.2 * (1 - np.cos(2 * np.pi * t / period))
    return REST[None] + x[:, None, None] * np.array([1.0, 0.0, 0.0])


def test_beat_align_score_on_and_off_the_beat():
    music = np.arange(30, 600, 30)
    on = beat_align_score(bouncing(600, 60), music)
    off = beat_align_score(bouncing(600, 60, shift=6), music)
    assert on > 0.9
    assert off < 0.5 * on
    # 3-frame sigma at 60 fps is 50 ms: at 30 fps the same motion scores the same
    assert beat_align_score(bouncing(300, 30), music // 2, fps=30.0) > 0.85


def test_motion_beats_sit_at_the_stops():
    beats = motion_beats(bouncing(300, 60))
    np.testing.assert_allclose(beats, np.arange(30, 300, 30), atol=1)


def test_beat_echo_distance():
    lead = bouncing(600, 60)
    assert beat_echo_distance(lead, lead) == 0.0
    assert beat_echo_distance(lead, bouncing(600, 60, shift=6)) == pytest.approx(0.1, abs=1 / 60)


# --- duet metrics -------------------------------------------------------------------


def test_mfid_uses_aligned_frames_for_lead_and_the_rest_for_partner():
    lead, partner = dance(480, seed=6, amplitude=0.15), dance(480, seed=7, amplitude=0.05)
    aligned = (np.arange(480) // 8) % 2 == 0  # every other unit
    right = np.where(aligned[:, None, None], lead, partner)
    swapped = np.where(aligned[:, None, None], partner, lead)
    good = mfid(right, lead, partner, aligned, unit=UNIT)
    assert good.mfid == pytest.approx(0.0, abs=1e-6)
    assert good.n_lead == good.n_partner == 240
    bad = mfid(swapped, lead, partner, aligned, unit=UNIT)
    assert bad.mfid > 1.0 and bad.fid_lead > 1.0 and bad.fid_partner > 1.0
    units = mfid(right, lead, partner, aligned, feature="unit_kinetic", unit=UNIT)
    assert units.mfid == pytest.approx(0.0, abs=1e-6) and units.n_lead == 30
    assert mfid(swapped, lead, partner, aligned, feature="unit_kinetic", unit=UNIT).mfid > 1.0


def test_mfid_weighs_its_halves_by_their_frames():
    lead, partner = dance(480, seed=6, amplitude=0.15), dance(480, seed=7, amplitude=0.05)
    aligned = (np.arange(480) // 8) % 4 != 0  # three units in four copy the lead
    generated = np.where(aligned[:, None, None], lead, dance(480, seed=11, amplitude=0.1))
    result = mfid(generated, lead, partner, aligned, unit=UNIT)
    assert result.fid_lead == pytest.approx(0.0, abs=1e-6) and result.fid_partner > 1.0
    assert (result.n_lead, result.n_partner) == (360, 120)
    assert result.mfid == pytest.approx(0.25 * result.fid_partner, rel=1e-6)


def test_mfid_with_one_empty_half_is_the_other_half():
    lead, partner = dance(160, seed=8), dance(160, seed=9)
    result = mfid([lead], [lead], [partner], [np.ones(160, bool)], unit=UNIT)
    assert np.isnan(result.fid_partner) and result.mfid == result.fid_lead


def test_duet_features_of_a_partner_facing_the_lead():
    lead = np.repeat(REST[None], 16, axis=0)
    partner = rotate_y(lead, np.pi) + np.array([0.0, 0.0, 1.0])  # 1 m in front, facing back
    f = duet_frame_features(lead, partner)[0]
    assert f[0] == pytest.approx(1.0)
    assert f[5] == pytest.approx(0.0, abs=1e-9) and f[6] == pytest.approx(1.0)
    assert f[7] == pytest.approx(-1.0)
    assert fid_cd(lead, lead + 0.0, lead, unit=UNIT) == pytest.approx(0.0, abs=1e-6)


def test_fid_cd_and_div_cd_see_the_partner_placement():
    lead = dance(320, seed=10)
    near = dance(320, seed=11) + np.array([0.0, 0.0, 0.8])
    far = dance(320, seed=11) + np.array([0.0, 0.0, 2.0])
    assert fid_cd(lead, near, near, unit=UNIT) == pytest.approx(0.0, abs=1e-6)
    assert fid_cd(lead, far, near, unit=UNIT) > 10.0
    assert div_cd(lead, near, unit=UNIT) > 0.0


def test_foot_sliding_static_and_skating():
    still = np.repeat(REST[None], 60, axis=0)
    assert foot_sliding_rate(still) == 0.0
    skate = REST[None] + (np.arange(60) / 60.0)[:, None, None] * np.array([0.0, 0.0, 1.0])  # 1 m/s
    assert foot_sliding_rate(skate) == 1.0


def walking(frames: int, fps: float, lift: float, steps_per_s: float) -> np.ndarray:
    """The rest pose whose feet take turns lifting by `lift` metres, `steps_per_s` steps a second in all."""
    out = np.repeat(REST[None], frames, axis=0).copy()
    t = np.arange(frames) / fps
    for side, (ankle, toe) in enumerate(((7, 10), (8, 11))):
        phase = 2 * np.pi * (steps_per_s / 2 * t - side / 2)
        up = lift * np.clip(np.sin(phase), 0.0, None)  # each foot up half its cycle, down the other half
        out[:, [ankle, toe], 1] += up[:, None]
    return out


def test_a_step_is_a_foot_coming_down_after_it_rose():
    fps = 30.0
    steps = walking(300, fps, lift=0.12, steps_per_s=2.0)  # 10 s, a step every half second
    assert touch_down_rate(steps, fps) == pytest.approx(2.0, abs=0.15)
    assert np.all(np.diff(touch_downs(steps, fps)) >= 10)  # one step per touch-down, not a flicker
    shuffle = walking(300, fps, lift=0.05, steps_per_s=2.0)  # the feet never leave the floor's band
    assert touch_down_rate(shuffle, fps) == 0.0
    assert touch_down_rate(np.repeat(REST[None], 90, axis=0), fps) == 0.0
    assert np.isnan(touch_down_rate(np.zeros((0, 24, 3)), fps))
    # the floor may drift (a capture's floor rising 5 cm over the take): steps still count
    ramp = steps + (np.arange(300) / 300.0)[:, None, None] * np.array([0.0, 0.05, 0.0])
    assert touch_down_rate(ramp, fps) == pytest.approx(2.0, abs=0.15)


def test_the_cmu_dancers_step_about_twice_a_second():
    from conftest import cmu_take

    take = cmu_take("take_03", 458)
    assert 1.5 < touch_down_rate(take.lead, 30.0) < 3.0
    assert 1.5 < touch_down_rate(take.partner, 30.0) < 3.0


def test_aligned_position_error_in_mm():
    lead = dance(32, seed=12)
    aligned = np.arange(32) < 16
    generated = lead.copy()
    generated[~aligned] += 5.0  # ignored: not aligned
    assert aligned_position_error(generated, lead, aligned) == 0.0
    generated[aligned, 20] += np.array([0.0, 0.024, 0.0])  # left wrist 24 mm off
    assert aligned_position_error(generated, lead, aligned) == pytest.approx(24.0 / 24)


def test_geometric_features_match_per_frame_aist_relations():
    from dany.engine.evaluation.metrics.features import _J, _LENGTHS, _RELATIONS

    motion = dance(12, seed=13, amplitude=0.4) + np.random.default_rng(13).normal(0, 0.02, (12, 24, 3))
    tpf = 1 / 120

    def point(f, n):
        fixed = {"zero": [0, 0, 0], "y_unit": [0, 1, 0], "minus_y_unit": [0, -1, 0]}
        if n in fixed:
            return np.array(fixed[n], float)
        return np.array([0, motion[f, :, 1].min(), 0]) if n == "y_min" else motion[f, _J[n]]

    rows = []
    for f in range(1, len(motion)):
        row = []
        for kind, names, arg in _RELATIONS:
            c, q = [point(f, n) for n in names], [point(f - 1, n) for n in names]
            if kind == "angle":
                u, w = c[1] - c[0], c[3] - c[2]
                a = np.degrees(np.arccos(u @ w / np.linalg.norm(u) / np.linalg.norm(w)))
                row.append(arg[0] < a < arg[1])
                continue
            thr = arg[0] * _LENGTHS[arg[1]]
            if kind == "fast":
                row.append(np.linalg.norm(c[0] - q[0]) / tpf > thr)
            elif kind == "plane":
                n = np.cross(c[2] - c[0], c[1] - c[0])
                row.append(n @ (c[3] - c[0]) / np.linalg.norm(n) > thr)
            elif kind == "nplane":
                n = c[1] - c[0]
                row.append(n @ (c[3] - c[2]) / np.linalg.norm(n) > thr)
            else:
                m = 2 if kind == "move" else 3
                d = c[1] - c[0] if kind == "move" else np.cross(c[2] - c[0], c[1] - c[0])
                v = (c[m] - c[0]) - (q[m] - q[0])
                row.append(v @ d / np.linalg.norm(d) / tpf > thr)
        rows.append(row)
    np.testing.assert_allclose(geometric_features(motion, fps=120), np.mean(rows, axis=0), atol=1e-6)


# --- seams, smoothness and couple placement ------------------------------------


def _from_second_differences(d2: np.ndarray) -> np.ndarray:
    """Positions (T, 24, 3) from the rest pose whose second differences at frames 1..T-2 are `d2`."""
    p = np.zeros((len(d2) + 2, 24, 3))
    for k in range(1, len(d2) + 1):
        p[k + 1] = 2 * p[k] - p[k - 1] + d2[k - 1]
    return REST[None] + p


def test_seam_ratio_of_a_velocity_step_at_every_unit_start():
    frames = 400
    t = np.arange(frames)
    smooth = 0.05 * np.sin(2 * np.pi * t / 37.0)  # a slow sine everywhere
    velocity = np.where((t // UNIT) % 2 == 0, 0.01, -0.01)  # changes at every 8th frame: seams
    x = smooth + np.concatenate([[0.0], np.cumsum(velocity[:-1])])
    joints = REST[None] + x[:, None, None] * np.array([1.0, 0.0, 0.0])
    seam, _ = seam_ratios(joints, UNIT)
    assert seam > 10.0
    a = phase_acceleration(joints, UNIT)
    assert a[0] == pytest.approx(0.02 * 3600, rel=0.1)  # the 0.02 m/frame velocity flip, in m/s^2
    shifted, _ = seam_ratios(joints, UNIT, offset=4)  # a grid whose phase 0 misses the seams
    assert shifted == pytest.approx(1.0, abs=0.3)
    assert phase_acceleration(joints, UNIT, offset=4)[4] == pytest.approx(a[0])


def test_seam_ratio_of_a_smooth_sine_is_one():
    t = np.arange(2000) / 60.0
    joints = REST[None] + 0.1 * np.sin(2 * np.pi * 1.3 * t)[:, None, None] * np.array([0.0, 0.0, 1.0])
    seam, last = seam_ratios(joints, UNIT)
    assert seam == pytest.approx(1.0, abs=0.05) and last == pytest.approx(1.0, abs=0.05)


def test_last_frame_ratio_sees_a_frozen_last_frame():
    rng = np.random.default_rng(20)
    d2 = rng.normal(size=(398, 24, 3))
    d2 *= 1e-3 / np.linalg.norm(d2, axis=-1, keepdims=True)  # every joint accelerates by 1 mm/frame^2
    d2[np.arange(1, 399) % UNIT == UNIT - 1] = 0.0  # ... except on each unit's last frame
    joints = _from_second_differences(d2)
    seam, last = seam_ratios(joints, UNIT)
    assert seam == pytest.approx(1.0, abs=1e-6) and last == pytest.approx(0.0, abs=1e-6)
    assert acceleration_p99(joints) == pytest.approx(3.6, rel=1e-6)  # 1e-3 m * 60^2


def test_acceleration_and_frame_jump_percentiles():
    glide = REST[None] + 0.01 * np.arange(1000)[:, None, None] * np.array([1.0, 0.0, 0.0])
    assert acceleration_p99(glide) == pytest.approx(0.0, abs=1e-6)
    assert frame_jump_p999(glide) == pytest.approx(0.01)
    popping = glide.copy()
    for k in range(50, 1000, 100):  # 10 of 999 steps pop 0.5 m sideways and back
        popping[k, 20, 2] += 0.5
    assert frame_jump_p999(popping) == pytest.approx(np.hypot(0.5, 0.01))
    assert np.isnan(frame_jump_p999(glide[:1])) and np.isnan(acceleration_p99(glide[:2]))


def test_pelvis_jolt_sees_a_root_corrected_in_jumps():
    from dany.engine.evaluation.metrics import pelvis_jolt_p95

    t = np.arange(600)[:, None, None]
    glide = REST[None] + 0.01 * t * np.array([1.0, 0.0, 0.0])  # 0.3 m/s along x, 30 fps
    assert pelvis_jolt_p95(glide, 30.0) == pytest.approx(0.0, abs=1e-6)
    bouncing = glide + 0.05 * np.sin(t / 5.0) * np.array([0.0, 1.0, 0.0])  # up and down: not on the floor
    assert pelvis_jolt_p95(bouncing, 30.0) == pytest.approx(0.0, abs=1e-6)
    # the same glide, but the root held still and caught up every 8th frame (as a placement that plants it)
    held = REST[None] + 0.08 * (t // 8) * np.array([1.0, 0.0, 0.0])
    assert pelvis_jolt_p95(held, 30.0) == pytest.approx(0.08 * 900)
    assert np.isnan(pelvis_jolt_p95(glide[:2], 30.0))


def test_torso_overlap_and_minimum_gap():
    lead = np.repeat(REST[None], 100, axis=0)
    close = lead + np.array([0.1, 0.0, 0.0])
    assert torso_overlap(lead, close) == pytest.approx((1.0, 0.1))
    walking_off = lead + (np.arange(100) / 99.0)[:, None, None] * np.array([0.0, 0.0, 1.0])  # 0 -> 1 m
    share, gap = torso_overlap(lead, walking_off)
    assert share == pytest.approx(0.15) and gap == pytest.approx(0.0)
    assert torso_distance(lead, walking_off)[-1] == pytest.approx(1.0)


def test_couple_distance_in_statures_and_facing():
    lead = np.repeat(REST[None], 30, axis=0)
    assert stature(lead) == pytest.approx(1.55 - 0.02)
    facing_lead = rotate_y(lead, np.pi) + np.array([0.0, 0.0, 1.0])  # 1 m in front, facing back
    assert couple_distance(lead, facing_lead) == pytest.approx(1.0 / 1.53)
    assert facing(lead, facing_lead) == pytest.approx(0.0, abs=1e-6)
    same_way = lead + np.array([0.0, 0.0, 1.0])  # in front, back turned to the lead
    assert facing(lead, same_way) == pytest.approx(180.0)
    beside = rotate_y(lead, np.pi) + np.array([1.0, 0.0, 0.0])  # to the lead's left, facing -z
    assert facing(lead, beside) == pytest.approx(90.0)
    assert np.isnan(facing(lead, lead))


def test_bearing_says_where_the_partner_stands_around_the_lead():
    lead = np.repeat(REST[None], 30, axis=0)  # faces +z
    partner = rotate_y(lead, np.pi)
    assert bearing(lead, partner + np.array([0.0, 0.0, 1.0])) == pytest.approx(0.0, abs=1e-6)  # in front
    assert bearing(lead, partner + np.array([-0.5, 0.0, 0.0])) == pytest.approx(90.0)  # at its side
    assert bearing(lead, partner + np.array([0.0, 0.0, -1.0])) == pytest.approx(180.0)  # behind
    turned = rotate_y(lead, np.pi / 2)  # the lead turned to face +x: +z is now at its side
    assert bearing(turned, partner + np.array([0.0, 0.0, 1.0])) == pytest.approx(90.0)
    assert np.isnan(bearing(lead, lead))
