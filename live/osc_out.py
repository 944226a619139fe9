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

import numpy as np
from pythonosc.osc_message_builder import OscMessageBuilder

from dany.engine.motion.skeleton import NUM_JOINTS
from dany.engine.runtime.unit import UnitResult
from dany.live.addresses import PARTNER_ADDRESS, STATUS_ADDRESS


def encode_joints(address: str, frame: int, t: float, joints: np.ndarray) -> bytes:
    """One joints message: int frame, double time, 72 floats (x, y, z per joint)."""
    flat = np.asarray(joints, dtype=np.float32).reshape(NUM_JOINTS * 3)
    builder = OscMessageBuilder(address)
    builder.add_arg(int(frame), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(float(t), OscMessageBuilder.ARG_TYPE_DOUBLE)
    for value in flat.tolist():
        builder.add_arg(value, OscMessageBuilder.ARG_TYPE_FLOAT)
    return builder.build().dgram


def encode_status(unit: UnitResult) -> bytes:
    """`/engine/status`: unit i, aligned i (0/1), compute ms f, lambda f, dropped inputs i, mode s."""
    builder = OscMessageBuilder(STATUS_ADDRESS)
    builder.add_arg(int(unit.index), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(int(bool(unit.aligned)), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(float(unit.compute_ms), OscMessageBuilder.ARG_TYPE_FLOAT)
    builder.add_arg(float(unit.lam), OscMessageBuilder.ARG_TYPE_FLOAT)
    builder.add_arg(int(unit.dropped_inputs), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(str(unit.mode), OscMessageBuilder.ARG_TYPE_STRING)
    return builder.build().dgram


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
        self._queue: collections.deque[UnitResult] = collections.deque()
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

    def push(self, unit: UnitResult) -> bool:
        """Queue a unit (partner, frames, times) for sending; False when the oldest queued unit was dropped."""
        if unit.partner is None or unit.frames is None or unit.times is None:
            raise ValueError(f"unit {unit.index}: a unit to send needs partner, frames and times")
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

    def _next_unit(self) -> UnitResult | None:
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
                if j == 0:
                    self._dest.send(encode_status(unit))
                self._dest.send(
                    encode_joints(PARTNER_ADDRESS, int(unit.frames[j]), float(unit.times[j]), unit.partner[j])
                )
                self.sent_frames += 1
