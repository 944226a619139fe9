"""Lead frames at the sender's rate -> model-rate frames, resampled by timestamp.

`LeadStream` turns `LeadFrame`s arriving at any rate (24-120 Hz, jittery, with drops)
into frames at exactly t0 + k / model_fps on the sender's clock, by linear interpolation
between the two input frames that bracket each model time. With a `pace` (`dany live
--follow-tempo`) the model frames run on the model clock instead: where a unit ends, pace says
the next unit's rate r, and its frames follow 1 / (r * model_fps) apart (runtime/tempo.py's
rule, as `model_clock` offline). Short gaps are bridged by
that interpolation; a longer silence ends the segment ("stopped"), and the next frame
starts a new one with a new time origin. Segments always end on a unit boundary: the
last unit is completed by holding the last pose, so the engine can finish it.

What is let in, in order:

- A reorder window. A frame that arrives before its predecessor waits (at most
  `reorder_s` of arrival time, at most `reorder_frames` frames) and frames are released
  in frame order, so network jitter loses nothing; in-order frames never wait. A
  duplicate is dropped, a frame that comes after the window passed is dropped as late.
- Plausibility. A frame continues the stream only if its counter, its clock and its pose
  could follow the last frame: the counter no more than a few seconds' worth of frames
  ahead at the observed rate, the clock no further ahead than its arrival allows (and no
  more than max_gap), the pelvis no farther than a person can move in the time between.
  Anything else is held as a candidate: a run of such frames that continue one another
  for `resync_frames` frames and `RESYNC_S` while the stream does not advance is the same
  sender restarted or re-calibrated (reported, then followed); a run that interleaves
  with the stream is another sender (reported, never mixed in); a lone frame is dropped.
- A change of address (the receiver's sender lock handed the lead to another sender)
  ends the segment and starts a new one ("sender_switch").

The partner's time never goes backwards: the model-frame index counts on across
segments, and when a new segment's clock starts behind the times already sent (a
restarted sender counting from zero), its times are shifted by a constant so they
continue where the real time has got to ("time_shift", reported).

Pure and deterministic: time comes only from the frames (and `poll(now)`; the rates, from
`pace`); it is owned by one thread (the engine's) and not locked.
"""

from __future__ import annotations

import collections
import heapq
import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dany.live.osc_in import LeadFrame, source_text

_EPS = 1e-9  # seconds; absorbs rounding when a model time lands exactly on an input frame
MAX_SPEED_M_S = 10.0  # a sprinting person: the body (pelvis, mean joint) cannot move faster than this
POSE_SLACK_M = 0.5  # plus this much (capture noise, a marker swap, the first frames of a take)
FRAME_SLACK_S = 0.25  # the counter may run this many seconds' worth of frames ahead of the clock
COUNTER_RATE = 1000.0  # frames/s assumed before the sender has shown its own counter rate
MAX_FUTURE_S = 0.15  # the lead clock may run ahead of the arrivals by this much (jitter) between frames
LATE_S = 0.25  # a frame this far behind the stream is late (jitter); further behind, a candidate
RESYNC_S = 0.1  # a candidate run must also last this long (arrival time): a burst cannot take over
DROP_KEYS = ("duplicate", "late", "out_of_order", "frame_jump", "time_jump", "pose_jump", "second_sender")


def _moved(ref: LeadFrame, frame: LeadFrame) -> float:
    """How far the body moved: the pelvis, or the joints on average (one limb's glitch barely counts)."""
    d = np.linalg.norm(frame.joints.astype(np.float64) - ref.joints, axis=1)
    return float(max(d[0], d.mean()))


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class ModelFrame:
    """One lead pose at a model-frame instant."""

    index: int  # global model-frame index; increases by one, across segments too
    time: float  # the instant in the lead's time base (the lead's clock, shifted after it went back)
    joints: np.ndarray  # (24, 3) float32
    segment: int  # increases after each stop or sender change
    step: float  # seconds from this frame to the next (1 / model_fps unless on a pace)
    held: bool = False  # the lead had stopped: the last pose, held to complete the unit


