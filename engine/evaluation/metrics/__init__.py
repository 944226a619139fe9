"""Evaluation metrics: Bailando/AIST++ features, FID and diversity, beat alignment, duet metrics.

Every function takes joint positions (T, 24, 3) in metres, y up, SMPL-24 order,
and states its exact definition and parameters in its docstring.
"""

from dany.engine.evaluation.metrics.beats import beat_align_score, beat_frames, motion_beats, motion_speed
from dany.engine.evaluation.metrics.couple import (
    bearing,
    bearing_error,
    couple_distance,
    facing,
    facing_error,
    hands_held,
    stature,
    torso_distance,
    torso_overlap,
)
from dany.engine.evaluation.metrics.duet import (
    MfidResult,
    aligned_position_error,
    beat_echo_distance,
    div_cd,
    duet_frame_features,
    duet_unit_features,
    fid_cd,
    foot_sliding_rate,
    mfid,
    touch_down_rate,
    touch_downs,
)
from dany.engine.evaluation.metrics.features import (
    canonical_pose,
    frame_acceleration,
    geometric_features,
    kinetic_features,
    zero_start,
)
from dany.engine.evaluation.metrics.fid import (
    FeatureStats,
    frechet_distance,
    gen_div,
    mean_pairwise_distance,
    motion_features,
)
from dany.engine.evaluation.metrics.smoothness import (
    acceleration_norms,
    acceleration_p99,
    frame_jump_p999,
    pelvis_jolt_p95,
    phase_acceleration,
    seam_ratios,
)

__all__ = [
    "acceleration_norms",
    "acceleration_p99",
    "pelvis_jolt_p95",
    "aligned_position_error",
    "beat_align_score",
    "beat_echo_distance",
    "beat_frames",
    "canonical_pose",
    "couple_distance",
    "div_cd",
    "duet_frame_features",
    "duet_unit_features",
    "bearing",
    "bearing_error",
    "facing",
    "facing_error",
    "hands_held",
    "FeatureStats",
    "fid_cd",
    "foot_sliding_rate",
    "frame_acceleration",
    "frame_jump_p999",
    "frechet_distance",
    "gen_div",
    "geometric_features",
    "kinetic_features",
    "mean_pairwise_distance",
    "mfid",
    "MfidResult",
    "motion_beats",
    "motion_features",
    "motion_speed",
    "phase_acceleration",
    "seam_ratios",
    "stature",
    "torso_distance",
    "torso_overlap",
    "touch_down_rate",
    "touch_downs",
    "zero_start",
]
