"""OSC input: `/lead/joints` frames, `/ctl/*` controls and `/music/beat` beats, parsed strictly,
counted, queued.

The parser is a plain function from datagram bytes to typed events, so it is tested
without sockets. The receiver is one thread reading a UDP socket whose only work is
checking the source, parsing and putting events into bounded queues. The same strict
pieces (`osc_messages`, `read_header`, `parse_joints`, `parse_status`, `RawDispatcher`,
`OscServer`) read dany's own output in the viewer, so a malformed `/partner/joints` or
`/engine/status` is rejected there exactly as a malformed lead frame is here.

The lead belongs to one sender (`SenderLock`): the first address that sends frames, until
it has been silent for a second or a `/ctl/reset` releases it; frames from any other
address are counted and not used. Every source has its own budgets (`InputLimits`, token
buckets), so a flood takes no more than its share; an optional allow-list admits only
the named hosts. Every datagram or message not used is counted under one reason.

The payload is decoded here rather than by `pythonosc.osc_message.OscMessage`, which
zero-pads truncated floats (a cut-off datagram would pass as a frame with a wrong
coordinate), can raise UnicodeDecodeError on a bad address and logs a warning on the
root logger for every unknown type tag, which random traffic would flood.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import os
import select
import socket
import struct
import sys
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
from dany.live.addresses import BEAT_ADDRESS, DEFAULT_HOST, DEFAULT_PORT, LEAD_ADDRESS

MAX_COORD_M = 20.0  # no performer stands 20 m from the capture origin; larger means garbage
MAX_BUNDLE_DEPTH = 4  # nested bundles deeper than this are rejected, not recursed into

# Control name -> (low, high, type); values outside are clamped and the clamp is counted.
# Why a message was rejected; every rejected message is counted under exactly one.
REASONS = ("undecodable", "unknown_address", "arity", "types", "non_finite", "out_of_range")

_NUMERIC = {"i": "i", "h": "q", "f": "f", "d": "d"}  # OSC type tag -> struct code (big-endian)
NUMBER_TAGS = frozenset(_NUMERIC)  # the type tags every parser accepts as a number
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

    name: str  # lambda | alpha | chi | steps | reset | forecast
    value: float | int | bool | None  # None for reset; on or off for forecast
    requested: float | None = None  # the value as sent, before clamping
    clamped: bool = False


@dataclass(frozen=True)
class Beat:
    """A beat of the music, now (`/music/beat`): from a DJ program, a beat clock or a tap."""

    arrival: float | None = None  # time.monotonic() here when the datagram was parsed


@dataclass(frozen=True)
class Rejected:
    """A message that was not turned into an event, and why."""

    reason: str  # one of REASONS
    detail: str = ""


Event = LeadFrame | Control | Beat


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


SWITCHES = ("reset", "forecast")  # /ctl/<name> besides the knobs: start over; make units ahead or not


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
    requested = first_number(dgram, tags, offset, f"/ctl/{name}")
    if isinstance(requested, Rejected):
        return requested
    if name == "forecast":  # 1: each unit made a unit ahead; 0: lagged
        return Control("forecast", requested != 0, requested)
    value = LIVE_KNOBS[name].clamp(requested)
    return Control(name, value, requested, value != requested)


def first_number(dgram: bytes, tags: str, offset: int, what: str) -> float | Rejected:
    """The first argument of a message whose arguments are all numbers, as a finite float."""
    if not tags:
        return Rejected("arity", f"{what}: no argument")
    if any(t not in NUMBER_TAGS for t in tags):
        return Rejected("types", f"{what}: expected numbers, got ',{tags}'")
    args = _decode_args(dgram, tags, offset)
    if isinstance(args, Rejected):
        return args
    value = float(args[0])
    if not math.isfinite(value):
        return Rejected("non_finite", f"{what} {value}")
    return value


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


STATUS_FIELDS = (
    "index",
    "aligned",
    "compute_ms",
    "lam",
    "dropped_inputs",
    "mode",
    "tempo_bpm",
    "forecast",
    "forecast_error_mm",
    "guidance",
)
# what each field may be sent as
_STATUS_TAGS = ("ih", "ihTF", "ifd", "ifd", "ih", "s", "ifd", "ihTF", "ifd", "s")


def parse_status(dgram: bytes, tags: str, offset: int) -> UnitResult | Rejected:
    """`/engine/status` as a UnitResult of the status fields: unit, aligned, compute ms, lambda,
    dropped inputs and (from engines that send them) mode, tempo (0: none), forecast, forecast
    error (0: none) and guidance. Later arguments, which a newer engine may add, are decoded and
    ignored."""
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
    if "forecast" in fields:
        fields["forecast"] = bool(fields["forecast"])
    if "forecast_error_mm" in fields:
        error = float(fields["forecast_error_mm"])
        fields["forecast_error_mm"] = error if math.isfinite(error) and error > 0 else math.nan
    if "tempo_bpm" in fields:
        tempo = float(fields["tempo_bpm"])
        fields["tempo_bpm"] = tempo if math.isfinite(tempo) and tempo > 0 else math.nan
    return UnitResult(**fields)


def parse_message(dgram: bytes, arrival: float | None = None, source=None) -> Event | Rejected | None:
    """One OSC message as a LeadFrame, a Control, a Beat, a Rejected, or None (a button's release)."""
    header = read_header(dgram)
    if isinstance(header, Rejected):
        return header
    address, tags, offset = header
    if address == LEAD_ADDRESS:
        return parse_joints(dgram, tags, offset, arrival, source)
    if address.startswith("/ctl/") and (address[5:] in LIVE_KNOBS or address[5:] in SWITCHES):
        return _parse_control(address[5:], dgram, tags, offset)
    if address == BEAT_ADDRESS:
        return _parse_beat(dgram, tags, offset, arrival)
    return Rejected("unknown_address", address[:64])


def _parse_beat(dgram: bytes, tags: str, offset: int, arrival: float | None) -> Beat | Rejected | None:
    """`/music/beat` with no argument, or one number: a beat counter (from 1, as programs count bars'
    beats; unused), or a button's 1 on press and 0 on release, which is no beat (None)."""
    if len(tags) > 1:
        return Rejected("arity", f"{BEAT_ADDRESS} takes 0 or 1 arguments, got {len(tags)}")
    if tags:
        number = first_number(dgram, tags, offset, BEAT_ADDRESS)
        if isinstance(number, Rejected):
            return number
        if number == 0:
            return None
    return Beat(arrival)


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
_MISSING = object()

log = logging.getLogger("dany.live")

# Why a message that parsed (or a datagram, before parsing) was not used; each is counted under one.
# "queue_full" and "kernel" are read from the frame queue and the sockets when counters are read.
DROP_REASONS = ("not_allowed", "other_sender", "rate_limited", "reset_limited", "queue_full", "kernel")
HOP_S, HOP_RATE = 0.25, 240.0  # a hop continues the owner within 0.25 s, counting at most 240/s
SAY_EVERY_S = 5.0  # the least time between two stderr lines on one topic (clamps, floods, senders)
RECV_BUFFER = 65536  # a UDP datagram carries at most 65507 bytes: every one is read whole


@dataclass(frozen=True)
class InputLimits:
    """What one sender may take (token buckets per source address) and when the lead may change hands.

    A source over its budget loses the excess, counted as "rate_limited"; the budgets are
    far above what a rig or a control surface sends, so only a flood meets them.
    """

    datagram_rate: float = 2000.0  # datagrams/s per source, before parsing (a bundle is one)
    datagram_burst: float = 2000.0
    crowd_rate: float = 5000.0  # datagrams/s of all sources other than the lead, together
    crowd_burst: float = 5000.0
    lead_rate: float = 480.0  # /lead/joints frames/s per source: 2x a 240 Hz rig, 4x a 120 Hz one
    lead_burst: float = 480.0  # one second of such frames at once (a rig flushing its queue)
    control_rate: float = 100.0  # /ctl/* messages/s per source (a fader sends ~60)
    control_burst: float = 200.0
    reset_interval_s: float = 1.0  # at most one /ctl/reset per this long; the others are counted
    takeover_s: float = 1.0  # another address becomes the lead once the lead is silent this long
    reset_takeover_s: float = 0.25  # ... or this long, within takeover_s after a /ctl/reset
    max_sources: int = 256  # sources with their own buckets; beyond, new ones share one
    # While the lead has its own socket (OscReceiver, Linux), the shared socket is read at most
    # this fast: a flood then costs the engine thread little, and the kernel drops (and counts) the rest.
    shared_read_rate: float = 20000.0

    @classmethod
    def none(cls) -> InputLimits:
        """No rate limits and no reset interval (offline parsing of recorded datagrams, tests)."""
        inf = math.inf
        rates = ("datagram", "crowd", "lead", "control")
        budgets = {f"{r}_{k}": inf for r in rates for k in ("rate", "burst")}
        return cls(**budgets, reset_interval_s=0.0, shared_read_rate=inf)


class TokenBucket:
    """`rate` tokens a second, at most `burst` saved up; `take` spends one or says there is none."""

    __slots__ = ("rate", "burst", "tokens", "stamp")

    def __init__(self, rate: float, burst: float, now: float) -> None:
        self.rate, self.burst, self.tokens, self.stamp = rate, burst, burst, now

    def ready(self, now: float) -> bool:
        """Whether a token is there (nothing is spent)."""
        return self.rate == math.inf or self.tokens + max(now - self.stamp, 0.0) * self.rate >= 1.0

    def take(self, now: float, n: float = 1.0) -> bool:
        if self.rate == math.inf:
            return True
        tokens = min(self.burst, self.tokens + max(now - self.stamp, 0.0) * self.rate)
        self.stamp = now
        ok = tokens >= n
        self.tokens = tokens - n if ok else tokens
        return ok


class _Peer:
    """One source address's budgets."""

    __slots__ = ("datagrams", "frames", "controls", "seen")

    def __init__(self, limits: InputLimits, now: float) -> None:
        self.datagrams = TokenBucket(limits.datagram_rate, limits.datagram_burst, now)
        self.frames = TokenBucket(limits.lead_rate, limits.lead_burst, now)
        self.controls = TokenBucket(limits.control_rate, limits.control_burst, now)
        self.seen = now


def source_key(source) -> tuple | None:
    """A socket address as (host, port): IPv6 flow/scope dropped, IPv4-mapped IPv6 as plain IPv4."""
    if source is None:
        return None
    host, port = str(source[0]), int(source[1])
    if host.startswith("::ffff:") and "." in host:
        host = host[7:]
    return host, port


def source_text(source) -> str:
    if source is None:
        return "(unknown)"
    host, port = source
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def resolve_allow(hosts: str | list[str] | None) -> frozenset[str] | None:
    """'HOST[,HOST...]' as the set of IP addresses those hosts have; ValueError naming a bad one."""
    if hosts is None:
        return None
    items = [h.strip().strip("[]") for h in (hosts.split(",") if isinstance(hosts, str) else hosts)]
    items = [h for h in items if h]
    if not items:
        raise ValueError("expected HOST[,HOST...]")
    out: set[str] = set()
    for host in items:
        try:
            infos = socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM)
        except (socket.gaierror, UnicodeError) as exc:
            raise ValueError(f"{host!r}: cannot resolve host") from exc
        for info in infos:
            address = source_key((info[4][0], 0))
            out.add(address[0])
    return frozenset(out)