@dataclass(frozen=True)
class Notice:
    """Something the engine and the user should know about the lead stream."""

    kind: str  # stopped | resumed | sender_restart | lead_jump | second_sender | sender_switch | time_shift
    index: int  # the model-frame index it applies from
    detail: str = ""


Output = ModelFrame | Notice


@dataclass
class _Segment:
    t0: float  # lead time of model frame k = 0
    shift: float  # added to lead times to give the partner's time (0 unless a clock went back)
    first: LeadFrame
    last: LeadFrame
    last_joints: np.ndarray  # (24, 3) float64
    k: int = 0  # next model frame within the segment
    rate: float = 1.0  # the model clock's rate (pace) since frame `base_k`, at `base_at` s after t0
    base_k: int = 0
    base_at: float = 0.0

    def at(self, fps: float) -> float:
        """Lead seconds after t0 of model frame k."""
        return self.base_at + (self.k - self.base_k) / (fps * self.rate)

    def counter_rate(self) -> float | None:
        """Frames per second of lead time, as this segment has counted them (None: too soon to say)."""
        span = self.last.time - self.first.time
        if span < 0.25:
            return None
        return max((self.last.frame - self.first.frame) / span, 1.0)


@dataclass
class _Candidate:
    """Frames that do not continue the current stream but do continue one another."""

    frames: collections.deque = field(default_factory=collections.deque)  # (frame, reason)
    consecutive: int = 0  # candidate frames since the current stream last advanced
    total: int = 0
    reported: bool = False  # already reported as a second sender
    first_arrival: float | None = None


