"""VMC (the Virtual Motion Capture protocol, OSC over UDP): a performer in, the partner out.

A VMC performer (VSeeFace, Virtual Motion Capture, Warudo, a mocopi or SlimeVR bridge)
sends, per frame, `/VMC/Ext/Root/Pos` (s name, f position x y z, f quaternion x y z w,
then optionally f scale x y z and f offset x y z), one `/VMC/Ext/Bone/Pos` per bone
(s Unity HumanBodyBones name, f local position x y z, f local quaternion x y z w),
`/VMC/Ext/T` (f time) and `/VMC/Ext/OK` (i loaded, ...), in Unity's left-handed y-up
axes, in metres, each bone local to its parent.

In. `VmcDecoder` turns datagrams into `LeadFrame`s (forward kinematics and SMPL-24 by
`engine.motion.humanoid`), one decoder state per sender address, so they go through
the same sender lock, budgets, reorder window and resampling as `/lead/joints`. Where a
frame ends:

- a bundle that holds every bone the sender has sent so far is a frame of its own (the
  common case: one bundle per frame, markers or none, in any order);
- otherwise (loose messages, or a frame split over several bundles) the bones gather
  until a bone repeats, or a marker comes: `/VMC/Ext/T` or `/VMC/Ext/OK` after the
  bones ends the frame (a `T` gives it its time; an `OK` without a `T` waits for the
  `T` that may follow it), and a sender whose markers come before its bones (learned
  from a datagram with both) has each marker end the frame before it.

A frame's time is its `/VMC/Ext/T`; a sender that never sends one is stamped with the
arrival time; one that sends it only at times gets the last `T` plus the time since.
A bone the frame lacks keeps its last value (as VMC receivers do). Malformed messages are
counted under the parser's reasons (`undecodable`, `arity`, `types`, `non_finite`,
`out_of_range`), as is a frame that lacks a bone SMPL-24 needs (`arity`); other VMC
addresses (blend shapes, cameras, trackers, settings) are valid traffic and ignored
without a count; an address outside `/VMC/` is `unknown_address`.

Out. `encode_frame` packs one frame as a bundle: `/VMC/Ext/Root/Pos` ("root" at the
origin), `/VMC/Ext/Bone/Pos` for POSE_BONES (the 19 body bones, UpperChest and the toes),
`/VMC/Ext/T`, `/VMC/Ext/OK 1`. `VmcPose` makes the bones from SMPL-24 joints: rotations
local to the parent, against a T-pose rest facing +z in which every rotation is identity
(as VRM-normalised avatars are), each bone along the partner's own (aim="observed"), so
an avatar that takes only the rotations and the hips' position dances the partner's
pose. `VmcSink` is a destination of `PartnerSender`: it sends each partner frame when
/partner/joints goes out, paced the same.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from dany.engine.motion.humanoid import (
    BONE_PARENTS,
    REQUIRED_BONES,
    MissingBones,
    humanoid_joints,
    humanoid_pose,
    xyzw_to_matrix,
)
from dany.live.addresses import DEFAULT_VMC_OUT_PORT, DEFAULT_VMC_PORT  # noqa: F401 (re-exported)
from dany.live.osc_in import (
    MAX_COORD_M,
    NUMBER_TAGS,
    LeadFrame,
    Rejected,
    _decode_args,
    first_number,
    osc_messages,
    read_header,
)
from dany.live.osc_out import Capture, Destinations

BONE_ADDRESS = "/VMC/Ext/Bone/Pos"
ROOT_ADDRESS = "/VMC/Ext/Root/Pos"
TIME_ADDRESS = "/VMC/Ext/T"
OK_ADDRESS = "/VMC/Ext/OK"
MAX_SOURCES = 64  # decoder states kept; the one silent longest goes first
MAX_NAME = 64  # a bone name longer than this is no bone name
REST_FRAMES = 64  # VmcPose measures the partner's rest skeleton over its first frames


# ---- decoding ---------------------------------------------------------------------------------
@dataclass
class _Bone:
    name: str
    position: np.ndarray
    rotation: np.ndarray


@dataclass
class _Root:
    position: np.ndarray
    rotation: np.ndarray
    scale: float


@dataclass
class _Marker:
    kind: str  # "time" | "ok"
    value: float


def _transform(args: tuple, what: str) -> tuple[np.ndarray, np.ndarray] | Rejected:
    values = np.asarray(args, dtype=np.float64)
    if not np.isfinite(values).all():
        return Rejected("non_finite", f"{what}: NaN or Inf")
    pos, quat = values[:3], values[3:7]
    norm = float(np.linalg.norm(quat))
    if np.abs(pos).max() > MAX_COORD_M or not 0.5 <= norm <= 2.0:
        return Rejected(
            "out_of_range",
            f"{what}: a position beyond {MAX_COORD_M:g} m or a quaternion of length {norm:.3g}",
        )
    return pos, xyzw_to_matrix(quat / norm)


def parse_vmc_message(dgram: bytes) -> _Bone | _Root | _Marker | Rejected | None:
    """One VMC message; None for a valid message dany does not use (blend shapes, trackers...)."""
    header = read_header(dgram)
    if isinstance(header, Rejected):
        return header
    address, tags, offset = header
    if address in (BONE_ADDRESS, ROOT_ADDRESS):
        bone = address == BONE_ADDRESS
        if (bone and len(tags) != 8) or (not bone and len(tags) < 8):
            return Rejected(
                "arity", f"{address}: {len(tags)} arguments, expected {'8' if bone else '8 or more'}"
            )
        if tags[0] != "s" or any(t not in NUMBER_TAGS for t in tags[1:]):
            return Rejected("types", f"{address}: expected a name and numbers, got ',{tags}'")
        args = _decode_args(dgram, tags, offset)
        if isinstance(args, Rejected):
            return args
        name = args[0]
        if not name or len(name) > MAX_NAME:
            return Rejected("out_of_range", f"{address}: a name of {len(name)} characters")
        transform = _transform(args[1:8], f"{address} {name}")
        if isinstance(transform, Rejected):
            return transform
        if bone:
            return _Bone(name, *transform)
        scale = 1.0
        if len(args) >= 11:  # VMC 2.1: scale x y z (uniform is all dany takes), then an offset
            s = np.asarray(args[8:11], dtype=np.float64)
            if not np.isfinite(s).all() or s.min() <= 0 or s.max() > 100:
                return Rejected("out_of_range", f"{address}: scale {args[8:11]}")
            scale = float(s.mean())
        return _Root(*transform, scale)
    if address in (TIME_ADDRESS, OK_ADDRESS):
        value = first_number(dgram, tags, offset, address)
        if isinstance(value, Rejected):
            return value
        return _Marker("time" if address == TIME_ADDRESS else "ok", value)
    if address.startswith("/VMC/"):
        return None
    return Rejected("unknown_address", address[:64])


@dataclass
class _Source:
    """What one sender has sent: the latest transform of each bone, and the frame being gathered."""

    bones: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    root: tuple[np.ndarray, np.ndarray] | None = None
    scale: float = 1.0
    known: set[str] = field(default_factory=set)  # every bone this sender has sent
    pending: set[str] = field(default_factory=set)  # bones updated since the last frame
    pending_root: bool = False
    time: float | None = None  # the pending frame's /VMC/Ext/T
    closed: bool = False  # an OK ended the pending frame; its T may follow
    markers_first: bool | None = None  # the sender's markers come before its bones
    last_time: tuple[float, float] | None = None  # (T, arrival) of the newest T
    frames: int = 0
    seen: float = 0.0
    loaded: bool = True

    @property
    def gathering(self) -> bool:
        return bool(self.pending) or self.pending_root


class VmcDecoder:
    """Datagrams of VMC performers -> LeadFrames (and Rejected), one state per sender; see the module doc.

    Called as `decoder(dgram, arrival, source)`, the signature of `osc_in.parse_datagram`;
    never raises. Owned by one thread (the receiver's).
    """

    def __init__(self, max_sources: int = MAX_SOURCES) -> None:
        self.max_sources = max_sources
        self._sources: dict = {}

    def _source(self, key, now: float) -> _Source:
        state = self._sources.get(key)
        if state is None:
            if len(self._sources) >= self.max_sources:
                del self._sources[min(self._sources, key=lambda k: self._sources[k].seen)]
            state = self._sources[key] = _Source()
        state.seen = now
        return state

    def __call__(self, dgram: bytes, arrival: float | None = None, source=None) -> list[LeadFrame | Rejected]:
        try:
            return self._datagram(dgram, time.monotonic() if arrival is None else arrival, source)
        except Exception as exc:  # the receive thread must survive any datagram
            return [Rejected("undecodable", f"{type(exc).__name__}: {exc}")]

    def _datagram(self, dgram: bytes, now: float, source) -> list[LeadFrame | Rejected]:
        out: list[LeadFrame | Rejected] = []
        items = []
        for message in osc_messages(dgram):
            item = message if isinstance(message, Rejected) else parse_vmc_message(message)
            if isinstance(item, Rejected):
                out.append(item)
            elif item is not None:
                items.append(item)
        if not items:
            return out
        state = self._source(source, now)
        names = [i.name for i in items if isinstance(i, _Bone) and i.name in BONE_PARENTS]
        kinds = [type(i) for i in items]
        if _Marker in kinds and _Bone in kinds:
            state.markers_first = kinds.index(_Marker) < kinds.index(_Bone)
        # a bundle with every bone the sender sends (and, with those before, what SMPL-24 needs)
        whole = (
            dgram.startswith(b"#bundle\x00")
            and names
            and set(names) >= state.known
            and all(b in state.bones or b in names for b in REQUIRED_BONES)
        )
        if whole:  # one bundle, one frame
            if state.gathering:
                out += self._emit(state, now, source)
            for item in items:
                if isinstance(item, _Marker):
                    self._marker_value(state, item, now)
                else:
                    if isinstance(item, _Bone) and item.name in state.pending:
                        out += self._emit(state, now, source)  # a bundle of several frames
                    self._store(state, item)
            if state.gathering:
                out += self._emit(state, now, source)
            return out
        for item in items:
            out += self._stream(state, item, now, source)
        return out

    @staticmethod
    def _store(state: _Source, item: _Bone | _Root) -> None:
        if isinstance(item, _Bone):
            if item.name not in BONE_PARENTS:
                return  # eyes, jaw, fingers: not used
            state.bones[item.name] = (item.position, item.rotation)
            state.known.add(item.name)
            state.pending.add(item.name)
        else:
            state.root, state.scale = (item.position, item.rotation), item.scale
            state.pending_root = True

    @staticmethod
    def _marker_value(state: _Source, item: _Marker, now: float) -> None:
        if item.kind == "time":
            state.time = item.value
            state.last_time = (item.value, now)
        else:
            state.loaded = item.value != 0

    def _stream(self, state: _Source, item, now: float, source) -> list[LeadFrame | Rejected]:
        """One loose message (or one of a bundle that is not a whole frame)."""
        out: list[LeadFrame | Rejected] = []
        if isinstance(item, _Bone) and item.name not in BONE_PARENTS:
            return out  # eyes, jaw, fingers: not used
        if isinstance(item, _Bone | _Root):
            repeat = item.name in state.pending if isinstance(item, _Bone) else state.pending_root
            if state.closed or repeat:
                out += self._emit(state, now, source)
            self._store(state, item)
            return out
        if not state.pending:  # a marker before any bone: it belongs to the frame to come
            self._marker_value(state, item, now)
            return out
        if state.markers_first:  # a marker after bones starts the next frame
            out += self._emit(state, now, source)
            self._marker_value(state, item, now)
            return out
        if item.kind == "time":
            if state.time is None:  # the frame's closing time
                self._marker_value(state, item, now)
                return self._emit(state, now, source)
            out += self._emit(state, now, source)  # the frame had its time: this one is the next's
            self._marker_value(state, item, now)
            return out
        self._marker_value(state, item, now)
        if state.time is not None:
            return self._emit(state, now, source)
        state.closed = True  # ended; its T may come next
        return out

    def _emit(self, state: _Source, now: float, source) -> list[LeadFrame | Rejected]:
        t = state.time
        if t is None:
            t = now if state.last_time is None else state.last_time[0] + (now - state.last_time[1])
        state.pending, state.pending_root, state.time, state.closed = set(), False, None, False
        try:
            joints = humanoid_joints(state.bones, state.root, state.scale)
        except MissingBones as exc:
            return [Rejected("arity", f"VMC frame {exc}")]
        if not np.isfinite(joints).all():
            return [Rejected("non_finite", "VMC frame: NaN or Inf in the joints")]
        if np.abs(joints).max() > MAX_COORD_M:
            return [Rejected("out_of_range", f"VMC frame: a joint beyond {MAX_COORD_M:g} m")]
        frame = LeadFrame(state.frames, float(t), joints.astype(np.float32), now, source)
        state.frames += 1
        return [frame]


# ---- encoding ---------------------------------------------------------------------------------
def _osc_string(text: str) -> bytes:
    raw = text.encode("ascii") + b"\x00"
    return raw + b"\x00" * (-len(raw) % 4)


_BONE_HEAD = _osc_string(BONE_ADDRESS) + _osc_string(",sfffffff")
_ROOT_HEAD = _osc_string(ROOT_ADDRESS) + _osc_string(",sfffffff")
_SEVEN = struct.Struct(">7f")
_BUNDLE_HEAD = b"#bundle\x00" + struct.pack(">Q", 1)  # time tag 1: immediately


def _transform_message(head: bytes, name: str, position, quaternion) -> bytes:
    return head + _osc_string(name) + _SEVEN.pack(*position, *quaternion)


def encode_frame(names: Iterable[str], positions: np.ndarray, quaternions: np.ndarray, t: float) -> bytes:
    """One VMC frame as a bundle: Root/Pos ("root" at the origin), Bone/Pos per bone, T, OK 1.

    positions (B, 3) local, metres; quaternions (B, 4) as (x, y, z, w); both in Unity's frame.
    """
    messages = [_transform_message(_ROOT_HEAD, "root", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))]
    pos = np.asarray(positions, dtype=np.float64).tolist()
    quat = np.asarray(quaternions, dtype=np.float64).tolist()
    for name, p, q in zip(names, pos, quat, strict=True):
        messages.append(_transform_message(_BONE_HEAD, name, p, q))
    messages.append(_osc_string(TIME_ADDRESS) + _osc_string(",f") + struct.pack(">f", float(t)))
    messages.append(_osc_string(OK_ADDRESS) + _osc_string(",i") + struct.pack(">i", 1))
    return _BUNDLE_HEAD + b"".join(struct.pack(">i", len(m)) + m for m in messages)


class VmcPose:
    """SMPL-24 frames -> VMC bones (names, local positions, quaternions), one frame or many at a time.

    The rest skeleton (bone lengths) is measured from the first REST_FRAMES frames seen (or
    given), then kept; the solver holds each limb's twist from frame to frame.
    """

    def __init__(self, rest=None) -> None:
        from dany.engine.motion.rotations import RotationSolver, rest_skeleton

        self._rest_skeleton = rest_skeleton
        self._fixed = rest is not None
        self._seen: list[np.ndarray] = []
        self.solver = None if rest is None else RotationSolver(rest, aim="observed")
        self._make = RotationSolver

    def _update_rest(self, joints: np.ndarray) -> None:
        if self._fixed:
            return
        self._seen.extend(joints[: max(0, REST_FRAMES - len(self._seen))])
        rest = self._rest_skeleton(np.asarray(self._seen))
        if self.solver is None:
            self.solver = self._make(rest, aim="observed")
        else:
            self.solver.rest = rest  # the held twists stay
        self._fixed = len(self._seen) >= REST_FRAMES

    def __call__(self, joints: np.ndarray) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Bones for joints (T, 24, 3) or (24, 3): (names, positions (T, B, 3), quaternions (T, B, 4))."""
        joints = np.asarray(joints, dtype=np.float64).reshape(-1, 24, 3)
        self._update_rest(joints)
        return humanoid_pose(self.solver(joints))


class VmcSink:
    """A PartnerSender destination that sends each partner frame as a VMC performer.

    `send_frame(index, t, pose)` is called by the sender's thread for every /partner/joints
    frame as it goes out (bridges included); the bundle's `/VMC/Ext/T` is the partner's
    time since the first frame sent (a float32 keeps its milliseconds that way).
    """

    def __init__(
        self, destinations: list[tuple[str, int]], send: Callable[[bytes], None] | None = None
    ) -> None:
        self.pose = VmcPose()
        self._t0: float | None = None
        self.frames = 0
        if send is None and not destinations:
            raise ValueError("at least one VMC destination is needed")
        self._dest = Capture(send) if send is not None else Destinations(destinations)

    @property
    def errors(self) -> int:
        """Datagrams the network refused (a receiver not up yet, a full buffer)."""
        return self._dest.errors

    def send_frame(self, index: int, t: float, pose: np.ndarray) -> None:
        """Send one partner frame (24, 3) as a VMC bundle."""
        if self._t0 is None:
            self._t0 = t
        names, pos, quat = self.pose(pose)
        dgram = encode_frame(names, pos[0], quat[0], t - self._t0)
        self.frames += 1
        self._dest.send(dgram)

    def close(self) -> None:
        self._dest.close()


def open_vmc_input(host: str, port: int):
    """A UDP socket listening for VMC performers on (host, port), as an ExtraInput for the OSC
    receiver (its own VmcDecoder); a one-line UserError when the port cannot be had."""
    from dany.engine.errors import UserError
    from dany.live.osc_in import ExtraInput

    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0][0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as exc:
        raise UserError(
            f"cannot listen for VMC on {host}:{port}: {getattr(exc, 'strerror', None) or exc}"
        ) from exc
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise UserError(f"cannot listen for VMC on {host}:{port}: {exc.strerror or exc}") from exc
    with contextlib.suppress(OSError):  # a frame of 55 bones is a few kB: room for bursts
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    return ExtraInput(sock, parse=VmcDecoder())