class _Say:
    """One-line warnings on stderr (the 'dany.live' logger), at most one per topic every SAY_EVERY_S."""

    def __init__(self) -> None:
        self._last: dict[tuple, float] = {}
        self._held: collections.Counter[tuple] = collections.Counter()

    def __call__(self, topic: tuple, now: float, text: Callable[[], str]) -> None:
        """Say text() unless this topic was said less than SAY_EVERY_S ago (text is built only if said)."""
        last = self._last.get(topic)
        if last is not None and now - last < SAY_EVERY_S:
            self._held[topic] += 1
            return
        held = self._held.pop(topic, 0)
        self._last[topic] = now
        if len(self._last) > 1024:  # topics keyed by address: keep the table small
            self._last = {topic: now}
            self._held.clear()
        log.warning("%s%s", text(), f" ({held} more like it since)" if held else "")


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


class BeatBox:
    """Beats heard (their arrival times, time.monotonic()) waiting for the engine thread, and when the
    newest came. Bounded: a flood keeps only the newest `capacity`."""

    def __init__(self, capacity: int = 64) -> None:
        self._times: collections.deque[float] = collections.deque(maxlen=capacity)
        self._lock = threading.Lock()
        self.last: float = -math.inf  # arrival of the newest beat ever put

    def put(self, arrival: float) -> None:
        with self._lock:
            self._times.append(arrival)
            self.last = max(self.last, arrival)

    def drain(self) -> list[float]:
        """Take the beats heard since the last drain, oldest first."""
        with self._lock:
            out = list(self._times)
            self._times.clear()
        return out


