"""SMPL-24 joints from other point layouts: a map from a sender's points, the missing joints
filled in, MediaPipe Pose's 33 landmarks, and where a webcam's performer stands.

A joint map (`map_points`) takes each SMPL-24 joint from the sender's named points: one
name, a list of names (averaged) or names with weights (a weighted sum), as BVH joint
maps do (`rigs.JointMap`). What a layout lacks, `complete_joints` fills in (FILL_RULES),
in dany's frame (metres, y up, a dancer facing +z has their left on +x):

- pelvis: halfway between the hips;
- neck: from the shoulders towards the head (NECK_FRACTION of the way);
- spine1, spine2, spine3: on the line from the pelvis to the neck, where SMPL's sit
  (SPINE_FRACTIONS, as `rigs` fills a rig without a spine);
- collars: halfway between the neck and the shoulder (as `rigs`);
- hands: the forearm line extended past the wrist by HAND_EXTENSION forearm lengths;
- feet (toes): FOOT_LENGTH shin lengths ahead of the ankle, forward being the way the
  hips and shoulders face, a little down.

The hips, knees, ankles, shoulders, elbows, wrists and the head (REQUIRED) have to come
from the sender.

MediaPipe Pose (the `mediapipe.solutions.pose` API) gives 33 landmarks twice: normalised
image coordinates (x to the image's right and y down, both 0-1 of the image's width and
height, z a relative depth) and world coordinates in metres with the origin halfway
between the hips, their axes those of the camera: x to the image's right, y down, z away
from the camera. A performer facing the camera has their left on the image's right (in
an unmirrored picture), so dany's frame is the world one turned half a turn about x
(MEDIAPIPE_AXES = diag(1, -1, -1)): y up, the performer facing +z (towards the camera),
their left on +x. The world landmarks hold no position in the room; `RootTracker` puts
the pelvis on the floor from where the hips are in the picture and how large the body
appears (a still camera of known field of view), with the lowest foot on y = 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from dany.engine.motion.rigs import HAND_EXTENSION, JointMap, JointSource
from dany.engine.motion.skeleton import JOINT_NAMES

SIDES = ("left", "right")
REQUIRED: tuple[str, ...] = ("head",) + tuple(
    f"{s}_{p}" for s in SIDES for p in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")
)
SPINE_FRACTIONS = {"spine1": 0.21, "spine2": 0.49, "spine3": 0.58}  # of the way from the pelvis to the neck
NECK_FRACTION = 0.4  # SMPL's neck lies about this far from the shoulders' midpoint to the head
FOOT_LENGTH = 0.28  # ankle to toe, in shin lengths
FOOT_DROP = 0.3  # the toe's direction: forward, and down by this much
FILL_RULES: dict[str, str] = {
    "pelvis": "halfway between the hips",
    "neck": f"{NECK_FRACTION:g} of the way from the shoulders' midpoint to the head",
    **{k: f"{f:g} of the way from the pelvis to the neck" for k, f in SPINE_FRACTIONS.items()},
    **{f"{s}_collar": f"halfway between the neck and the {s} shoulder" for s in SIDES},
    **{
        f"{s}_hand": f"the {s} forearm extended {HAND_EXTENSION:g} of its length past the wrist"
        for s in SIDES
    },
    **{f"{s}_foot": f"{FOOT_LENGTH:g} shin lengths ahead of the {s} ankle" for s in SIDES},
}

MEDIAPIPE_NAMES: tuple[str, ...] = (
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
)
MP = {name: k for k, name in enumerate(MEDIAPIPE_NAMES)}
# SMPL-24 from MediaPipe's landmarks; the spine, neck and collars are filled in (FILL_RULES).
MEDIAPIPE_MAP: JointMap = {
    "pelvis": ["left_hip", "right_hip"],
    "head": ["left_ear", "right_ear"],
    **{
        f"{s}_{smpl}": f"{s}_{mp}"
        for s in SIDES
        for smpl, mp in (
            ("hip", "hip"),
            ("knee", "knee"),
            ("ankle", "ankle"),
            ("foot", "foot_index"),
            ("shoulder", "shoulder"),
            ("elbow", "elbow"),
            ("wrist", "wrist"),
        )
    },
    **{f"{s}_hand": [f"{s}_index", f"{s}_pinky"] for s in SIDES},
}
MEDIAPIPE_AXES = np.diag([1.0, -1.0, -1.0])  # MediaPipe world (x right, y down, z away) -> dany
# Segments whose length in the picture against their length in metres tells the distance.
SCALE_SEGMENTS: tuple[tuple[str, str], ...] = (
    ("left_shoulder", "right_shoulder"),
    ("left_hip", "right_hip"),
    ("left_shoulder", "left_hip"),
    ("right_shoulder", "right_hip"),
    ("left_hip", "left_knee"),
    ("right_hip", "right_knee"),
    ("left_knee", "left_ankle"),
    ("right_knee", "right_ankle"),
    ("left_shoulder", "left_elbow"),
    ("right_shoulder", "right_elbow"),
)
UP = np.array([0.0, 1.0, 0.0])


def sources(src: JointSource) -> dict[str, float]:
    """A joint map value as {point name: weight}: one name, a list (averaged) or weights."""
    if isinstance(src, str):
        return {src: 1.0}
    if isinstance(src, Mapping):
        return {str(k): float(v) for k, v in src.items()}
    names = [str(n) for n in src]
    return {n: 1.0 / len(names) for n in names}


def check_joint_map(joint_map: Mapping[str, JointSource], names: Sequence[str] | None = None) -> list[str]:
    """Problems of a joint map, one line each (empty: it is fine): unknown SMPL joints, unknown point
    names (when names are given), empty lists, weights not summing to 1, required joints missing."""
    problems = []
    known = set(names) if names is not None else None
    for joint, src in joint_map.items():
        if joint not in JOINT_NAMES:
            problems.append(f"{joint}: not an SMPL-24 joint name")
            continue
        if not isinstance(src, str | list | tuple | Mapping):
            problems.append(f"{joint}: expected a name, a list of names or a table of weights")
            continue
        try:
            weights = sources(src)
        except (TypeError, ValueError):
            problems.append(f"{joint}: weights must be numbers")
            continue
        if not weights:
            problems.append(f"{joint}: no point names")
        elif isinstance(src, Mapping) and abs(sum(weights.values()) - 1.0) > 1e-3:
            problems.append(f"{joint}: weights sum to {sum(weights.values()):g}, not 1")
        if known is not None:
            problems += [
                f"{joint}: {n!r} is not one of the sender's names" for n in weights if n not in known
            ]
    missing = [j for j in REQUIRED if j not in joint_map]
    if missing:
        problems.append(f"lacks {', '.join(missing)} (these cannot be filled in)")
    return problems


def map_points(
    points: Mapping[str, np.ndarray], joint_map: Mapping[str, JointSource]
) -> dict[str, np.ndarray]:
    """The SMPL-24 joints joint_map takes from named points (each (..., 3)); KeyError for a missing name."""
    out = {}
    for joint, src in joint_map.items():
        total = None
        for name, w in sources(src).items():
            term = w * np.asarray(points[name], dtype=np.float64)
            total = term if total is None else total + term
        out[joint] = total
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 1e-9, v / np.maximum(n, 1e-9), 0.0)


def facing(joints: Mapping[str, np.ndarray]) -> np.ndarray:
    """The horizontal way a body faces (..., 3), from its hip and shoulder lines (dany's frame)."""
    across = (joints["left_hip"] - joints["right_hip"]) + (joints["left_shoulder"] - joints["right_shoulder"])
    fwd = np.cross(across, UP)
    fwd[..., 1] = 0.0
    out = _unit(fwd)
    return np.where(np.linalg.norm(out, axis=-1, keepdims=True) > 0.5, out, np.array([0.0, 0.0, 1.0]))


def complete_joints(known: Mapping[str, np.ndarray]) -> np.ndarray:
    """SMPL-24 joints (..., 24, 3) from some of them (each (..., 3), dany's frame), the rest filled
    in by FILL_RULES; ValueError naming the REQUIRED joints that are missing."""
    missing = [j for j in REQUIRED if j not in known]
    if missing:
        raise ValueError(f"lacks {', '.join(missing)}")
    j = {k: np.asarray(v, dtype=np.float64) for k, v in known.items()}
    if "pelvis" not in j:
        j["pelvis"] = 0.5 * (j["left_hip"] + j["right_hip"])
    if "neck" not in j:
        mid = 0.5 * (j["left_shoulder"] + j["right_shoulder"])
        j["neck"] = mid + NECK_FRACTION * (j["head"] - mid)
    for name, f in SPINE_FRACTIONS.items():
        if name not in j:
            j[name] = j["pelvis"] + f * (j["neck"] - j["pelvis"])
    fwd = None
    for s in SIDES:
        if f"{s}_collar" not in j:
            j[f"{s}_collar"] = 0.5 * (j["neck"] + j[f"{s}_shoulder"])
        if f"{s}_hand" not in j:
            j[f"{s}_hand"] = j[f"{s}_wrist"] + HAND_EXTENSION * (j[f"{s}_wrist"] - j[f"{s}_elbow"])
        if f"{s}_foot" not in j:
            fwd = facing(j) if fwd is None else fwd
            shin = np.linalg.norm(j[f"{s}_ankle"] - j[f"{s}_knee"], axis=-1, keepdims=True)
            j[f"{s}_foot"] = j[f"{s}_ankle"] + FOOT_LENGTH * shin * _unit(fwd - FOOT_DROP * UP)
    return np.stack([j[name] for name in JOINT_NAMES], axis=-2)


def smpl_from_mediapipe(world: np.ndarray) -> np.ndarray:
    """SMPL-24 joints (..., 24, 3) in dany's frame from MediaPipe world landmarks (..., 33, 3).

    The pelvis stays where MediaPipe puts its origin (halfway between the hips), so the
    result is hip-centred too; `RootTracker` places it in the room.
    """
    world = np.asarray(world, dtype=np.float64)
    if world.shape[-2:] != (len(MEDIAPIPE_NAMES), 3):
        raise ValueError(f"landmarks have shape {world.shape}, expected (..., 33, 3)")
    points = world @ MEDIAPIPE_AXES.T
    named = {name: points[..., k, :] for k, name in enumerate(MEDIAPIPE_NAMES)}
    return complete_joints(map_points(named, MEDIAPIPE_MAP))


def focal_length(width: float, fov_deg: float) -> float:
    """A camera's focal length in pixels from its image width and horizontal field of view."""
    return 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)


