"""OSC output: `/partner/joints` one message per frame, paced, and `/engine/status` per unit.

The engine hands over a whole unit (8 frames) at once; `PartnerSender`'s thread spreads it
out in time so receivers see a steady stream at the model rate, never a burst.

The schedule. Each pushed unit is one observation of the lead's clock against ours: the
lead time of its first frame, and the moment it was pushed. A push can be late (a slow
unit, a stall of the process, a backlog of stale frames at start) but never early, so
`LeadClock` fits the lower envelope of the observations: a line whose slope is the lead
clock's rate against ours (1 + skew, fitted over the last 30 s, so a rig's drifting clock
is followed) and whose height is the earliest recent push. Frame t is due at
`envelope(t) + margin`, the margin a robust spread of the pushes' lateness (median +
3 MAD of the last 64 units): steady latency is one unit plus the usual compute, and an
outlier never raises it.

Nothing is played late. A frame whose slot has passed (by more than half a frame) is
dropped and counted, so after a stall, a gap or a burst the stream is back on its steady
latency as soon as fresh units come: a unit entirely in the past is dropped (its status
still goes out), a partly late one starts mid-unit. Frames go out in order, each once,
with the partner's time never going backwards. A slot with nothing to send is bridged
by holding the last pose (for at most `bridge_s`; an engine that has died goes silent),
and the jump into the next real frame after a bridge, a drop or the lead's return is
faded out over `seam_frames`, so the partner never jumps. While the lead rests, the live
session sends "waiting" units (the partner settling into a stand); a unit of the lead's
return replaces the waiting frames it overlaps.
"""

from __future__ import annotations

import collections
import math
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from pythonosc.osc_message_builder import OscMessageBuilder

from dany.engine.motion.skeleton import NUM_JOINTS
from dany.engine.runtime.unit import UnitResult
from dany.live.addresses import STATUS_ADDRESS, partner_address

