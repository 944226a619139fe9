"""OSC output: `/partner/joints` one message per frame, paced, and `/engine/status` per unit.

The engine hands over a whole unit (8 frames) at once; `PartnerSender`'s thread spreads
it out in time so receivers see a steady stream at the model rate, never a burst of a
unit in one go. Frames are scheduled by their lead time plus a fixed offset (the
latency measured on the first frame), which paces them at the model rate in the lead's
clock, keeps latency constant when one unit is computed late (its overdue frames go out
at once, to catch up) and never sends a frame before its slot.
"""

from __future__ import annotations

import collections
import math
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
from pythonosc.osc_message_builder import OscMessageBuilder

from dany.engine.motion.skeleton import NUM_JOINTS

DEFAULT_OUT_PORT = 9011
PARTNER_ADDRESS = "/partner/joints"
STATUS_ADDRESS = "/engine/status"


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'HOST:PORT', '[IPv6]:PORT' or 'PORT' as (host, port); ValueError with a clear message."""
    item = text.strip()
    if item.startswith("["):
        host, sep, port = item[1:].partition("]:")
        if not sep:
            raise ValueError(f"{text!r}: expected [IPv6]:PORT")
    elif ":" in item:
        host, _, port = item.rpartition(":")
    else:
        host, port = default_host, item
    if not host:
        raise ValueError(f"{text!r}: missing host before ':'")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{text!r}: port must be a number from 1 to 65535")
    return host, int(port)


def parse_destinations(text: str) -> list[tuple[str, int]]:
    """'HOST:PORT[,HOST:PORT...]' as a list of (host, port); ValueError with a clear message."""
    items = [s for s in text.split(",") if s.strip()]
    if not items:
        raise ValueError(f"{text!r}: expected HOST:PORT[,HOST:PORT]")
    return [parse_address(s) for s in items]


def encode_joints(address: str, frame: int, t: float, joints: np.ndarray) -> bytes:
    """One joints message: int frame, double time, 72 floats (x, y, z per joint)."""
    flat = np.asarray(joints, dtype=np.float32).reshape(NUM_JOINTS * 3)
    builder = OscMessageBuilder(address)
    builder.add_arg(int(frame), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(float(t), OscMessageBuilder.ARG_TYPE_DOUBLE)
    for value in flat.tolist():
        builder.add_arg(value, OscMessageBuilder.ARG_TYPE_FLOAT)
    return builder.build().dgram


@dataclass(frozen=True)
class UnitStatus:
    """What the engine reports per unit."""

    aligned: bool
    compute_ms: float
    lam: float
    dropped_inputs: int
    # full | fewer-steps (the engine, after a missed deadline) | skipped | error (the live
    # session, for a unit not computed, the partner holding its pose)
    mode: str = "full"


def encode_status(unit: int, status: UnitStatus) -> bytes:
    """`/engine/status`: unit i, aligned i (0/1), compute ms f, lambda f, dropped inputs i, mode s."""
    builder = OscMessageBuilder(STATUS_ADDRESS)
    builder.add_arg(int(unit), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(int(bool(status.aligned)), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(float(status.compute_ms), OscMessageBuilder.ARG_TYPE_FLOAT)
    builder.add_arg(float(status.lam), OscMessageBuilder.ARG_TYPE_FLOAT)
    builder.add_arg(int(status.dropped_inputs), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(str(status.mode), OscMessageBuilder.ARG_TYPE_STRING)
    return builder.build().dgram


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class PartnerUnit:
    """One unit of partner output as the engine produced it."""

    index: int  # unit number
    frames: np.ndarray  # (8,) int model-frame indices
    times: np.ndarray  # (8,) float lead times of those frames
    joints: np.ndarray  # (8, 24, 3) float32
    status: UnitStatus | None = None

    def __post_init__(self) -> None:
        n = len(self.frames)
        if len(self.times) != n or np.shape(self.joints) != (n, NUM_JOINTS, 3):
            raise ValueError(
                f"unit {self.index}: frames {n}, times {len(self.times)}, joints {np.shape(self.joints)}"
            )


class _Destinations:
    """Resolved destinations, one UDP socket per address family."""

    def __init__(self, destinations: list[tuple[str, int]]) -> None:
        if not destinations:
            raise ValueError("at least one destination is needed")
        self.targets: list[tuple[socket.socket, tuple]] = []
        sockets: dict[int, socket.socket] = {}
        for host, port in destinations:
            try:
                family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
            except socket.gaierror as exc:
                raise ValueError(f"{host}:{port}: cannot resolve host ({exc.strerror})") from exc
            if family not in sockets:
                sockets[family] = socket.socket(family, socket.SOCK_DGRAM)
            self.targets.append((sockets[family], sockaddr))
        self._sockets = list(sockets.values())
        self.errors = 0

    def send(self, dgram: bytes) -> None:
        # A receiver that is not up yet (ECONNREFUSED) or a full buffer must not stop the stream.
        for sock, addr in self.targets:
            try:
                sock.sendto(dgram, addr)
            except OSError:
                self.errors += 1

    def close(self) -> None:
        for sock in self._sockets:
            sock.close()


class PartnerSender:
    """A thread that sends queued partner units frame by frame at the model rate."""

    def __init__(
        self,
        destinations: list[tuple[str, int]],
        fps: float,
        *,
        capacity_units: int = 4,
        max_lag: float = 0.5,
        clock=time.monotonic,
    ) -> None:
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if capacity_units < 1:
            raise ValueError(f"capacity_units must be at least 1, got {capacity_units}")
        self.fps = float(fps)
        self.max_lag = float(max_lag)
        self._dest = _Destinations(destinations)
        self._clock = clock
        self._queue: collections.deque[PartnerUnit] = collections.deque()
        self._capacity = capacity_units
        self._cond = threading.Condition()
        self._stopping = False
        self._drain = False
        self._offset: float | None = None  # local clock minus lead clock, plus latency
        self._thread: threading.Thread | None = None
        self.sent_frames = 0
        self.dropped_units = 0  # oldest units dropped because the queue was full
        self.late_frames = 0  # frames sent after their slot (catching up)
        self.reanchors = 0  # times the schedule was reset (lead clock jumped, or far behind)

    @property
    def send_errors(self) -> int:
        """Datagrams the OS refused to send."""
        return self._dest.errors

    def push(self, unit: PartnerUnit) -> bool:
        """Queue a unit for sending; False when the oldest queued unit was dropped to make room."""
        with self._cond:
            room = len(self._queue) < self._capacity
            if not room:
                self._queue.popleft()
                self.dropped_units += 1
            self._queue.append(unit)
            self._cond.notify_all()
            return room

    def start(self) -> PartnerSender:
        """Start the sending thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="osc-out", daemon=True)
            self._thread.start()
        return self

    def close(self, drain: bool = False, timeout: float | None = 5.0) -> None:
        """Stop the thread (after sending what is queued when drain) and close the sockets."""
        with self._cond:
            self._stopping, self._drain = True, drain
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._dest.close()

    def __enter__(self) -> PartnerSender:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _next_unit(self) -> PartnerUnit | None:
        with self._cond:
            self._cond.wait_for(lambda: self._queue or self._stopping)
            if self._stopping and not (self._drain and self._queue):
                return None
            return self._queue.popleft()

    def _wait_until(self, deadline: float) -> bool:
        """Sleep until deadline; False when asked to stop without draining."""
        with self._cond:
            while True:
                if self._stopping and not self._drain:
                    return False
                remaining = deadline - self._clock()
                if remaining <= 0:
                    return True
                self._cond.wait(remaining)

    def _deadline(self, lead_time: float) -> float:
        now = self._clock()
        if not math.isfinite(lead_time):
            return now
        if self._offset is None:
            self._offset = now - lead_time
        deadline = lead_time + self._offset
        # Far off schedule (the lead clock restarted or jumped, or we fell far behind): start over.
        if abs(deadline - now) > self.max_lag:
            self._offset = now - lead_time
            self.reanchors += 1
            deadline = now
        return deadline

    def _run(self) -> None:
        while (unit := self._next_unit()) is not None:
            for j in range(len(unit.frames)):
                deadline = self._deadline(float(unit.times[j]))
                if not self._wait_until(deadline):
                    return
                if self._clock() - deadline > 1.0 / self.fps:
                    self.late_frames += 1
                if j == 0 and unit.status is not None:
                    self._dest.send(encode_status(unit.index, unit.status))
                self._dest.send(
                    encode_joints(PARTNER_ADDRESS, int(unit.frames[j]), float(unit.times[j]), unit.joints[j])
                )
                self.sent_frames += 1