class ControlBox:
    """Controls waiting for the engine: the latest value per knob and whether a reset is pending.

    A newer value of a knob replaces the one not yet taken (counted as superseded, not as
    lost: the knob ends where it was last put), so the engine applies at most one change per
    knob per pass, and the box can never overflow.
    """

    def __init__(self) -> None:
        self._latest: dict[str, Control] = {}
        self._cond = threading.Condition()
        self.superseded = 0

    def put(self, control: Control) -> bool:
        """Keep a control; False when it replaced a value of the same knob not yet taken."""
        with self._cond:
            fresh = control.name not in self._latest
            if not fresh:
                self.superseded += 1
                del self._latest[control.name]  # re-inserted last: the drain order is the order of latest use
            self._latest[control.name] = control
            self._cond.notify_all()
            return fresh

    def drain(self) -> list[Control]:
        """Take the pending controls: a reset first, then one per knob."""
        with self._cond:
            items, self._latest = self._latest, {}
        reset = [items.pop("reset")] if "reset" in items else []
        return reset + list(items.values())

    def wait(self, timeout: float | None = None) -> bool:
        """Block until a control is pending or timeout passes; True when one is."""
        with self._cond:
            return self._cond.wait_for(lambda: len(self._latest) > 0, timeout)

    def __len__(self) -> int:
        with self._cond:
            return len(self._latest)