def camera_position(
    image: np.ndarray,
    world: np.ndarray,
    focal: float,
    centre: tuple[float, float],
    visibility: np.ndarray | None = None,
    min_visibility: float = 0.5,
) -> np.ndarray | None:
    """Where the hips' midpoint is in the camera's frame (x right, y down, z away; metres), or None.

    image: (33, 2) landmarks in pixels; world: (33, 3) MediaPipe world landmarks. The
    distance is the ratio of the SCALE_SEGMENTS' lengths across the view (the world
    landmarks' x and y, which share the camera's axes) to their lengths in pixels, times
    the focal length, over the segments both ends of which are visible.
    """
    image = np.asarray(image, dtype=np.float64)
    world = np.asarray(world, dtype=np.float64)
    metric, pixels = 0.0, 0.0
    for a, b in SCALE_SEGMENTS:
        ia, ib = MP[a], MP[b]
        if visibility is not None and min(visibility[ia], visibility[ib]) < min_visibility:
            continue
        metric += float(np.linalg.norm(world[ia, :2] - world[ib, :2]))
        pixels += float(np.linalg.norm(image[ia] - image[ib]))
    if pixels < 1.0 or metric < 1e-3:
        return None
    z = focal * metric / pixels
    hip = 0.5 * (image[MP["left_hip"]] + image[MP["right_hip"]])
    return np.array([(hip[0] - centre[0]) * z / focal, (hip[1] - centre[1]) * z / focal, z])


