"""Lead frames at the sender's rate -> model-rate frames, resampled by timestamp.

`LeadStream` turns `LeadFrame`s arriving at any rate (24-120 Hz, jittery, with drops)
into frames at exactly t0 + k / model_fps on the sender's clock, by linear interpolation
between the two input frames that bracket each model time. Short gaps are bridged by
that interpolation; a longer silence ends the segment ("stopped"), and the next frame
starts a new one with a new time origin. Frames whose counter or time does not advance
are dropped; a run of them that is consistent among itself is another sender (reported)
or the same sender restarted (reported, then followed). Segments always end on a unit
boundary: the last unit is completed by holding the last pose, so the engine can finish it.

Pure and deterministic: time comes only from the frames (and `poll(now)`); it is owned by
one thread (the engine's) and not locked.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field

import numpy as np

from dany.live.osc_in import LeadFrame

_EPS = 1e-9  # seconds; absorbs rounding when a model time lands exactly on an input frame


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class ModelFrame:
    """One lead pose at a model-frame instant."""

    index: int  # global model-frame index; increases by one, across segments too
    time: float  # the instant on the lead's clock
    joints: np.ndarray  # (24, 3) float32
    segment: int  # increases after each stop or sender change
    held: bool = False  # the lead had stopped: the last pose, held to complete the unit


@dataclass(frozen=True)
class Notice:
    """Something the engine and the user should know about the lead stream."""

    kind: str  # stopped | resumed | sender_restart | second_sender | sender_switch
    index: int  # the model-frame index it applies from
    detail: str = ""


Output = ModelFrame | Notice


@dataclass
class _Segment:
    t0: float  # lead time of model frame k = 0
    last: LeadFrame
    last_joints: np.ndarray  # (24, 3) float64
    k: int = 0  # next model frame within the segment


@dataclass
class _Candidate:
    """Frames that do not continue the current stream but do continue one another."""

    frames: collections.deque = field(default_factory=collections.deque)
    consecutive: int = 0  # candidate frames since the current stream last advanced
    total: int = 0
    reported: bool = False  # already reported as a second sender


class LeadStream:
    """Resamples lead frames by timestamp to model_fps, bridging gaps and rejecting disorder."""

    def __init__(
        self, model_fps: float, unit_frames: int, *, max_gap: float = 0.5, resync_frames: int = 4
    ) -> None:
        if model_fps <= 0:
            raise ValueError(f"model_fps must be positive, got {model_fps}")
        if unit_frames < 1:
            raise ValueError(f"unit_frames must be at least 1, got {unit_frames}")
        if max_gap <= 0:
            raise ValueError(f"max_gap must be positive, got {max_gap}")
        if resync_frames < 2:
            raise ValueError(f"resync_frames must be at least 2, got {resync_frames}")
        self.model_fps = float(model_fps)
        self.unit_frames = unit_frames  # the model's cfg.unit_frames: segments end on a unit boundary
        self.max_gap = float(max_gap)
        self.resync_frames = resync_frames
        # accepted | out_of_order | second_sender | stops | sender_changes
        self.stats: collections.Counter[str] = collections.Counter()
        self._next_index = 0
        self._segment = -1
        self._seg: _Segment | None = None
        self._cand: _Candidate | None = None
        self._stopped = False

    @property
    def streaming(self) -> bool:
        """True while a segment is open (the lead is sending)."""
        return self._seg is not None

    @property
    def dropped(self) -> int:
        """Input frames dropped so far (out of order or from another sender)."""
        return self.stats["out_of_order"] + self.stats["second_sender"]

    @property
    def pending(self) -> int:
        """Input frames held while deciding whether they are a restarted sender."""
        return 0 if self._cand is None else len(self._cand.frames)

    def push(self, frame: LeadFrame) -> list[Output]:
        """Take one input frame; return the model frames and notices it completes, in order."""
        out: list[Output] = []
        seg = self._seg
        if seg is None:
            self._discard_candidate()
            self._start(frame, out)
            return out
        relation = self._relation(seg.last, frame)
        if relation == "next":
            if self._cand is not None:
                self._cand.consecutive = 0
            self._advance(frame, out)
        elif relation == "gap":
            self._close(out, "stopped", f"no lead for {frame.time - seg.last.time:.2f} s")
            self._discard_candidate()
            self._start(frame, out)
        else:
            self._to_candidate(frame, out)
        return out

    def poll(self, now: float) -> list[Output]:
        """Close the segment when no frame has arrived for max_gap (`now` on the arrival clock)."""
        out: list[Output] = []
        seg = self._seg
        if seg is not None and seg.last.arrival is not None and now - seg.last.arrival > self.max_gap:
            self._close(out, "stopped", f"no lead for {now - seg.last.arrival:.2f} s")
            self._discard_candidate()
        return out

    def stop(self) -> list[Output]:
        """End the current segment now (completing its unit), e.g. on /ctl/reset or shutdown."""
        out: list[Output] = []
        if self._seg is not None:
            self._close(out, "stopped", "stream ended")
        self._discard_candidate()
        return out

    def _relation(self, ref: LeadFrame, frame: LeadFrame) -> str:
        """'next' continues ref, 'gap' continues it after a pause, 'jump' does not continue it."""
        dt = frame.time - ref.time
        if frame.frame <= ref.frame or dt <= 0:
            return "jump"
        if dt <= self.max_gap:
            return "next"
        # The lead clock leapt ahead but the packets did not pause: a clock jump, not a pause.
        arrivals_known = frame.arrival is not None and ref.arrival is not None
        if arrivals_known and frame.arrival - ref.arrival < self.max_gap:
            return "jump"
        return "gap"

    def _emit(self, seg: _Segment, joints: np.ndarray, out: list[Output], held: bool = False) -> None:
        t = seg.t0 + seg.k / self.model_fps
        out.append(ModelFrame(self._next_index, t, joints.astype(np.float32), self._segment, held))
        self._next_index += 1
        seg.k += 1

    def _start(self, frame: LeadFrame, out: list[Output]) -> None:
        if self._stopped:
            out.append(Notice("resumed", self._next_index, f"lead frame {frame.frame}"))
            self._stopped = False
        self._segment += 1
        joints = frame.joints.astype(np.float64)
        self._seg = _Segment(t0=frame.time, last=frame, last_joints=joints)
        self.stats["accepted"] += 1
        self._emit(self._seg, joints, out)

    def _advance(self, frame: LeadFrame, out: list[Output]) -> None:
        seg = self._seg
        assert seg is not None
        joints = frame.joints.astype(np.float64)
        span = frame.time - seg.last.time
        while seg.t0 + seg.k / self.model_fps <= frame.time + _EPS:
            w = min(max((seg.t0 + seg.k / self.model_fps - seg.last.time) / span, 0.0), 1.0)
            self._emit(seg, seg.last_joints + w * (joints - seg.last_joints), out)
        seg.last, seg.last_joints = frame, joints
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

    def _to_candidate(self, frame: LeadFrame, out: list[Output]) -> None:
        cand = self._cand
        if cand is None or self._relation(cand.frames[-1], frame) != "next":
            self._discard_candidate()
            cand = self._cand = _Candidate()
        cand.frames.append(frame)
        cand.consecutive += 1
        cand.total += 1
        # Keep only what a switch would replay; older candidate frames are dropped now.
        while len(cand.frames) > self.resync_frames:
            cand.frames.popleft()
            self.stats["second_sender" if cand.reported else "out_of_order"] += 1
        if cand.consecutive >= self.resync_frames:
            kind = "sender_switch" if cand.reported else "sender_restart"
            first = cand.frames[0]
            self._close(out, kind, f"lead frame counter went from {self._seg.last.frame} to {first.frame}")
            self.stats["sender_changes"] += 1
            self._cand = None
            self._start(cand.frames[0], out)
            for f in list(cand.frames)[1:]:
                self._advance(f, out)
        elif cand.total >= self.resync_frames and not cand.reported:
            cand.reported = True
            out.append(
                Notice("second_sender", self._next_index, f"frames {frame.frame} interleave with this lead")
            )

    def _discard_candidate(self) -> None:
        if self._cand is not None:
            reason = "second_sender" if self._cand.reported else "out_of_order"
            self.stats[reason] += len(self._cand.frames)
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
        )
