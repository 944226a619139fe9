"""OSC input: `/lead/joints` frames and `/ctl/*` controls, parsed strictly, counted, queued.

The parser is a plain function from datagram bytes to typed events, so it is tested
without sockets. The receiver is a blocking python-osc UDP server on one thread whose
only work is parsing and putting events into bounded queues. The same strict pieces
(`osc_messages`, `read_header`, `parse_joints`, `parse_status`, `RawDispatcher`,
`OscServer`) read dany's own output in the viewer, so a malformed `/partner/joints` or
`/engine/status` is rejected there exactly as a malformed lead frame is here.

The payload is decoded here rather than by `pythonosc.osc_message.OscMessage`, which
zero-pads truncated floats (a cut-off datagram would pass as a frame with a wrong
coordinate), can raise UnicodeDecodeError on a bad address and logs a warning on the
root logger for every unknown type tag, which random traffic would flood.
"""

from __future__ import annotations

import collections
import contextlib
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer

from dany.engine.motion.skeleton import NUM_JOINTS
from dany.engine.runtime.controls import LIVE_KNOBS
from dany.engine.runtime.unit import UnitResult
from dany.live.addresses import DEFAULT_HOST, DEFAULT_PORT, LEAD_ADDRESS

MAX_COORD_M = 20.0  # no performer stands 20 m from the capture origin; larger means garbage
MAX_BUNDLE_DEPTH = 4  # nested bundles deeper than this are rejected, not recursed into

# Control name -> (low, high, type); values outside are clamped and the clamp is counted.
# Why a message was rejected; every rejected message is counted under exactly one.
REASONS = ("undecodable", "unknown_address", "arity", "types", "non_finite", "out_of_range")

_NUMERIC = {"i": "i", "h": "q", "f": "f", "d": "d"}  # OSC type tag -> struct code (big-endian)
_BOOLS = {"T": True, "F": False}  # OSC true/false: a type tag, no payload


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class LeadFrame:
    """One pose as sent (`/lead/joints`, or `/partner/joints` in the viewer): frame counter, time, joints."""

    frame: int
    time: float  # seconds on the sender's clock
    joints: np.ndarray  # (24, 3) float32, metres, y up
    arrival: float | None = None  # time.monotonic() here when the datagram was parsed
    source: tuple | None = None  # (host, port) of the sender, when known


@dataclass(frozen=True)
class Control:
    """A runtime control change; `value` is already clamped into its range."""

    name: str  # lambda | alpha | chi | steps | reset
    value: float | int | None  # None for reset
    requested: float | None = None  # the value as sent, before clamping
    clamped: bool = False


@dataclass(frozen=True)
class Rejected:
    """A message that was not turned into an event, and why."""

    reason: str  # one of REASONS
    detail: str = ""


Event = LeadFrame | Control