class InputStats:
    """Counts of accepted, rejected, dropped and clamped messages; safe to read from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.accepted: collections.Counter[str] = collections.Counter()  # lead | control
        self.rejected: collections.Counter[str] = collections.Counter()  # by reason, REASONS
        self.dropped: collections.Counter[str] = collections.Counter()  # by reason, DROP_REASONS
        self.clamped: collections.Counter[str] = collections.Counter()  # by control name
        self._read: dict[str, Callable[[], int]] = {}  # drop counts kept elsewhere (queues, sockets)

    def count(self, result: Event | Rejected) -> None:
        """Count one parse result."""
        with self._lock:
            if isinstance(result, Rejected):
                self.rejected[result.reason] += 1
            elif isinstance(result, LeadFrame):
                self.accepted["lead"] += 1
            elif isinstance(result, Beat):
                self.accepted["beat"] += 1
            else:
                self.accepted["control"] += 1
                if result.clamped:
                    self.clamped[result.name] += 1

    def drop(self, reason: str, n: int = 1) -> None:
        """Count n messages (or datagrams) not used, under one of DROP_REASONS."""
        with self._lock:
            self.dropped[reason] += n

    def read_drops(self, reason: str, read: Callable[[], int]) -> None:
        """Report what `read()` returns (a count kept elsewhere) as drops under `reason`."""
        self._read[reason] = read

    def _kept_elsewhere(self) -> dict[str, int]:
        """The counts of read_drops, read without holding the lock (one reads /proc)."""
        out: dict[str, int] = {}
        for reason, read in list(self._read.items()):
            try:
                n = int(read())
            except Exception:  # a counter that cannot be read is not worth a failure
                n = 0
            if n:
                out[reason] = n
        return out

    def _dropped(self, elsewhere: dict[str, int]) -> dict[str, int]:
        out = dict(self.dropped)
        for reason, n in elsewhere.items():
            out[reason] = out.get(reason, 0) + n
        return out

    @property
    def total_rejected(self) -> int:
        """Messages rejected by the parser so far, all reasons together."""
        with self._lock:
            return sum(self.rejected.values())

    @property
    def total_dropped(self) -> int:
        """Everything the input side did not use: rejected by the parser plus every drop reason."""
        elsewhere = self._kept_elsewhere()
        with self._lock:
            return sum(self.rejected.values()) + sum(self._dropped(elsewhere).values())

    def snapshot(self) -> dict[str, dict[str, int]]:
        """A consistent copy of all counters."""
        elsewhere = self._kept_elsewhere()
        with self._lock:
            return {
                "accepted": dict(self.accepted),
                "rejected": dict(self.rejected),
                "dropped": self._dropped(elsewhere),
                "clamped": dict(self.clamped),
            }


class SenderLock:
    """The address the lead comes from: the first sender's, until it has been silent for
    `takeover_s`, then the next sender's. A /ctl/reset shortens that silence to `reset_s`
    for the next `takeover_s`: a rig that was stopped or restarted on another port is
    replaced at once, but a lead that is streaming cannot be taken by a reset.

    A sender that opens a new socket for every message (a new port each time, as some OSC
    libraries do when given a fresh address per send) is followed from port to port: a frame
    from the owner's host that continues the owner's (a later counter and clock), when the
    owner's port has sent just one frame, moves the lock (a "hop", not a change of sender).
    """

    def __init__(self, takeover_s: float = 1.0, reset_s: float = 0.25) -> None:
        self.takeover_s = takeover_s
        self.reset_s = reset_s
        self._reset_at = -math.inf
        self.owner: tuple | None = None
        self.held = False
        self.last = -math.inf  # arrival of the owner's newest frame
        self.changes = 0  # times the lead moved to another sender
        self.hops = 0  # times it followed the same sender to another port
        self.hopping = False  # the owner came by a hop: it changes port with every message
        self.generation = 0  # increases whenever owner or held changes
        self._frames = 0  # frames from the owner's current port
        self._newest: tuple | None = None  # (counter, clock, pelvis) of the owner's newest frame

    def admit(self, source, now: float, frame: LeadFrame | None = None) -> bool:
        """Whether a lead frame from `source` arriving `now` is the lead's."""
        stamp = None if frame is None else (frame.frame, frame.time, frame.joints[0])
        if self.held and source == self.owner:
            self.last, self._newest = now, stamp
            self._frames += 1
            return True
        silence = self.reset_s if now - self._reset_at <= self.takeover_s else self.takeover_s
        if self.held and now - self.last <= silence:
            if not self._hop(source, stamp):
                return False
            self.hops += 1
            self.hopping = True
        else:
            if self.owner is not None and source != self.owner:
                self.changes += 1
            self.hopping = False
        self.owner, self.held, self.last, self._frames, self._newest = source, True, now, 1, stamp
        self.generation += 1
        return True

    def _hop(self, source, stamp) -> bool:
        owner, newest = self.owner, self._newest
        if self._frames != 1 or source is None or owner is None or source[0] != owner[0]:
            return False
        if stamp is None or newest is None:
            return False
        # It must continue the owner's frame as the next frame of one rig would: a little later
        # on the counter and the clock, the body where it was.
        dt = stamp[1] - newest[1]
        if not (0 < dt <= HOP_S and 0 < stamp[0] - newest[0] <= 8 + HOP_RATE * dt):
            return False
        return float(np.linalg.norm(stamp[2] - newest[2])) <= 0.5 + 10.0 * dt

    def release(self, now: float) -> None:
        """On /ctl/reset: for the next takeover_s, another sender may take the lead once the
        lead has been silent for reset_s."""
        self._reset_at = now