class RootTracker:
    """Puts a webcam's hip-centred joints in the room, one frame at a time.

    The pelvis moves on the floor with the hips' place in the picture and the body's
    apparent size (`camera_position`), smoothed (time constants `across_s` for the
    sideways position, which is sharp, `depth_s` for the distance, which is noisy), from
    where the performer stood in the first frame (x = z = 0 there). Its height follows the
    hips' height in the picture, so a jump or a crouch shows, and a slowly moving floor
    level (`floor_s`) keeps the lowest foot at y = 0 on average. Without a position (too
    little of the body visible) the last one is held.
    """

    FEET = (7, 8, 10, 11)

    def __init__(self, across_s: float = 0.1, depth_s: float = 0.3, floor_s: float = 1.0) -> None:
        self.across_s, self.depth_s, self.floor_s = across_s, depth_s, floor_s
        self._origin: np.ndarray | None = None  # the first camera position
        self._pos: np.ndarray | None = None  # smoothed camera position
        self._floor: float | None = None  # the floor's height in the frame before leveling
        self._time: float | None = None

    def reset(self) -> None:
        self._origin = self._pos = self._floor = self._time = None

    @staticmethod
    def _blend(old: float, new: float, dt: float, tau: float) -> float:
        a = 1.0 if tau <= 0 else 1.0 - math.exp(-max(dt, 0.0) / tau)
        return old + a * (new - old)

    def place(self, joints: np.ndarray, camera: np.ndarray | None, t: float) -> np.ndarray:
        """joints (24, 3) hip-centred in dany's frame, placed in the room (a new array)."""
        joints = np.asarray(joints, dtype=np.float64)
        dt = 0.0 if self._time is None else t - self._time
        self._time = t
        if camera is not None and np.all(np.isfinite(camera)):
            if self._pos is None:
                self._origin, self._pos = camera.copy(), camera.copy()
            else:
                p = self._pos
                p[0] = self._blend(p[0], camera[0], dt, self.across_s)
                p[1] = self._blend(p[1], camera[1], dt, self.across_s)
                p[2] = self._blend(p[2], camera[2], dt, self.depth_s)
        offset = np.zeros(3)
        if self._pos is not None:
            rel = (self._pos - self._origin) @ MEDIAPIPE_AXES.T  # camera axes -> dany's
            offset = rel
        placed = joints + offset
        lowest = float(np.min(placed[list(self.FEET), 1]))
        self._floor = lowest if self._floor is None else self._blend(self._floor, lowest, dt, self.floor_s)
        placed[:, 1] -= self._floor
        return placed