WAITING = "waiting"  # the mode of units sent while the lead rests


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
    """`/engine/status`: unit i, aligned i (0/1), compute ms f, lambda f, dropped inputs i, mode s,
    tempo f (the music's tracked BPM; 0 without music or before a pulse), forecast i (0/1: made a
    unit ahead), forecast error f (mm, the last forecast lead unit against the real one; 0: none),
    guidance s (how DMTD is guided: one-pass, variants or none; empty for a unit not computed)."""
    lam = float(unit.lam) if math.isfinite(unit.lam) else 0.0
    builder = OscMessageBuilder(STATUS_ADDRESS)
    builder.add_arg(int(unit.index), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(int(bool(unit.aligned)), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(float(unit.compute_ms), OscMessageBuilder.ARG_TYPE_FLOAT)
    builder.add_arg(lam, OscMessageBuilder.ARG_TYPE_FLOAT)
    builder.add_arg(int(unit.dropped_inputs), OscMessageBuilder.ARG_TYPE_INT)
    builder.add_arg(str(unit.mode), OscMessageBuilder.ARG_TYPE_STRING)
    tempo = float(unit.tempo_bpm) if math.isfinite(unit.tempo_bpm) else 0.0
    builder.add_arg(tempo, OscMessageBuilder.ARG_TYPE_FLOAT)
    builder.add_arg(int(bool(unit.forecast)), OscMessageBuilder.ARG_TYPE_INT)
    error = float(unit.forecast_error_mm) if math.isfinite(unit.forecast_error_mm) else 0.0
    builder.add_arg(error, OscMessageBuilder.ARG_TYPE_FLOAT)
    builder.add_arg(str(unit.guidance), OscMessageBuilder.ARG_TYPE_STRING)
    return builder.build().dgram


class Destinations:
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


class Capture:
    """A transport for tests and simulations: datagrams go to a function instead of a socket."""

    def __init__(self, send: Callable[[bytes], None]) -> None:
        self.send = send
        self.errors = 0

    def close(self) -> None:
        pass


def _robust_high(values: collections.deque) -> float:
    """Median + 3 scaled MADs: the top of the usual spread, not moved by a few outliers."""
    a = np.asarray(values, dtype=np.float64)
    med = float(np.median(a))
    return med + 3.0 * 1.4826 * float(np.median(np.abs(a - med)))


class _Spread:
    """How late things came (s, never below 0) over the last `n`, and its robust top (`_robust_high`),
    kept up as each comes: the margin reads it every frame, and it changes only with a new sample."""

    def __init__(self, n: int = 64) -> None:
        self.values: collections.deque[float] = collections.deque(maxlen=n)
        self.high = 0.0

    def add(self, late: float) -> None:
        self.values.append(max(late, 0.0))
        self.high = _robust_high(self.values)


class LeadClock:
    """Lead time -> this machine's monotonic time: the lower envelope of (lead time, push time).

    `observe(x, y)`: a unit whose first frame has lead time x was ready at local time y.
    Observations later than the envelope by more than `late_s` are not fitted (they carry
    lateness, not the clock); the slope comes from a least-squares line through the earliest
    observation of each eighth of the last `window_s` (once they span `min_span_s`), clamped
    to `max_skew`, and kept only when every minimum lies within `fit_tol_s` of the line (a
    step in the lead's time base is no rate); the height from the earliest observation of
    the last `recent_s`. Points that fresher ones show to be more than `late_s` late are
    dropped (a backlog read in one burst looks early, point by point). The model starts
    over (keeping the rate) when the lead clock goes backwards, leaps ahead by more than
    `leap_s`, is rebased (`rebase`: the input side restarted or shifted the lead's time
    base), or `shift_units` units in a row, spread over more than `shift_span_s`,
    were all later than `shift_s` (the lead's clock was set back, or the route got slower:
    a burst of stale units after a stall always ends with a fresh one, and never starts over).
    """

    def __init__(
        self,
        *,
        window_s: float = 30.0,
        recent_s: float = 8.0,
        min_span_s: float = 3.0,
        max_skew: float = 0.02,
        late_s: float = 0.25,
        leap_s: float = 0.1,
        fit_tol_s: float = 0.015,
        shift_s: float = 0.1,
        shift_units: int = 4,
        shift_span_s: float = 0.75,
    ) -> None:
        self.window_s, self.recent_s, self.min_span_s = window_s, recent_s, min_span_s
        self.max_skew, self.late_s, self.leap_s, self.fit_tol_s = max_skew, late_s, leap_s, fit_tol_s
        self._rebase = False
        self.shift_s, self.shift_span_s = shift_s, shift_span_s
        self._recent: collections.deque[tuple[float, float]] = collections.deque(maxlen=shift_units)
        self.restarts = 0
        self._points: collections.deque[tuple[float, float]] = collections.deque()
        self._origin: tuple[float, float] | None = None
        self._rate = 1.0  # local seconds per lead second
        self._height = 0.0  # local - origin at lead = origin
        self._last_x: float | None = None

    @property
    def ready(self) -> bool:
        """True once there is at least one observation."""
        return self._origin is not None

    @property
    def rate(self) -> float:
        """Local seconds per lead second (1 / (1 + skew))."""
        return self._rate

    @property
    def skew_ppm(self) -> float:
        """How much faster the lead's clock runs than ours, in parts per million."""
        return (1.0 / self._rate - 1.0) * 1e6

    def local(self, x: float) -> float:
        """The envelope: the earliest local time a unit starting at lead time x is expected."""
        x0, y0 = self._origin
        return y0 + self._height + self._rate * (x - x0)

    def lead(self, y: float) -> float:
        """The lead time whose unit is expected at local time y (the inverse of `local`)."""
        x0, y0 = self._origin
        return x0 + (y - y0 - self._height) / self._rate

    def observe(
        self, x: float, y: float, usual_late: float = 0.0, shift_s: float | None = None
    ) -> float | None:
        """Take one observation; its lateness against the envelope before it (None: a new start).

        usual_late: how late a push usually is; a new start puts the envelope that much
        before this one observation (the following ones lower it where it is too high).
        shift_s: the lateness that, held for `shift_units` units, starts over (default `shift_s`;
        the sender passes the lateness beyond which its frames would be dropped).
        """
        y0 = y - max(usual_late, 0.0)
        if self._origin is None or self._rebase or (self._last_x is not None and x < self._last_x - 1e-9):
            self._restart(x, y0)
            return None
        self._last_x = x
        late = y - self.local(x)
        if late < -self.leap_s:
            self._restart(x, y0)
            return None
        self._recent.append((y, late))
        full = len(self._recent) == self._recent.maxlen and y - self._recent[0][0] >= self.shift_span_s
        if full and min(v for _, v in self._recent) > (self.shift_s if shift_s is None else shift_s):
            self._restart(x, y0)
            return None
        if late <= self.late_s:
            x0, y0 = self._origin
            self._points.append((x - x0, y - y0))
            while self._points and self._points[0][0] < x - x0 - self.window_s:
                self._points.popleft()
            self._fit()
        return late

    def rebase(self) -> None:
        """The lead's time base changed (a restarted sender, a time shift): start over at the next unit."""
        self._rebase = self._origin is not None

    def _restart(self, x: float, y: float) -> None:
        self._rebase = False
        if self._origin is not None:
            self.restarts += 1
        self._origin = (x, y)
        self._points = collections.deque([(0.0, 0.0)])
        self._height = 0.0
        self._last_x = x
        self._recent.clear()

    def _fit(self) -> None:
        pts = np.asarray(self._points, dtype=np.float64)
        xs, ys = pts[:, 0], pts[:, 1]
        rate = self._rate
        # Points far above the envelope that fresher ones drew were stale when they came (a
        # backlog read in one burst looks early, point by point): they are no clock data.
        recent = xs >= xs[-1] - self.recent_s
        above = ys - rate * xs - np.min(ys[recent] - rate * xs[recent]) > self.late_s
        if above.any():
            xs, ys = xs[~above], ys[~above]
            self._points = collections.deque(zip(xs.tolist(), ys.tolist(), strict=True))
        span = xs[-1] - xs[0]
        if span >= self.min_span_s:
            bins = np.minimum(((xs - xs[0]) / span * 8).astype(int), 7)
            resid = ys - rate * xs
            mx, my = [], []
            for b in np.unique(bins):
                i = np.flatnonzero(bins == b)
                j = i[np.argmin(resid[i])]
                mx.append(xs[j])
                my.append(ys[j])
            if len(mx) >= 3:
                mx, my = np.asarray(mx), np.asarray(my)
                slope, icept = np.polyfit(mx, my, 1)
                if np.abs(my - (slope * mx + icept)).max() <= self.fit_tol_s:
                    rate = float(np.clip(slope, 1.0 - self.max_skew, 1.0 + self.max_skew))
        self._rate = rate
        recent = xs >= xs[-1] - self.recent_s
        self._height = float(np.min(ys[recent] - rate * xs[recent]))


PLACED_IN_TIME = "forecast frames placed against their lead in time"  # the summary's words, read back by e2e


@dataclass
class _Queued:
    unit: UnitResult
    poses: np.ndarray  # (f, P, 24, 3): the frames to send, every partner's (revised ones included)
    next: int = 0  # the next frame to consider
    end: int = 0  # frames from end on were replaced (a waiting unit the lead's return overtook)
    started: bool = False  # its status has gone out


class PartnerSender:
    """A thread that sends queued partner units frame by frame, each at its slot or not at all."""

    def __init__(
        self,
        destinations: list[tuple[str, int]] | None,
        fps: float,
        *,
        capacity_units: int = 8,
        clock=time.monotonic,
        send: Callable[[bytes], None] | None = None,
        lead_clock: LeadClock | None = None,
        tolerance_frames: float = 0.5,
        min_margin_s: float = 0.01,
        start_margin_s: float = 0.06,
        bridge_s: float = 2.0,
        seam_frames: int = 8,
        frame_sinks: Sequence = (),
    ) -> None:
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if capacity_units < 1:
            raise ValueError(f"capacity_units must be at least 1, got {capacity_units}")
        self.fps = float(fps)
        self.period = 1.0 / self.fps
        self._dest = Capture(send) if send is not None else Destinations(destinations or [])
        # other kinds of destination, each frame given as (index, time, pose) (a VMC performer: live/vmc.py)
        self._sinks = list(frame_sinks)
        self.sink_errors = 0
        self._clock = clock
        self.lead_clock = lead_clock or LeadClock()
        self.tolerance = tolerance_frames * self.period
        self.min_margin = float(min_margin_s)
        self.start_margin = max(float(start_margin_s), self.min_margin)
        self.bridge_frames_max = max(1, int(round(bridge_s * self.fps)))
        self.seam_frames = int(seam_frames)
        self._lateness = _Spread()  # how late each unit came, against the lead clock's envelope
        # forecasting: how long after its lead frame's local time each frame made ahead was placed
        self._placing = _Spread()
        self.margin = self.start_margin  # seconds after the envelope a frame is due
        self._queue: collections.deque[_Queued] = collections.deque()
        self._capacity = capacity_units
        self._cond = threading.Condition()
        self._stopping = False
        self._drain = False
        self._thread: threading.Thread | None = None
        # what went out last: frame index, lead time (None: the lead's time base restarted), pose
        self._last_index: int | None = None
        self._last_time: float | None = None
        self._last_pose: np.ndarray | None = None
        self._last_unit: tuple[int, int, bool] | None = None  # (unit index, frame j, waiting)
        self._bridged_run = 0  # consecutive bridge frames
        self._seam: np.ndarray | None = None  # the jump being faded out
        self._seam_left = 0
        self.sent_frames = 0  # partner frames sent (bridge frames included)
        self.bridged_frames = 0  # slots with nothing to send, filled by holding the last pose
        self.late_frames = 0  # frames dropped because their slot had passed
        self.late_units = 0  # units dropped whole: every frame's slot had passed
        self.stale_frames = 0  # frames not after the last one sent (a bridge or waiting unit had it)
        self.dropped_units = 0  # oldest units dropped because the queue was full
        self.statuses = 0  # /engine/status messages sent
        self.time_resets = 0  # the lead's time went back (its clock restarted): the partner's follows
        self.revised_frames = 0  # frames of units made ahead, placed against the real lead in time
        self.late_revisions = 0  # such frames placed too late: they went out as first made

    # ---- the public side ------------------------------------------------------------------
    @property
    def send_errors(self) -> int:
        """Datagrams the OS refused to send (and frames a frame sink failed on)."""
        return self._dest.errors + self.sink_errors + sum(getattr(s, "errors", 0) for s in self._sinks)

    @property
    def clock_restarts(self) -> int:
        """Times the lead clock model started over (the lead's clock was reset or leapt)."""
        return self.lead_clock.restarts

    def due(self, lead_time: float) -> float | None:
        """The local time the frame of this lead time is due; None before the first unit."""
        with self._cond:
            if not self.lead_clock.ready:
                return None
            return self.lead_clock.local(lead_time) + self.margin

    def push(self, unit: UnitResult) -> bool:
        """Queue a unit (partner, frames, times) for sending; False when the oldest queued unit was dropped."""
        if unit.partner is None or unit.frames is None or unit.times is None:
            raise ValueError(f"unit {unit.index}: a unit to send needs partner, frames and times")
        now = self._clock()
        with self._cond:
            if unit.mode != WAITING:
                x = float(unit.times[0])
                usual = float(np.median(self._lateness.values)) if self._lateness.values else 0.0
                late = self.lead_clock.observe(x, now, usual, shift_s=self.margin + self.tolerance)
                if late is None and self._last_time is not None and x < self._last_time - 1.0:
                    # the lead's clock started over well behind what went out: a new time base
                    self._last_time = None
                    self.time_resets += 1
                unit_s = len(unit.frames) * self.period
                if late is not None and late > -0.5 * unit_s:  # a unit far early is a backlog's
                    self._lateness.add(late)
                    self._update_margin(unit_s)
                self._overtake(float(unit.times[0]))
            room = len(self._queue) < self._capacity
            if not room:
                self._queue.popleft()
                self.dropped_units += 1
            poses = np.stack([np.asarray(p, dtype=np.float32) for p in unit.partners], axis=1)
            self._queue.append(_Queued(unit, poses, 0, len(unit.frames)))
            self._cond.notify_all()
            return room

    def revise(self, index: int, j: int, poses: np.ndarray) -> bool:
        """Replace frame j (every partner's, (P, 24, 3)) of queued unit `index` before it goes out:
        a unit made ahead, placed against the lead frame just arrived. False when that frame has
        gone out already or the unit is not queued (it went out as first made)."""
        with self._cond:
            for q in self._queue:
                if q.unit.index == index and q.unit.mode != WAITING:
                    if self.lead_clock.ready and j < len(q.unit.times):
                        # the margin covers placing too: a frame goes out once its lead frame is in
                        late = self._clock() - self.lead_clock.local(float(q.unit.times[j]))
                        self._placing.add(late)
                        self._update_margin(len(q.unit.frames) * self.period, ease=False)
                    if q.next <= j < q.end and q.poses.shape[1:] == np.shape(poses):
                        q.poses[j] = poses
                        self.revised_frames += 1
                        return True
                    break
            self.late_revisions += 1
            return False

    def detail(self) -> str:
        """' (n late, not sent; n slots held; ...)' for the status line; '' when all went out on time."""
        parts = [
            f"{self.late_frames} late, not sent" if self.late_frames else "",
            f"{self.late_units} units wholly late" if self.late_units else "",
            f"{self.bridged_frames} slots held" if self.bridged_frames else "",
            f"{self.dropped_units} units over the queue" if self.dropped_units else "",
            f"{self.send_errors} send errors" if self.send_errors else "",
        ]
        skew = self.lead_clock.skew_ppm
        if abs(skew) >= 500:  # below that the fit's own noise
            parts.append(f"lead clock {skew:+.0f} ppm")
        text = "; ".join(p for p in parts if p)
        return f" ({text})" if text else ""

    def _update_margin(self, unit_s: float, ease: bool = True) -> None:
        """The margin: the robust top of the lateness spread (of the pushes, and of the placing of
        frames made ahead, whichever is later); generous until 8 units are seen, then eased down
        (5 ms a unit, `ease`: once per push, so pacing never bunches), raised at once."""
        target = max(self.min_margin, self._lateness.high, self._placing.high)
        if len(self._lateness.values) < 8:
            target = max(target, self.start_margin)
        target = min(target, unit_s)
        if target > self.margin or not ease:
            self.margin = max(self.margin, target)
        else:
            self.margin = max(target, self.margin - 0.005)

    def rebase(self) -> None:
        """The lead's time base changed on the input side: the schedule starts over at the next unit."""
        with self._cond:
            self.lead_clock.rebase()

    def send_status(self, unit: UnitResult) -> None:
        """Send one `/engine/status` now (the session's heartbeat while no unit flows)."""
        with self._cond:
            self._dest.send(encode_status(unit))
            self.statuses += 1

    def start(self) -> PartnerSender:
        """Start the sending thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="osc-out", daemon=True)
            self._thread.start()
        return self

    def close(self, drain: bool = False, timeout: float | None = 5.0) -> None:
        """Stop the thread (after sending what is queued, on schedule, when drain) and close the sockets."""
        with self._cond:
            self._stopping, self._drain = True, drain
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        with self._cond:
            self._stopping, self._drain = True, False
        self._dest.close()
        for sink in self._sinks:
            sink.close()

    def __enter__(self) -> PartnerSender:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- sending --------------------------------------------------------------------------
    def poll(self, now: float) -> float | None:
        """Send everything due at `now`; the next time something is due (None: nothing until a push)."""
        with self._cond:
            return self._poll(now)

    def _run(self) -> None:
        with self._cond:
            while True:
                if self._stopping and not (self._drain and self._queue):
                    return
                nxt = self._poll(self._clock())
                if self._stopping and not self._queue:
                    return
                delay = 0.5 if nxt is None else nxt - self._clock()
                if delay > 0:
                    self._cond.wait(delay)

    def _overtake(self, t0: float) -> None:
        """A unit of the lead is coming: waiting frames from its first lead time on give way."""
        keep: collections.deque[_Queued] = collections.deque()
        for q in self._queue:
            if q.unit.mode == WAITING:
                times = q.unit.times
                while q.end > q.next and times[q.end - 1] >= t0 - 1e-9:
                    q.end -= 1
                    self.stale_frames += 1
                if q.end <= q.next and not q.started:
                    continue
            keep.append(q)
        self._queue = keep

    def _due(self, t: float) -> float:
        return self.lead_clock.local(t) + self.margin

    def _head(self) -> tuple[_Queued, int] | None:
        """The next queued frame that comes after the last one sent, dropping those that do not."""
        while self._queue:
            q = self._queue[0]
            if q.next >= q.end:
                self._queue.popleft()
                if not q.started:  # nothing of it went out: it still says what became of the unit
                    self._start_unit(q)
                    if q.unit.mode != WAITING:
                        self.late_units += 1
                continue
            j = q.next
            if self._last_time is not None and float(q.unit.times[j]) <= self._last_time + 1e-9:
                q.next += 1
                self.stale_frames += 1
                continue
            return q, j
        return None

    def _poll(self, now: float) -> float | None:
        while True:
            head = self._head()
            if head is not None:
                q, j = head
                t = float(q.unit.times[j])
                due = self._due(t)
                if now > due + self.tolerance:
                    q.next += 1
                    if q.unit.mode == WAITING:  # the rest began after its first slots: no loss
                        self.stale_frames += 1
                    else:
                        self.late_frames += 1
                    continue
                slot = self._bridge_slot(now)
                if slot is not None and slot[1] < t - 0.5 * self.period:
                    if now >= slot[2]:  # a hole in the lead time before this frame: hold the pose
                        self._send_bridge(*slot[:2])
                        continue
                    return min(slot[2], due)
                if now < due:
                    return due
                self._send_frame(q, j)
                q.next += 1
                continue
            slot = self._bridge_slot(now)
            if slot is None:
                return None
            if now >= slot[2]:
                self._send_bridge(*slot[:2])
                continue
            return slot[2]

    def _bridge_slot(self, now: float) -> tuple[int, float, float] | None:
        """(index, lead time, when) of the next slot to bridge; None when bridging has ended."""
        if self._last_time is None or self._bridged_run >= self.bridge_frames_max or self._stopping:
            return None
        index, t = self._last_index, self._last_time
        step = self.lead_clock.rate * self.period  # local seconds between slots
        # slots already in the past are skipped, not sent in a burst
        k = max(1, math.ceil((now - self.tolerance - self._due(t)) / step - 1e-9))
        while self._due(t + k * self.period) + self.tolerance < now:
            k += 1
        return index + k, t + k * self.period, self._due(t + k * self.period) + self.tolerance

    def _out(self, index: int, t: float, poses: np.ndarray) -> None:
        """One frame of every partner (P, 24, 3) to every destination: /partner/joints (a troupe's
        others on /partner/<i>/joints), then partner 0 to each frame sink."""
        for i, pose in enumerate(poses):
            self._dest.send(encode_joints(partner_address(i), index, t, pose))
        for sink in self._sinks:
            try:
                sink.send_frame(index, t, poses[0])
            except Exception:  # a sink's trouble must not stop /partner/joints
                self.sink_errors += 1

    def _send_bridge(self, index: int, t: float) -> None:
        self._out(index, t, self._last_pose)
        self._last_index, self._last_time = index, t
        self._last_unit = None  # what follows a bridge is a seam
        self._bridged_run += 1
        self.bridged_frames += 1
        self.sent_frames += 1

    def _start_unit(self, q: _Queued) -> None:
        q.started = True
        self._dest.send(encode_status(q.unit))
        self.statuses += 1

    def _send_frame(self, q: _Queued, j: int) -> None:
        unit = q.unit
        if not q.started:
            self._start_unit(q)
        pose = q.poses[j]  # (P, 24, 3)
        waiting = unit.mode == WAITING
        follows = self._last_unit is not None and self._last_unit[2] == waiting
        if follows:
            prev_unit, prev_j, _ = self._last_unit
            follows = (prev_unit == unit.index and prev_j == j - 1) or (
                prev_unit == unit.index - 1 and j == 0 and prev_j == len(unit.frames) - 1
            )
        if self._last_pose is not None and self._last_pose.shape != pose.shape:
            self._last_pose = self._seam = None  # another number of partners: nothing to fade from
            self._seam_left = 0
        if not follows and self._last_pose is not None and self.seam_frames > 0:
            # fade out the jump from what went out last (whatever seam was still fading included)
            self._seam, self._seam_left = self._last_pose - pose, self.seam_frames
        if self._seam_left > 0:
            pose = pose + self._seam * (self._seam_left / (self.seam_frames + 1))
            self._seam_left -= 1
        t = float(unit.times[j])
        if self._last_index is None:
            index = int(unit.frames[j])  # the stream starts at the lead's model-frame number
        elif self._last_time is None:
            index = self._last_index + 1  # the lead's time base restarted
        else:  # one number per slot of the model rate: a skipped slot leaves a gap
            index = self._last_index + max(1, round((t - self._last_time) * self.fps))
        self._out(index, t, pose)
        self._last_index, self._last_time = index, t
        self._last_pose = pose
        self._last_unit = (unit.index, j, waiting)
        self._bridged_run = 0
        self.sent_frames += 1