class InputHandler:
    """Checks each datagram's source, parses it, counts the outcome and routes events on.

    Order: the allow-list, the source's datagram budget (before any parsing), the parser,
    then for a lead frame the sender lock and the source's frame budget, for a control the
    source's control budget and the reset interval. Lead frames go into a bounded queue
    (oldest dropped when full), controls into a ControlBox (the latest value per knob).
    """

    def __init__(
        self,
        *,
        frame_capacity: int = 1024,
        limits: InputLimits | None = None,
        allow: frozenset[str] | None = None,
        clock=time.monotonic,
    ):
        self.limits = limits if limits is not None else InputLimits()
        self.allow = allow
        self.frames: EventQueue[LeadFrame] = EventQueue(frame_capacity)
        self.controls = ControlBox()
        self.beats = BeatBox()
        self.stats = InputStats()
        self.stats.read_drops("queue_full", lambda: self.frames.dropped)
        self.lock = SenderLock(self.limits.takeover_s, self.limits.reset_takeover_s)
        self._clock = clock
        self._peers: dict[tuple | None, _Peer] = {}
        self._keys: dict = {}  # raw socket address -> source_key
        self._crowd = TokenBucket(self.limits.crowd_rate, self.limits.crowd_burst, clock())
        self._shared: _Peer | None = None  # the budget of sources beyond max_sources
        self._last_reset = -math.inf
        self._say = _Say()
        # The parser of the OSC port's datagrams (an --osc-map decoder puts itself in front of it).
        self.parse: Callable[..., list] = parse_datagram

    def _peer(self, src, now: float) -> _Peer:
        peer = self._peers.get(src)
        if peer is None:
            if len(self._peers) >= self.limits.max_sources:
                self._peers = {k: p for k, p in self._peers.items() if now - p.seen < 10.0}
            if len(self._peers) >= self.limits.max_sources:
                if self._shared is None:
                    self._shared = _Peer(self.limits, now)
                return self._shared
            peer = self._peers[src] = _Peer(self.limits, now)
        peer.seen = now
        return peer

    def handle(self, dgram: bytes, source=None) -> None:
        """Handle one datagram from `source` ((host, port) or None); never raises."""
        now = self._clock()
        admitted = self.admit(source, now)
        if admitted is not None:
            self.handle_admitted(dgram, admitted, now)

    def admit(self, source, now: float, trusted: bool = False) -> tuple | None:
        """The checks made before a datagram is even copied: the allow-list (unless trusted: a feed
        inside this process) and the source's datagram budget. (source key, its budgets) to pass to
        handle_admitted, or None (counted)."""
        src = self._keys.get(source, _MISSING) if source is not None else None
        if src is _MISSING:
            if len(self._keys) > 4096:
                self._keys.clear()
            src = self._keys[source] = source_key(source)
        if self.allow is not None and not trusted and (src is None or src[0] not in self.allow):
            self.stats.drop("not_allowed")
            self._say(
                ("allow", src), now, lambda: f"ignoring OSC from {source_text(src)}: not in the allow-list"
            )
            return None
        peer = self._peer(src, now)
        lead = self.lock.held and src == self.lock.owner
        if not peer.datagrams.take(now) or not (lead or self._crowd.take(now)):
            self.stats.drop("rate_limited")
            self._say(
                ("flood", src), now, lambda: f"rate-limiting {source_text(src)}: too many datagrams, dropped"
            )
            return None
        return src, peer

    def handle_admitted(self, dgram: bytes, admitted: tuple, now: float, parse=None) -> None:
        """Parse an admitted datagram (with `parse`, default `self.parse`) and route what it holds."""
        src, peer = admitted
        for result in (parse or self.parse)(dgram, now, src):
            if isinstance(result, Rejected):
                self.stats.count(result)
            elif isinstance(result, LeadFrame):
                self._lead(result, src, peer, now)
            elif isinstance(result, Beat):
                self._beat(result, src, peer, now)
            else:
                self._control(result, src, peer, now)

    def _lead(self, frame: LeadFrame, src, peer: _Peer, now: float) -> None:
        previous, changes = self.lock.owner, self.lock.changes
        if not self.lock.admit(src, now, frame):
            self.stats.drop("other_sender")
            self._say(
                ("other", src),
                now,
                lambda: (
                    f"ignoring /lead/joints from {source_text(src)}: the lead is {source_text(previous)} "
                    f"(another takes over after {self.lock.takeover_s:g} s of silence, "
                    f"{self.lock.reset_s:g} s after a /ctl/reset)"
                ),
            )
            return
        if self.lock.changes != changes:
            log.warning("the lead is now %s (was %s)", source_text(src), source_text(previous))
        if not self._within(peer.frames, src, now, "lead frames"):
            return
        self.stats.count(frame)
        self.frames.put(frame)

    def _within(self, bucket: TokenBucket, src, now: float, what: str) -> bool:
        """Whether a message fits the source's budget `bucket`; if not it is counted and said."""
        if bucket.take(now):
            return True
        self.stats.drop("rate_limited")
        self._say(("flood", src), now, lambda: f"rate-limiting {source_text(src)}: too many {what}, dropped")
        return False

    def _beat(self, beat: Beat, src, peer: _Peer, now: float) -> None:
        if not self._within(peer.controls, src, now, f"{BEAT_ADDRESS} messages"):  # on the /ctl budget
            return
        self.stats.count(beat)
        self.beats.put(now if beat.arrival is None else beat.arrival)

    def _control(self, control: Control, src, peer: _Peer, now: float) -> None:
        if not self._within(peer.controls, src, now, "/ctl messages"):
            return
        if control.name == "reset":
            if now - self._last_reset < self.limits.reset_interval_s:
                self.stats.drop("reset_limited")
                self._say(
                    ("reset",),
                    now,
                    lambda: f"ignoring /ctl/reset: at most one per {self.limits.reset_interval_s:g} s",
                )
                return
            self._last_reset = now
            self.lock.release(now)
        self.stats.count(control)
        if control.clamped:
            knob = LIVE_KNOBS[control.name]
            self._say(
                ("clamp", control.name),
                now,
                lambda: (
                    f"/ctl/{control.name} {control.requested:g} is outside {knob.range_text}: "
                    f"clamped to {control.value:g}"
                ),
            )
        self.controls.put(control)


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

    max_packet_size = RECV_BUFFER  # socketserver's default, 8192, would cut a large bundle

    def verify_request(self, request, client_address) -> bool:
        # Let every datagram reach the handler so malformed ones are counted, not silently lost.
        return True

    def handle_error(self, request, client_address) -> None:
        # The handlers never raise; keep socketserver from printing a traceback if one did.
        pass