def standing_mediapipe(height: float = 1.7) -> tuple[np.ndarray, np.ndarray]:
    """A synthetic MediaPipe result of a person standing in a T-pose facing the camera: world
    landmarks (33, 3) in MediaPipe's convention (y down, x to the image's right, z away from
    the camera, hip-centred) and the same body's image landmarks (33, 2) in pixels as a
    640x480 camera of 60 degrees would see it 3 m away (for tests and docs)."""
    s = height / 1.7
    pts = {
        "nose": (0.0, -0.62, -0.09),
        "left_eye_inner": (0.015, -0.66, -0.08),
        "left_eye": (0.03, -0.66, -0.08),
        "left_eye_outer": (0.045, -0.66, -0.075),
        "right_eye_inner": (-0.015, -0.66, -0.08),
        "right_eye": (-0.03, -0.66, -0.08),
        "right_eye_outer": (-0.045, -0.66, -0.075),
        "left_ear": (0.075, -0.64, 0.0),
        "right_ear": (-0.075, -0.64, 0.0),
        "mouth_left": (0.025, -0.58, -0.08),
        "mouth_right": (-0.025, -0.58, -0.08),
        "left_shoulder": (0.18, -0.47, 0.0),
        "right_shoulder": (-0.18, -0.47, 0.0),
        "left_elbow": (0.46, -0.47, 0.0),
        "right_elbow": (-0.46, -0.47, 0.0),
        "left_wrist": (0.71, -0.47, 0.0),
        "right_wrist": (-0.71, -0.47, 0.0),
        "left_pinky": (0.79, -0.46, 0.01),
        "right_pinky": (-0.79, -0.46, 0.01),
        "left_index": (0.8, -0.47, -0.01),
        "right_index": (-0.8, -0.47, -0.01),
        "left_thumb": (0.76, -0.49, -0.03),
        "right_thumb": (-0.76, -0.49, -0.03),
        "left_hip": (0.1, 0.0, 0.0),
        "right_hip": (-0.1, 0.0, 0.0),
        "left_knee": (0.1, 0.43, 0.0),
        "right_knee": (-0.1, 0.43, 0.0),
        "left_ankle": (0.1, 0.84, 0.02),
        "right_ankle": (-0.1, 0.84, 0.02),
        "left_heel": (0.1, 0.89, 0.06),
        "right_heel": (-0.1, 0.89, 0.06),
        "left_foot_index": (0.11, 0.92, -0.12),
        "right_foot_index": (-0.11, 0.92, -0.12),
    }
    world = np.array([pts[n] for n in MEDIAPIPE_NAMES], dtype=np.float64) * s
    width, height_px, distance = 640.0, 480.0, 3.0
    f = focal_length(width, 60.0)
    z = distance + world[:, 2]
    image = np.stack([width / 2 + f * world[:, 0] / z, height_px / 2 + f * world[:, 1] / z], axis=-1)
    return world, image
