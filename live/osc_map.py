"""Other OSC joint layouts (`dany live --osc-map FILE.toml`): a map file turns them into lead frames.

A map describes a sender's messages:

    name = "what it is"                 # optional, for messages
    layout = "frame"                    # "frame": one message holds every point; "joint": one per point
    address = "/pose"                   # layout "joint": a pattern with {name}, e.g. "/{name}"
    points = ["nose", "left_eye", ...]  # the sender's point names: in argument order (frame),
                                        # or what {name} stands for (joint)
    order = "xyz"                       # each point's arguments: x, y and z once each; any other
                                        # letter (v for visibility...) is an argument skipped
    skip = 0                            # arguments before the first point's
    frame_arg = 0                       # optional (frame layout): the argument holding a frame counter
    time_arg = 1                        # optional (frame layout): the argument holding the time, seconds
    units = "m"                         # m, cm or mm
    axes = ["x", "-y", "-z"]            # dany's x, y, z as the sender's axes with signs (a rotation or
                                        # a reflection: dany's x is the performer's left when they face
                                        # +z, y is up)

    [joints]                            # SMPL-24 joint = a point, a list of points (averaged) or
    pelvis = ["left_hip", "right_hip"]  # {point = weight, ...} (weights summing to 1)
    head = "nose"

Joints the map leaves out are filled in as the webcam's are (`engine.motion.landmarks`,
FILL_RULES); the hips, knees, ankles, shoulders, elbows, wrists and head must be mapped.
Unknown keys, a bad value or a joint map naming a point that is not in `points` are one
line naming the key.

Frames: in the frame layout every message is a frame. In the joint layout the points of
one sender gather (each keeps its last value) and a frame is complete when every point
the map uses has arrived, at the end of a bundle, or when a point comes again. A frame
without a frame counter is numbered by the decoder; one without a time is stamped with
its arrival. Messages are parsed by the same strict pieces as `/lead/joints` and counted
under the same reasons; addresses the map does not describe go to dany's own parser, so
`/lead/joints` and `/ctl/*` keep working on the same port.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dany.engine.errors import UserError
from dany.engine.motion.landmarks import check_joint_map, complete_joints, map_points
from dany.live.osc_in import (
    MAX_COORD_M,
    NUMBER_TAGS,
    LeadFrame,
    Rejected,
    _decode_args,
    osc_messages,
    parse_message,
    read_header,
)
from dany.live.toml_file import read_toml

LAYOUTS = ("frame", "joint")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
KEYS = (
    "name",
    "layout",
    "address",
    "points",
    "order",
    "skip",
    "frame_arg",
    "time_arg",
    "units",
    "axes",
    "joints",
)
_AXES = {"x": 0, "y": 1, "z": 2}
MAX_SOURCES = 64


@dataclass(frozen=True)
class OscMap:
    """A parsed map file (see the module doc)."""

    name: str
    layout: str
    address: str
    points: tuple[str, ...]
    order: str
    skip: int
    frame_arg: int | None
    time_arg: int | None
    scale: float  # metres per sender unit
    axes: np.ndarray  # (3, 3): dany = axes @ sender
    joints: dict
    used: tuple[str, ...]  # the points the joint map reads

    @property
    def per_point(self) -> int:
        return len(self.order)

    @property
    def arity(self) -> int:
        """Arguments of one message."""
        n = len(self.points) if self.layout == "frame" else 1
        return self.skip + self.per_point * n

    def joint_address(self, point: str) -> str:
        return self.address.replace("{name}", point)


def _axes(value: Any, where: str) -> np.ndarray:
    bad = UserError(
        f"{where}: axes = {value!r}: expected three of x, y, z each once, each with an optional sign"
    )
    if not isinstance(value, list) or len(value) != 3 or not all(isinstance(v, str) for v in value):
        raise bad
    m = np.zeros((3, 3))
    for row, text in enumerate(value):
        t = text.strip().lower()
        sign = -1.0 if t.startswith("-") else 1.0
        t = t.lstrip("+-")
        if t not in _AXES:
            raise bad
        m[row, _AXES[t]] = sign
    if sorted(np.flatnonzero(m) % 3) != [0, 1, 2]:
        raise bad
    return m


def load_osc_map(path: str | Path) -> OscMap:
    """Read and check a map file; UserError naming the file and the key for anything wrong."""
    path = Path(path)
    where = f"--osc-map {path}"
    data = read_toml(path, "--osc-map")
    return parse_osc_map(data, where)


def parse_osc_map(data: dict, where: str = "--osc-map") -> OscMap:
    """A map from its TOML table (see load_osc_map)."""
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise UserError(f"{where}: unknown key {', '.join(unknown)} (keys: {', '.join(KEYS)})")

    def get(key: str, kind, default=None, required=False):
        if key not in data:
            if required:
                raise UserError(f"{where}: missing key {key}")
            return default
        value = data[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise UserError(f"{where}: {key} = {value!r} is not a valid value")
        return value

    layout = get("layout", str, "frame")
    if layout not in LAYOUTS:
        raise UserError(f"{where}: layout = {layout!r}: expected one of {', '.join(LAYOUTS)}")
    address = get("address", str, required=True)
    if not address.startswith("/") or any(c in address for c in " #*,?[]\x00"):
        raise UserError(f"{where}: address = {address!r} is not an OSC address")
    if (layout == "joint") != ("{name}" in address):
        need = "needs {name} in it" if layout == "joint" else "has {name} but layout is 'frame'"
        raise UserError(f"{where}: address = {address!r} {need}")
    points = get("points", list, required=True)
    if not points or not all(isinstance(p, str) and p for p in points) or len(set(points)) != len(points):
        raise UserError(f"{where}: points: expected a list of different, non-empty names")
    order = get("order", str, "xyz")
    if sorted(c for c in order if c in "xyz") != ["x", "y", "z"]:
        raise UserError(
            f"{where}: order = {order!r}: expected x, y and z once each (other letters are skipped)"
        )
    skip = get("skip", int, 0)
    if skip < 0:
        raise UserError(f"{where}: skip = {skip} must not be negative")
    frame_arg, time_arg = get("frame_arg", int), get("time_arg", int)
    for key, value in (("frame_arg", frame_arg), ("time_arg", time_arg)):
        if value is not None and (layout != "frame" or not 0 <= value < skip):
            raise UserError(
                f"{where}: {key} = {value}: must be one of the {skip} skipped arguments of a frame layout"
            )
    units = get("units", str, "m")
    if units not in UNITS:
        raise UserError(f"{where}: units = {units!r}: expected one of {', '.join(UNITS)}")
    axes = _axes(data["axes"], where) if "axes" in data else np.eye(3)
    joints = get("joints", dict, required=True)
    problems = check_joint_map(joints, points)
    if problems:
        raise UserError(f"{where}: joints: {problems[0]}")
    used = tuple(dict.fromkeys(n for src in joints.values() for n in _names(src)))
    name = get("name", str, path_name(where))
    return OscMap(
        name,
        layout,
        address,
        tuple(points),
        order,
        skip,
        frame_arg,
        time_arg,
        UNITS[units],
        axes,
        dict(joints),
        used,
    )


def path_name(where: str) -> str:
    return where.rsplit(" ", 1)[-1]


def _names(src) -> list[str]:
    if isinstance(src, str):
        return [src]
    if isinstance(src, dict):
        return list(src)
    return list(src)


@dataclass
class _Source:
    points: dict[str, np.ndarray] = field(default_factory=dict)  # the latest of each point (dany's frame, m)
    pending: set[str] = field(default_factory=set)
    frames: int = 0
    seen: float = 0.0


class OscMapDecoder:
    """Datagrams -> LeadFrames through a map; other addresses through dany's own parser.

    Called as `decoder(dgram, arrival, source)` like `osc_in.parse_datagram`; never raises.
    Owned by one thread (the receiver's).
    """

    def __init__(self, osc_map: OscMap) -> None:
        self.map = osc_map
        self._coords = [k for k, c in enumerate(osc_map.order) if c in "xyz"]
        self._xyz = [osc_map.order.index(c) for c in "xyz"]
        self._by_address = (
            {osc_map.joint_address(p): p for p in osc_map.points} if osc_map.layout == "joint" else {}
        )
        self._sources: dict = {}

    def _source(self, key, now: float) -> _Source:
        state = self._sources.get(key)
        if state is None:
            if len(self._sources) >= MAX_SOURCES:
                del self._sources[min(self._sources, key=lambda k: self._sources[k].seen)]
            state = self._sources[key] = _Source()
        state.seen = now
        return state

    def __call__(self, dgram: bytes, arrival: float | None = None, source=None) -> list:
        now = time.monotonic() if arrival is None else arrival
        try:
            out: list = []
            touched = False
            for message in osc_messages(dgram):
                if isinstance(message, Rejected):
                    out.append(message)
                    continue
                header = read_header(message)
                if isinstance(header, Rejected):
                    out.append(header)
                    continue
                address, tags, offset = header
                if address == self.map.address and self.map.layout == "frame":
                    out.append(self._frame(message, tags, offset, now, source))
                elif address in self._by_address:
                    out += self._point(self._by_address[address], message, tags, offset, now, source)
                    touched = True
                else:
                    result = parse_message(message, now, source)
                    if result is not None:
                        out.append(result)
            if touched and dgram.startswith(b"#bundle\x00"):
                state = self._source(source, now)
                if state.pending:
                    out += self._emit(state, now, source)
            return out
        except Exception as exc:  # the receive thread must survive any datagram
            return [Rejected("undecodable", f"{type(exc).__name__}: {exc}")]

    def _numbers(self, message: bytes, tags: str, offset: int, what: str):
        """The message's arguments, and its coordinates (P, 3) in dany's frame in metres; or a Rejected."""
        m = self.map
        if len(tags) != m.arity:
            return Rejected("arity", f"{what}: {len(tags)} arguments, expected {m.arity}")
        used = set(range(m.skip, len(tags)))
        used |= {k for k in (m.frame_arg, m.time_arg) if k is not None}
        if any(tags[k] not in NUMBER_TAGS for k in used):
            return Rejected("types", f"{what}: expected numbers, got ',{tags}'")
        args = _decode_args(message, tags, offset)
        if isinstance(args, Rejected):
            return args
        raw = np.asarray(args[m.skip :], dtype=np.float64).reshape(-1, m.per_point)[:, self._xyz]
        if not np.isfinite(raw).all():
            return Rejected("non_finite", f"{what}: NaN or Inf")
        coords = (raw * m.scale) @ m.axes.T
        if np.abs(coords).max() > MAX_COORD_M:
            return Rejected("out_of_range", f"{what}: a coordinate beyond {MAX_COORD_M:g} m")
        return args, coords

    def _joints(self, points: dict[str, np.ndarray]) -> np.ndarray | Rejected:
        joints = complete_joints(map_points(points, self.map.joints))
        if not np.isfinite(joints).all() or np.abs(joints).max() > MAX_COORD_M:
            return Rejected("out_of_range", f"{self.map.name}: joints beyond {MAX_COORD_M:g} m")
        return joints.astype(np.float32)

    def _frame(self, message: bytes, tags: str, offset: int, now: float, source) -> LeadFrame | Rejected:
        m = self.map
        parsed = self._numbers(message, tags, offset, m.address)
        if isinstance(parsed, Rejected):
            return parsed
        args, coords = parsed
        joints = self._joints(dict(zip(m.points, coords, strict=True)))
        if isinstance(joints, Rejected):
            return joints
        state = self._source(source, now)
        frame = state.frames
        if m.frame_arg is not None:
            frame = args[m.frame_arg]
            if not (isinstance(frame, int) or (math.isfinite(frame) and frame == int(frame))) or frame < 0:
                return Rejected("out_of_range", f"{m.address}: frame {frame}")
        t = now
        if m.time_arg is not None:
            t = float(args[m.time_arg])
            if not math.isfinite(t):
                return Rejected("non_finite", f"{m.address}: time {t}")
        state.frames += 1
        return LeadFrame(int(frame), t, joints, now, source)

    def _point(self, point: str, message: bytes, tags: str, offset: int, now: float, source) -> list:
        parsed = self._numbers(message, tags, offset, self.map.joint_address(point))
        if isinstance(parsed, Rejected):
            return [parsed]
        state = self._source(source, now)
        out = []
        if point in state.pending:
            out += self._emit(state, now, source)  # the point came again: a new frame
        state.points[point] = parsed[1][0]
        state.pending.add(point)
        if all(p in state.pending for p in self.map.used):
            out += self._emit(state, now, source)
        return out

    def _emit(self, state: _Source, now: float, source) -> list:
        state.pending = set()
        missing = [p for p in self.map.used if p not in state.points]
        if missing:
            return [Rejected("arity", f"{self.map.name}: no {', '.join(missing[:4])} yet")]
        joints = self._joints(state.points)
        if isinstance(joints, Rejected):
            return [joints]
        frame = LeadFrame(state.frames, now, joints, now, source)
        state.frames += 1
        return [frame]