def _kernel_drops(socks: list[socket.socket]) -> int:
    """Datagrams the kernel dropped because a socket's buffer was full (Linux; 0 elsewhere)."""
    inodes = set()
    for s in socks:
        with contextlib.suppress(OSError, ValueError):
            inodes.add(str(os.fstat(s.fileno()).st_ino))
    total = 0
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(table) as f:
                next(f, None)
                for line in f:
                    fields = line.split()
                    if len(fields) >= 13 and fields[9] in inodes:
                        total += int(fields[-1])
        except (OSError, ValueError):
            continue
    return total


@dataclass
class ExtraInput:
    """Another socket the receiver reads beside its OSC port, through the same InputHandler.

    parse: its datagrams' parser, `parse_datagram`'s signature (default: the handler's);
    source: a fixed source every datagram counts as from (a feed inside this process);
    trusted: not subject to the allow-list (such a feed). A VMC port (live/vmc.py) and the
    webcam's feed (live/webcam.py) are ExtraInputs.
    """

    sock: socket.socket
    parse: Callable[..., list] | None = None
    source: tuple | None = None
    trusted: bool = False


class OscReceiver:
    """`/lead/joints` and `/ctl/*` over UDP on its own thread, into `frames` and `controls`.

    One socket listens on (host, port). On Linux, once the lead's address is known, a second
    socket on the same port is connected to it: the kernel then queues the lead's datagrams
    apart from everyone else's, so a flood from other addresses can fill only its own
    buffer, and the thread reads the lead's first. Everything read from either socket goes
    through the same InputHandler, so the second socket changes no rule, only who waits.
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        frame_capacity: int = 1024,
        limits: InputLimits | None = None,
        allow: frozenset[str] | None = None,
        lane: bool = True,
        clock=time.monotonic,
    ) -> None:
        self.handler = InputHandler(frame_capacity=frame_capacity, limits=limits, allow=allow, clock=clock)
        self._clock = clock
        try:
            family = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0][0]
            self._sock = socket.socket(family, socket.SOCK_DGRAM)
        except (OSError, UnicodeError) as exc:
            self._fail(host, port, exc)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            self._fail(host, port, exc)
        self._sock.setblocking(False)
        # A larger kernel buffer absorbs bursts (a rig flushing its queue) while the thread is busy.
        with contextlib.suppress(OSError):
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._use_lane = lane and sys.platform.startswith("linux") and hasattr(socket, "SO_REUSEPORT")
        self._lane: socket.socket | None = None
        self._lane_peer = None  # the raw address the lane is connected to
        self._lane_gen = -1
        self._closed_drops = 0  # kernel drops of lanes already closed
        self.lanes = 0  # lanes opened so far
        self._kernel_read = (-math.inf, 0)  # (when, count) of the last look at the kernel's drops
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._extra: list[ExtraInput] = []  # other sockets read by the same thread (add_input)
        self.handler.stats.read_drops("kernel", self._kernel)

    @staticmethod
    def _fail(host: str, port: int, exc: BaseException):
        from dany.engine.errors import UserError

        reason = getattr(exc, "strerror", None) or exc
        raise UserError(f"cannot listen for OSC on {host}:{port}: {reason}") from exc

    @property
    def frames(self) -> EventQueue[LeadFrame]:
        """Lead frames in arrival order."""
        return self.handler.frames

    @property
    def controls(self) -> ControlBox:
        """Pending controls, the latest per knob."""
        return self.handler.controls

    @property
    def stats(self) -> InputStats:
        """Accepted/rejected/dropped/clamped counters."""
        return self.handler.stats

    @property
    def address(self) -> tuple[str, int]:
        """The (host, port) actually bound (useful with port 0)."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def lane_active(self) -> bool:
        """True while the lead has its own socket."""
        return self._lane is not None

    def _kernel(self) -> int:
        """Kernel drops so far, read at most every 0.25 s (a unit and a status line both ask)."""
        now = time.monotonic()
        if self._sock.fileno() >= 0 and now - self._kernel_read[0] >= 0.25:
            socks = [self._sock] + ([self._lane] if self._lane is not None else [])
            self._kernel_read = (now, self._closed_drops + _kernel_drops(socks))
        return self._kernel_read[1]

    def start(self) -> OscReceiver:
        """Start the receive thread."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._serve, name="osc-in", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and release the port."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        for extra in self._extra:
            extra.sock.close()
        self._close_lane()
        if self._sock.fileno() >= 0:
            self._drain(self._sock)  # what arrived before the end is handled, not lost
            self._closed_drops += _kernel_drops([self._sock])  # the count outlives the socket
            self._sock.close()
        self._kernel_read = (math.inf, self._closed_drops)

    def __enter__(self) -> OscReceiver:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def add_input(self, extra: ExtraInput) -> None:
        """Read another socket too (before `start`); the receiver closes it."""
        extra.sock.setblocking(False)
        self._extra.append(extra)

    # ---- the receive thread -----------------------------------------------------------------
    def _serve(self) -> None:
        buf = bytearray(RECV_BUFFER)
        view = memoryview(buf)
        rate = self.handler.limits.shared_read_rate
        shared = TokenBucket(rate, max(rate * 0.02, 64.0), self._clock())
        while not self._stop.is_set():
            lane = self._lane
            # With the lead on its own socket, the shared one waits while its read budget is spent.
            throttled = lane is not None and not shared.ready(self._clock())
            socks = [self._sock] if lane is None else [lane] if throttled else [lane, self._sock]
            socks += [extra.sock for extra in self._extra]
            try:
                ready, _, _ = select.select(socks, [], [], 0.005 if throttled else 0.05)
            except (OSError, ValueError):  # a socket closed under us: only at shutdown
                if self._stop.is_set():
                    return
                continue
            if lane is not None and lane in ready:
                self._read(lane, buf, view, 256)
            if self._sock in ready:
                # Between two batches of everyone else's datagrams, the lead's are read first.
                self._read(self._sock, buf, view, 64, shared if self._lane is not None else None)
            for extra in self._extra:
                if extra.sock in ready:
                    self._read(extra.sock, buf, view, 64, extra=extra)

    def _read(
        self, sock: socket.socket, buf: bytearray, view: memoryview, batch: int, budget=None, extra=None
    ) -> None:
        handler, clock = self.handler, self._clock
        for _ in range(batch):
            if budget is not None and not budget.take(clock()):
                return
            try:
                n, source = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error queued on the connected socket
                return
            now = clock()
            if extra is not None and extra.source is not None:
                source = extra.source
            trusted = extra is not None and extra.trusted
            admitted = handler.admit(source, now, trusted)  # a flood is dropped before it is even copied
            if admitted is None:
                continue
            handler.handle_admitted(bytes(view[:n]), admitted, now, None if extra is None else extra.parse)
            if handler.lock.generation != self._lane_gen:
                if extra is None:
                    self._follow_lead(source)
                else:  # the lead is on another socket: the OSC port's socket for the lead has no use
                    self._lane_gen = handler.lock.generation
                    self._close_lane()

    def _follow_lead(self, source) -> None:
        """The lock changed hands (or was released): give the lead its own socket, or none."""
        lock = self.handler.lock
        self._lane_gen = lock.generation
        if not self._use_lane:
            return
        if not lock.held or lock.hopping:  # a sender on a new port each message gets no socket of its own
            self._close_lane()
            return
        if self._lane is not None and source_key(self._lane_peer) == lock.owner:
            return
        self._close_lane()
        if source is None or source_key(source) != lock.owner:
            return
        lane = None
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            lane = socket.socket(self._sock.family, socket.SOCK_DGRAM)
            lane.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            lane.bind(self._sock.getsockname())
            lane.connect(source)
            lane.setblocking(False)
            with contextlib.suppress(OSError):
                lane.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            # Off again on both: no other program can join the port.
            lane.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 0)
            self._lane, self._lane_peer, lane = lane, source, None
            self.lanes += 1
        except OSError:
            self._use_lane = False  # not supported here: everything stays on the one socket
        finally:
            with contextlib.suppress(OSError):
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 0)
            if lane is not None:
                lane.close()

    def _drain(self, sock: socket.socket, limit: int = 8192) -> None:
        """Handle what is waiting in a socket's buffer (at most `limit` datagrams)."""
        buf = bytearray(RECV_BUFFER)
        for _ in range(limit):
            try:
                n, source = sock.recvfrom_into(buf)
            except OSError:  # BlockingIOError: nothing left
                return
            self.handler.handle(bytes(buf[:n]), source)

    def _close_lane(self) -> None:
        lane, self._lane, self._lane_peer = self._lane, None, None
        if lane is None:
            return
        self._drain(lane)  # what the old lead sent since its last read is handled, not lost
        self._closed_drops += _kernel_drops([lane])
        lane.close()