def _read_string(dgram: bytes, start: int) -> tuple[str, int]:
    """An OSC string (NUL-terminated, padded to 4 bytes); ValueError when malformed."""
    end = dgram.find(b"\x00", start)
    if end < 0:
        raise ValueError("unterminated string")
    stop = start + ((end - start) // 4 + 1) * 4
    if stop > len(dgram):
        raise ValueError("string padding past the end")
    return dgram[start:end].decode("ascii"), stop


def _decode_args(dgram: bytes, tags: str, offset: int) -> tuple | Rejected:
    """Arguments for `tags` (numbers, strings, T/F), requiring the payload to be exactly as long as declared."""
    if all(t in _NUMERIC for t in tags):  # the common case, a frame: one struct call
        fmt = ">" + "".join(_NUMERIC[t] for t in tags)
        if struct.calcsize(fmt) != len(dgram) - offset:
            return Rejected("undecodable", "payload length does not match the type tags")
        return struct.unpack_from(fmt, dgram, offset)
    args: list = []
    pos = offset
    for t in tags:
        if t in _NUMERIC:
            code = ">" + _NUMERIC[t]
            if pos + struct.calcsize(code) > len(dgram):
                return Rejected("undecodable", "payload length does not match the type tags")
            args.append(struct.unpack_from(code, dgram, pos)[0])
            pos += struct.calcsize(code)
        elif t == "s":
            try:
                value, pos = _read_string(dgram, pos)
            except (ValueError, UnicodeDecodeError) as exc:
                return Rejected("undecodable", f"string argument: {exc}")
            args.append(value)
        elif t in _BOOLS:
            args.append(_BOOLS[t])
        else:
            return Rejected("types", f"type tags ',{tags}'")
    if pos != len(dgram):
        return Rejected("undecodable", "payload length does not match the type tags")
    return tuple(args)


def parse_joints(
    dgram: bytes, tags: str, offset: int, arrival: float | None = None, source=None
) -> LeadFrame | Rejected:
    """A joints message's arguments (`/lead/joints`, `/partner/joints`): int frame, time, 72 floats."""
    if len(tags) != 2 + NUM_JOINTS * 3:
        return Rejected("arity", f"{len(tags)} arguments, expected {2 + NUM_JOINTS * 3}")
    if tags[0] not in "ih" or tags[1] not in "fd" or any(t not in "fd" for t in tags[2:]):
        return Rejected("types", "expected int frame, float time, 72 floats")
    args = _decode_args(dgram, tags, offset)
    if isinstance(args, Rejected):
        return args
    frame, t = args[0], args[1]
    joints = np.asarray(args[2:], dtype=np.float64)
    if not math.isfinite(t) or not np.isfinite(joints).all():
        return Rejected("non_finite", "NaN or Inf in time or joints")
    if frame < 0 or np.abs(joints).max() > MAX_COORD_M:
        return Rejected("out_of_range", f"negative frame or a coordinate beyond {MAX_COORD_M:g} m")
    return LeadFrame(int(frame), float(t), joints.astype(np.float32).reshape(NUM_JOINTS, 3), arrival, source)


def _parse_control(name: str, dgram: bytes, tags: str, offset: int) -> Control | Rejected | None:
    if any(t not in _NUMERIC for t in tags):
        return Rejected("types", f"/ctl/{name} takes numbers, got type tags ',{tags}'")
    if name == "reset":
        if len(tags) > 1:
            return Rejected("arity", f"/ctl/reset takes 0 or 1 arguments, got {len(tags)}")
        args = _decode_args(dgram, tags, offset)
        if isinstance(args, Rejected):
            return args
        # A button on a control surface sends 1 on press and 0 on release: one reset, not two.
        if args and args[0] == 0:
            return None
        return Control("reset", None)
    if len(tags) != 1:
        return Rejected("arity", f"/ctl/{name} takes 1 argument, got {len(tags)}")
    args = _decode_args(dgram, tags, offset)
    if isinstance(args, Rejected):
        return args
    requested = float(args[0])
    if not math.isfinite(requested):
        return Rejected("non_finite", f"/ctl/{name} {requested}")
    value = LIVE_KNOBS[name].clamp(requested)
    return Control(name, value, requested, value != requested)


def read_header(dgram: bytes) -> tuple[str, str, int] | Rejected:
    """An OSC message's address, type tags (without the ',') and the offset of its arguments."""
    try:
        address, offset = _read_string(dgram, 0)
        if offset == len(dgram):
            return address, "", offset
        tag_string, offset = _read_string(dgram, offset)
    except (ValueError, UnicodeDecodeError) as exc:
        return Rejected("undecodable", str(exc))
    if not tag_string.startswith(","):
        return Rejected("undecodable", "type tag string does not start with ','")
    return address, tag_string[1:], offset


STATUS_FIELDS = ("index", "aligned", "compute_ms", "lam", "dropped_inputs", "mode")
_STATUS_TAGS = ("ih", "ihTF", "ifd", "ifd", "ih", "s")  # what each field may be sent as


def parse_status(dgram: bytes, tags: str, offset: int) -> UnitResult | Rejected:
    """`/engine/status` as a UnitResult of the status fields: unit, aligned, compute ms, lambda,
    dropped inputs and (from engines that send it) mode. Later arguments, which a newer
    engine may add, are decoded and ignored."""
    if len(tags) < 5:
        return Rejected("arity", f"{len(tags)} arguments, expected at least 5")
    if any(t not in allowed for t, allowed in zip(tags, _STATUS_TAGS, strict=False)):
        return Rejected("types", "expected int unit, int aligned, float ms, float lambda, int dropped, mode")
    args = _decode_args(dgram, tags, offset)
    if isinstance(args, Rejected):
        return args
    if not math.isfinite(args[2]) or not math.isfinite(args[3]):
        return Rejected("non_finite", "NaN or Inf in compute ms or lambda")
    fields = dict(zip(STATUS_FIELDS, args, strict=False))
    fields["aligned"] = bool(fields["aligned"])
    return UnitResult(**fields)


def parse_message(dgram: bytes, arrival: float | None = None, source=None) -> Event | Rejected | None:
    """One OSC message as a LeadFrame, a Control, a Rejected, or None (a reset-button release)."""
    header = read_header(dgram)
    if isinstance(header, Rejected):
        return header
    address, tags, offset = header
    if address == LEAD_ADDRESS:
        return parse_joints(dgram, tags, offset, arrival, source)
    if address.startswith("/ctl/") and (address[5:] in LIVE_KNOBS or address[5:] == "reset"):
        return _parse_control(address[5:], dgram, tags, offset)
    return Rejected("unknown_address", address[:64])


def _bundle_elements(dgram: bytes, depth: int) -> list[bytes] | Rejected:
    # '#bundle\0', an 8-byte time tag (ignored: frames carry their own capture time), then
    # (int32 size, element) pairs.
    if depth > MAX_BUNDLE_DEPTH:
        return Rejected("undecodable", "bundles nested too deep")
    elements, pos = [], 16
    while pos < len(dgram):
        if pos + 4 > len(dgram):
            return Rejected("undecodable", "truncated bundle element size")
        (size,) = struct.unpack_from(">i", dgram, pos)
        if size <= 0 or size % 4 or pos + 4 + size > len(dgram):
            return Rejected("undecodable", "bad bundle element size")
        elements.append(dgram[pos + 4 : pos + 4 + size])
        pos += 4 + size
    return elements


def osc_messages(dgram: bytes, _depth: int = 0) -> list[bytes | Rejected]:
    """The messages of a datagram (one message, or a bundle's, nested bundles flattened)."""
    if dgram.startswith(b"#bundle\x00") and len(dgram) >= 16:
        elements = _bundle_elements(dgram, _depth)
        if isinstance(elements, Rejected):
            return [elements]
        out: list[bytes | Rejected] = []
        for element in elements:
            out.extend(osc_messages(element, _depth + 1))
        return out
    if not dgram.startswith(b"/") or len(dgram) % 4:
        return [Rejected("undecodable", "not an OSC message or bundle")]
    return [dgram]


def parse_datagram(dgram: bytes, arrival: float | None = None, source=None) -> list[Event | Rejected]:
    """Every message of a datagram (a message or a bundle) as events or rejections; never raises."""
    try:
        out: list[Event | Rejected] = []
        for message in osc_messages(dgram):
            result = message if isinstance(message, Rejected) else parse_message(message, arrival, source)
            if result is not None:
                out.append(result)
        return out
    except Exception as exc:  # the receive thread must survive any datagram
        return [Rejected("undecodable", f"{type(exc).__name__}: {exc}")]


T = TypeVar("T")


class EventQueue(Generic[T]):
    """A bounded queue that drops its oldest item when full and counts the drops."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self._items: collections.deque[T] = collections.deque()
        self._capacity = capacity
        self._cond = threading.Condition()
        self.dropped = 0

    def put(self, item: T) -> bool:
        """Add an item; False when the oldest item had to be dropped to make room."""
        with self._cond:
            room = len(self._items) < self._capacity
            if not room:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify_all()
            return room

    def drain(self) -> list[T]:
        """Take every queued item, oldest first."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the queue holds an item or timeout passes; True when it does."""
        with self._cond:
            return self._cond.wait_for(lambda: len(self._items) > 0, timeout)

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


class InputStats:
    """Counts of accepted and rejected messages and clamped controls; safe to read from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.accepted: collections.Counter[str] = collections.Counter()  # lead | control
        self.rejected: collections.Counter[str] = collections.Counter()  # by reason, REASONS
        self.clamped: collections.Counter[str] = collections.Counter()  # by control name

    def count(self, result: Event | Rejected) -> None:
        """Count one parse result."""
        with self._lock:
            if isinstance(result, Rejected):
                self.rejected[result.reason] += 1
            elif isinstance(result, LeadFrame):
                self.accepted["lead"] += 1
            else:
                self.accepted["control"] += 1
                if result.clamped:
                    self.clamped[result.name] += 1

    @property
    def total_rejected(self) -> int:
        """Messages rejected so far, all reasons together."""
        with self._lock:
            return sum(self.rejected.values())

    def snapshot(self) -> dict[str, dict[str, int]]:
        """A consistent copy of all counters."""
        with self._lock:
            return {
                "accepted": dict(self.accepted),
                "rejected": dict(self.rejected),
                "clamped": dict(self.clamped),
            }


class InputHandler:
    """Parses datagrams, counts the outcome and routes events into bounded queues."""

    def __init__(self, *, frame_capacity: int = 1024, control_capacity: int = 64, clock=time.monotonic):
        self.frames: EventQueue[LeadFrame] = EventQueue(frame_capacity)
        self.controls: EventQueue[Control] = EventQueue(control_capacity)
        self.stats = InputStats()
        self._clock = clock

    def handle(self, dgram: bytes, source=None) -> None:
        """Handle one datagram; never raises."""
        arrival = self._clock()
        for result in parse_datagram(dgram, arrival, source):
            self.stats.count(result)
            if isinstance(result, LeadFrame):
                self.frames.put(result)
            elif isinstance(result, Control):
                self.controls.put(result)


class RawDispatcher(Dispatcher):
    """A dispatcher that hands the whole datagram to one handler instead of routing by address."""

    def __init__(self, handle: Callable[[bytes, tuple], None]) -> None:
        # strict_timing=False: never sleep on a bundle's future time tag inside the receive thread.
        super().__init__(strict_timing=False)
        self._handle = handle

    def call_handlers_for_packet(self, data: bytes, client_address) -> list:
        self._handle(data, client_address)
        return []


class OscServer(BlockingOSCUDPServer):
    """A UDP server that gives every datagram to a RawDispatcher and never prints a traceback."""

    def verify_request(self, request, client_address) -> bool:
        # Let every datagram reach the handler so malformed ones are counted, not silently lost.
        return True

    def handle_error(self, request, client_address) -> None:
        # The handlers never raise; keep socketserver from printing a traceback if one did.
        pass


class OscReceiver:
    """`/lead/joints` and `/ctl/*` over UDP on its own thread, into `frames` and `controls` queues."""

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        frame_capacity: int = 1024,
        control_capacity: int = 64,
    ) -> None:
        self.handler = InputHandler(frame_capacity=frame_capacity, control_capacity=control_capacity)
        try:
            self._server = OscServer((host, port), RawDispatcher(self.handler.handle))
        except OSError as exc:
            from dany.engine.errors import UserError

            raise UserError(f"cannot listen for OSC on {host}:{port}: {exc.strerror or exc}") from exc
        # A larger kernel buffer absorbs bursts (a rig flushing its queue) while the thread is busy.
        with contextlib.suppress(OSError):
            self._server.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._thread: threading.Thread | None = None

    @property
    def frames(self) -> EventQueue[LeadFrame]:
        """Lead frames in arrival order."""
        return self.handler.frames

    @property
    def controls(self) -> EventQueue[Control]:
        """Control events in arrival order."""
        return self.handler.controls

    @property
    def stats(self) -> InputStats:
        """Accepted/rejected/clamped counters."""
        return self.handler.stats

    @property
    def address(self) -> tuple[str, int]:
        """The (host, port) actually bound (useful with port 0)."""
        host, port = self._server.server_address[:2]
        return str(host), int(port)

    def start(self) -> OscReceiver:
        """Start the receive thread."""
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, name="osc-in", daemon=True
            )
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and release the port."""
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join()
            self._thread = None
        self._server.server_close()

    def __enter__(self) -> OscReceiver:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