class LeadStream:
    """Resamples lead frames by timestamp to model_fps: reorder window, plausibility, gaps, restarts."""

    def __init__(
        self,
        model_fps: float,
        unit_frames: int,
        *,
        max_gap: float = 0.5,
        resync_frames: int = 4,
        reorder_s: float = 0.06,
        reorder_frames: int = 32,
        max_speed: float = MAX_SPEED_M_S,
        pace: Callable[[float], float] | None = None,
    ) -> None:
        if model_fps <= 0:
            raise ValueError(f"model_fps must be positive, got {model_fps}")
        if unit_frames < 1:
            raise ValueError(f"unit_frames must be at least 1, got {unit_frames}")
        if max_gap <= 0:
            raise ValueError(f"max_gap must be positive, got {max_gap}")
        if resync_frames < 2:
            raise ValueError(f"resync_frames must be at least 2, got {resync_frames}")
        if reorder_s < 0 or reorder_frames < 0:
            raise ValueError("reorder_s and reorder_frames must not be negative")
        self.model_fps = float(model_fps)
        self.unit_frames = unit_frames  # the model's cfg.unit_frames: segments end on a unit boundary
        self.max_gap = float(max_gap)
        self.resync_frames = resync_frames
        self.reorder_s = float(reorder_s)
        self.reorder_frames = reorder_frames
        self.max_speed = float(max_speed)
        self.pace = pace  # lead time where a unit ends -> the next unit's rate (None: always 1)
        self.rate = 1.0  # the rate pace gave last: a segment after a pause starts at it
        # accepted, stops, sender_changes, time_shifts, and the drop reasons of DROP_KEYS
        self.stats: collections.Counter[str] = collections.Counter()
        self._next_index = 0
        self._segment = -1
        self._seg: _Segment | None = None
        self._cand: _Candidate | None = None
        self._stopped = False
        self._buffer: list[tuple[int, int, LeadFrame]] = []  # the reorder window: a heap by frame number
        self._seq = itertools.count()
        self._steps: collections.deque[int] = collections.deque(maxlen=16)  # recent counter steps
        self._source: tuple | None = None
        self._source_seen = False
        self._rate: float | None = None  # the sender's counter rate, frames per lead second
        self._shift = 0.0
        self._last_time: float | None = None  # the newest time handed out, held frames included
        self._last_real: tuple[float, float | None] | None = None  # (time, arrival) of the newest real frame

    @property
    def streaming(self) -> bool:
        """True while a segment is open (the lead is sending)."""
        return self._seg is not None

    @property
    def dropped(self) -> int:
        """Input frames dropped so far (duplicate, late, implausible, out of order, another sender)."""
        return sum(self.stats[k] for k in DROP_KEYS)

    @property
    def pending(self) -> int:
        """Input frames held: waiting in the reorder window or as a possible restarted sender."""
        return len(self._buffer) + (0 if self._cand is None else len(self._cand.frames))

    # ---- in ---------------------------------------------------------------------------------
    def push(self, frame: LeadFrame) -> list[Output]:
        """Take one input frame; return the model frames and notices it completes, in order."""
        out: list[Output] = []
        if frame.source is not None or self._source_seen:
            if self._source_seen and frame.source != self._source and not self._same_sender(frame):
                self._switch(frame, out)
            self._source, self._source_seen = frame.source, True
        self._release(frame.arrival, out)
        seg = self._seg
        if seg is None:
            self._take(frame, out)
            return out
        last = seg.last
        if frame.frame == last.frame and frame.time == last.time or self._buffered(frame.frame):
            self.stats["duplicate"] += 1
        elif self._is_late(seg, frame):
            self.stats["late"] += 1
        else:
            relation = self._relation(seg, last, frame)
            if relation == "next":
                heapq.heappush(self._buffer, (frame.frame, next(self._seq), frame))
                self._release(frame.arrival, out)
            else:
                if relation == "gap":  # after a pause: what waited is older, it goes first
                    self._release(None, out, flush=True)
                self._take(frame, out)
        return out

    def poll(self, now: float) -> list[Output]:
        """Release frames whose reorder window passed; close the segment when no frame has
        arrived for max_gap (`now` on the arrival clock)."""
        out: list[Output] = []
        self._release(now, out)
        cand = self._cand
        newest = None if cand is None else cand.frames[-1][0].arrival
        if newest is not None and now - newest > self.max_gap:
            self._discard_candidate()  # a run that went nowhere: its frames are counted as dropped
        seg = self._seg
        if seg is not None and seg.last.arrival is not None and now - seg.last.arrival > self.max_gap:
            self._release(None, out, flush=True)
            if self._seg is not None:
                self._close(out, "stopped", f"no lead for {now - self._seg.last.arrival:.2f} s")
            self._discard_candidate()
        return out

    def stop(self) -> list[Output]:
        """End the current segment now (completing its unit), e.g. on /ctl/reset or shutdown."""
        out: list[Output] = []
        self._release(None, out, flush=True)
        if self._seg is not None:
            self._close(out, "stopped", "stream ended")
        self._discard_candidate()
        return out

    def _same_sender(self, frame: LeadFrame) -> bool:
        """Another port of the same host whose frame continues the stream: the same sender, on a
        new socket (some send every message from a new one)."""
        seg, old, new = self._seg, self._source, frame.source
        if seg is None or old is None or new is None or old[0] != new[0]:
            return False
        return self._relation(seg, seg.last, frame) == "next" or self._is_late(seg, frame)

    # ---- the reorder window -----------------------------------------------------------------
    def _buffered(self, number: int) -> bool:
        return any(n == number for n, _, _ in self._buffer)

    def _is_late(self, seg: _Segment, frame: LeadFrame) -> bool:
        """Behind the stream by no more than jitter explains: it was overtaken, not restarted."""
        behind = seg.last.frame - frame.frame
        ago = seg.last.time - frame.time
        return 0 < behind <= max(8.0, self._counter_rate(seg) * LATE_S) and 0 <= ago <= LATE_S

    def _counter_rate(self, seg: _Segment | None) -> float:
        rate = seg.counter_rate() if seg is not None else None
        return rate or self._rate or COUNTER_RATE

    def _step(self) -> float:
        """How far the counter moves from one frame to the next (a rig may count by more than 1)."""
        return 1.5 * min(self._steps) if self._steps else 1.0

    def _release(self, now: float | None, out: list[Output], flush: bool = False) -> None:
        """Hand the waiting frames on in frame order: the next one as soon as it is there, the
        others once they have waited reorder_s or the window holds more than reorder_frames."""
        while self._buffer:
            seg = self._seg
            head = self._buffer[0][2]
            ready = flush or seg is None or len(self._buffer) > self.reorder_frames
            ready = ready or head.frame - seg.last.frame <= self._step()
            if not ready and now is not None:
                arrivals = [f.arrival for _, _, f in self._buffer if f.arrival is not None]
                ready = bool(arrivals) and now - min(arrivals) >= self.reorder_s - _EPS
            if not ready:
                return
            heapq.heappop(self._buffer)
            self._take(head, out)

    # ---- the segment logic ------------------------------------------------------------------
    def _take(self, frame: LeadFrame, out: list[Output]) -> None:
        """One frame, in frame order, into the segment: continue, gap, or candidate."""
        seg = self._seg
        if seg is None:
            self._discard_candidate()
            self._start(frame, out)
            return
        relation = self._relation(seg, seg.last, frame)
        if relation == "next":
            if self._cand is not None:
                self._cand.consecutive = 0
            self._advance(frame, out)
        elif relation == "gap":
            self._close(out, "stopped", f"no lead for {frame.time - seg.last.time:.2f} s")
            self._discard_candidate()
            self._start(frame, out)
        else:
            self._to_candidate(frame, relation, out)

    def _relation(self, seg: _Segment | None, ref: LeadFrame, frame: LeadFrame) -> str:
        """How `frame` relates to `ref`: 'next' continues it, 'gap' continues it after a pause;
        'out_of_order' (counter or clock not advancing), 'time_jump' (the clock ran ahead of the
        arrivals), 'frame_jump' (the counter ran ahead of the clock) and 'pose_jump' (the body
        moved faster than a person can) do not. `seg` gives the counter rate observed so far."""
        dt = frame.time - ref.time
        if frame.frame <= ref.frame or dt <= 0:
            return "out_of_order"
        arrivals_known = frame.arrival is not None and ref.arrival is not None
        kind = "next"
        if dt > self.max_gap:
            # The lead clock leapt ahead but the packets did not pause: a clock jump, not a pause.
            if arrivals_known and frame.arrival - ref.arrival < self.max_gap:
                return "time_jump"
            kind = "gap"
        if arrivals_known and dt > frame.arrival - ref.arrival + MAX_FUTURE_S:
            return "time_jump"  # its clock ran ahead of the time that passed here
        rate = self._counter_rate(seg)
        if frame.frame - ref.frame > 1.5 * rate * dt + max(8.0, rate * FRAME_SLACK_S):
            return "frame_jump"  # the counter ran ahead of the clock
        if _moved(ref, frame) > POSE_SLACK_M + self.max_speed * dt:
            return "pose_jump"
        return kind

    def _emit(self, seg: _Segment, joints: np.ndarray, out: list[Output], held: bool = False) -> None:
        t = seg.t0 + seg.at(self.model_fps) + seg.shift
        if self.pace is not None and (self._next_index + 1) % self.unit_frames == 0:
            rate = self.rate = float(self.pace(t))  # a unit ends here: the next one's rate
            if rate != seg.rate:
                seg.base_at, seg.base_k, seg.rate = seg.at(self.model_fps), seg.k, rate
        step = 1.0 / (self.model_fps * seg.rate)
        out.append(ModelFrame(self._next_index, t, joints.astype(np.float32), self._segment, step, held))
        self._last_time = t
        self._next_index += 1
        seg.k += 1

    def _time_shift(self, frame: LeadFrame, out: list[Output]) -> float:
        """The shift that keeps the partner's time moving forward from this new segment on."""
        last = self._last_time
        if last is None or frame.time > last + _EPS:
            return 0.0  # the lead's own clock is ahead of everything sent: use it as it is
        if frame.time + self._shift > last + _EPS:
            return self._shift  # the shift in use still moves forward
        target = last + 1.0 / self.model_fps
        if self._last_real is not None:
            real_time, real_arrival = self._last_real
            if real_arrival is not None and frame.arrival is not None:
                target = max(target, real_time + frame.arrival - real_arrival)  # as much as really passed
        shift = target - frame.time
        self.stats["time_shifts"] += 1
        out.append(
            Notice(
                "time_shift",
                self._next_index,
                f"the lead clock went back to {frame.time:.3f} s; the partner's time goes on from "
                f"{target:.3f} s (lead time {shift:+.3f} s)",
            )
        )
        return shift

    def _start(self, frame: LeadFrame, out: list[Output]) -> None:
        if self._stopped:
            out.append(Notice("resumed", self._next_index, f"lead frame {frame.frame}"))
            self._stopped = False
        self._segment += 1
        self._shift = self._time_shift(frame, out)
        joints = frame.joints.astype(np.float64)
        self._seg = _Segment(
            t0=frame.time, shift=self._shift, first=frame, last=frame, last_joints=joints, rate=self.rate
        )
        self._steps.clear()
        self._note_clock(self._seg, frame)
        self.stats["accepted"] += 1
        self._emit(self._seg, joints, out)

    def _note_clock(self, seg: _Segment, frame: LeadFrame) -> None:
        self._last_real = (frame.time + seg.shift, frame.arrival)
        self._rate = seg.counter_rate() or self._rate

    def _advance(self, frame: LeadFrame, out: list[Output]) -> None:
        seg = self._seg
        assert seg is not None
        joints = frame.joints.astype(np.float64)
        span = frame.time - seg.last.time
        while seg.t0 + seg.at(self.model_fps) <= frame.time + _EPS:
            w = min(max((seg.t0 + seg.at(self.model_fps) - seg.last.time) / span, 0.0), 1.0)
            self._emit(seg, seg.last_joints + w * (joints - seg.last_joints), out)
        self._steps.append(frame.frame - seg.last.frame)
        seg.last, seg.last_joints = frame, joints
        self._note_clock(seg, frame)
        self.stats["accepted"] += 1

    def _close(self, out: list[Output], kind: str, detail: str) -> None:
        seg = self._seg
        assert seg is not None
        out.append(Notice(kind, self._next_index, detail))
        while self._next_index % self.unit_frames:
            self._emit(seg, seg.last_joints, out, held=True)
        self._seg = None
        if kind == "stopped":
            self._stopped = True
            self.stats["stops"] += 1

    def _switch(self, frame: LeadFrame, out: list[Output]) -> None:
        """The lead now comes from another address: what the old one sent is finished first."""
        self._release(None, out, flush=True)
        self._discard_candidate()
        detail = f"the lead is now {source_text(frame.source)} (was {source_text(self._source)})"
        if self._seg is not None:
            self._close(out, "sender_switch", detail)
        else:
            out.append(Notice("sender_switch", self._next_index, detail))
        self.stats["sender_changes"] += 1
        self._rate = None  # another rig may count at another rate

    def _to_candidate(self, frame: LeadFrame, reason: str, out: list[Output]) -> None:
        cand = self._cand
        if cand is not None and self._relation(None, cand.frames[-1][0], frame) != "next":
            if len(cand.frames) >= 2:  # a run under way: a stray frame does not break it
                self.stats[reason] += 1
                return
            self._discard_candidate()
            cand = None
        if cand is None:
            cand = self._cand = _Candidate(first_arrival=frame.arrival)
        cand.frames.append((frame, reason))
        cand.consecutive += 1
        cand.total += 1
        # Keep only what a switch would replay; older candidate frames are dropped now.
        while len(cand.frames) > self.resync_frames:
            _, why = cand.frames.popleft()
            self.stats["second_sender" if cand.reported else why] += 1
        lasted = (
            cand.first_arrival is None
            or frame.arrival is None
            or frame.arrival - cand.first_arrival >= RESYNC_S
        )
        if cand.consecutive >= self.resync_frames and lasted:
            seg = self._seg
            assert seg is not None
            first, why = cand.frames[0]
            if why == "pose_jump" and not cand.reported and self._continues(seg, first):
                # Counter and clock go on, only the body jumped (a looped take, a re-calibrated
                # rig): the same stream, followed in place. Closing the segment here would pad
                # its unit with held frames and push the partner's time ahead of the lead's.
                out.append(
                    Notice(
                        "lead_jump",
                        self._next_index,
                        f"the lead moved {_moved(seg.last, first):.2f} m at once",
                    )
                )
                self.stats["lead_jumps"] += 1
                self._cand = None
                for f, _ in cand.frames:
                    self._advance(f, out)
                return
            if cand.reported:
                kind, detail = "sender_switch", f"frames {first.frame}.. took over the lead"
            elif why == "pose_jump":
                kind, detail = "sender_restart", f"the lead moved {_moved(seg.last, first):.2f} m at once"
            elif why == "frame_jump":
                kind, detail = (
                    "sender_restart",
                    f"lead frame counter jumped from {seg.last.frame} to {first.frame}",
                )
            elif why == "time_jump":
                dt = first.time - seg.last.time
                kind, detail = "sender_restart", f"lead clock jumped {dt:+.2f} s"
            else:
                kind, detail = (
                    "sender_restart",
                    f"lead frame counter went from {seg.last.frame} to {first.frame}",
                )
            self._close(out, kind, detail)
            self.stats["sender_changes"] += 1
            self._cand = None
            frames = [f for f, _ in cand.frames]
            self._start(frames[0], out)
            for f in frames[1:]:
                self._advance(f, out)
        elif cand.total >= self.resync_frames and cand.consecutive < cand.total and not cand.reported:
            cand.reported = True
            out.append(
                Notice("second_sender", self._next_index, f"frames {frame.frame} interleave with this lead")
            )

    def _continues(self, seg: _Segment, first: LeadFrame) -> bool:
        """The candidate run goes on from the segment's counter and clock, within the gap."""
        return first.frame > seg.last.frame and seg.last.time < first.time <= seg.last.time + self.max_gap

    def _discard_candidate(self) -> None:
        if self._cand is not None:
            for _, why in self._cand.frames:
                self.stats["second_sender" if self._cand.reported else why] += 1
            self._cand = None


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class LeadUnit:
    """unit_frames consecutive model frames of lead (f, the model's cfg.unit_frames): one code unit."""

    index: int  # unit number: model frames index*f .. index*f+f-1
    frames: np.ndarray  # (f,) int64 model-frame indices
    times: np.ndarray  # (f,) float64 lead times
    joints: np.ndarray  # (f, 24, 3) float32
    held: np.ndarray  # (f,) bool, frames holding the last pose after the lead stopped
    segment: int
    step_after: float  # seconds from its last frame to the next unit's first (its pace's)


class UnitAssembler:
    """Collects model frames into units; a unit is complete after its last (unit_frames-th) frame."""

    def __init__(self, unit_frames: int) -> None:
        self.unit_frames = unit_frames
        self._frames: list[ModelFrame] = []

    def add(self, frame: ModelFrame) -> LeadUnit | None:
        """Add a frame; return the unit it completes, else None."""
        if frame.index % self.unit_frames == 0 or (
            self._frames and frame.index != self._frames[-1].index + 1
        ):
            self._frames = []
        if not self._frames and frame.index % self.unit_frames:
            return None  # joined mid-unit: wait for the next boundary
        self._frames.append(frame)
        if len(self._frames) < self.unit_frames:
            return None
        fs, self._frames = self._frames, []
        return LeadUnit(
            index=fs[0].index // self.unit_frames,
            frames=np.array([f.index for f in fs], dtype=np.int64),
            times=np.array([f.time for f in fs], dtype=np.float64),
            joints=np.stack([f.joints for f in fs]),
            held=np.array([f.held for f in fs], dtype=bool),
            segment=fs[0].segment,
            step_after=fs[-1].step,
        )
