"""A live source fed by OSC: `/lead/joints`, `/partner/joints` and `/engine/status`.

The receive thread only parses and swaps the newest frame into a `LiveSource`;
older frames are dropped, since the window only ever draws the latest.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from dany.engine.motion.skeleton import NUM_JOINTS
from dany.viewer.window import LiveSource

JOINT_FLOATS = NUM_JOINTS * 3
OFFSET_WINDOW_S = 2.0  # how long a lead-clock offset sample stays in the estimate


@dataclass(frozen=True)
class JointsMessage:
    """One frame of joints from OSC."""

    frame: int
    time: float  # seconds on the lead's clock
    joints: np.ndarray  # (24, 3) float32


def parse_joints(args: tuple) -> JointsMessage | None:
    """Turn `/lead/joints` or `/partner/joints` arguments into a frame; None if malformed."""
    if len(args) != 2 + JOINT_FLOATS:
        return None
    frame, t, *coords = args
    if isinstance(frame, bool) or not isinstance(frame, int) or not isinstance(t, int | float):
        return None
    try:
        joints = np.asarray(coords, np.float32).reshape(NUM_JOINTS, 3)
    except (TypeError, ValueError):
        return None
    return JointsMessage(frame=frame, time=float(t), joints=joints)


def parse_status(args: tuple) -> dict:
    """Fields of `/engine/status` (unit index, aligned, compute ms, lambda, dropped inputs).

    Missing or ill-typed arguments are left out and extra ones ignored, so a newer
    engine that says more still shows what this viewer understands.
    """
    names = ("unit", "aligned", "compute_ms", "lam", "dropped")
    kinds = ((int,), (bool, int), (int, float), (int, float), (int,))
    status = {}
    for name, kind, value in zip(names, kinds, args, strict=False):
        if isinstance(value, kind) and not (isinstance(value, bool) and bool not in kind):
            status[name] = value
    return status


class OscSource(LiveSource):
    """Listens on (host, port) for the couple's OSC streams and keeps the latest frames."""

    def __init__(self, host: str, port: int, *, clock=time.monotonic):
        from pythonosc.dispatcher import Dispatcher

        super().__init__()
        self.clock = clock
        self.dropped = 0  # malformed messages
        # (local receive time - lead time) samples: the lead's clock against ours
        self._offsets: list[tuple[float, float]] = []
        self.dispatcher = Dispatcher()
        self.dispatcher.map("/lead/joints", self.on_lead)
        self.dispatcher.map("/partner/joints", self.on_partner)
        self.dispatcher.map("/engine/status", self.on_status)
        self.host, self.port = host, port
        self._server = None
        self._thread: threading.Thread | None = None

    def start(self) -> OscSource:
        """Bind the UDP port and serve on a daemon thread."""
        from pythonosc.osc_server import BlockingOSCUDPServer

        self._server = BlockingOSCUDPServer((self.host, self.port), self.dispatcher)
        self.port = self._server.server_address[1]  # the real one when 0 was asked
        self._thread = threading.Thread(target=self._server.serve_forever, name="osc-view", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and free the port."""
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def on_lead(self, _address: str, *args) -> None:
        """Handle `/lead/joints`."""
        msg = parse_joints(args)
        if msg is None:
            self.dropped += 1
            return
        now = self.clock()
        self._offsets = [(t, o) for t, o in self._offsets if now - t < OFFSET_WINDOW_S]
        self._offsets.append((now, now - msg.time))
        self.update(lead=msg.joints, frame=msg.frame, time=msg.time)

    def on_partner(self, _address: str, *args) -> None:
        """Handle `/partner/joints`; its time is in the lead's time base, which gives the latency."""
        msg = parse_joints(args)
        if msg is None:
            self.dropped += 1
            return
        fields = {"partner": msg.joints}
        if self._offsets:
            # the smallest offset is the lead message that travelled fastest: the least jitter
            offset = min(o for _, o in self._offsets)
            fields["latency_ms"] = 1000.0 * (self.clock() - offset - msg.time)
        self.update(**fields)

    def on_status(self, _address: str, *args) -> None:
        """Handle `/engine/status`: lambda and whether the current unit is aligned."""
        status = parse_status(args)
        fields = {k: status[k] for k in ("lam",) if k in status}
        if "aligned" in status:
            fields["aligned"] = bool(status["aligned"])
        if fields:
            self.update(**fields)


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'HOST:PORT' or 'PORT' into (host, port); raises ValueError with a readable message."""
    host, _, port = text.rpartition(":")
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host or default_host, int(port)
