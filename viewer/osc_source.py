"""A live source fed by OSC: `/lead/joints`, `/partner/joints` and `/engine/status`.

The receive thread only parses, with the live input's strict parser (a malformed
message is rejected and counted as `dany live` would), and swaps the newest frame
into a `LiveSource`; older frames are dropped, since the window only draws the latest.
"""

from __future__ import annotations

import math
import threading
import time

from dany.engine.runtime.controls import MAX_PARTNERS
from dany.engine.runtime.unit import UnitResult
from dany.live.addresses import LEAD_ADDRESS, PARTNER_ADDRESS, STATUS_ADDRESS, partner_address
from dany.live.osc_in import (
    LeadFrame,
    OscServer,
    RawDispatcher,
    Rejected,
    osc_messages,
    parse_joints,
    parse_status,
    read_header,
)
from dany.viewer.window import LiveSource

OFFSET_WINDOW_S = 2.0  # how long a lead-clock offset sample stays in the estimate
TROUPE_ADDRESSES = {partner_address(i): i for i in range(1, MAX_PARTNERS)}  # /partner/<i>/joints


def parse_view_message(dgram: bytes) -> tuple[str, LeadFrame | UnitResult] | Rejected:
    """One message of dany's traffic as (address, frame or status), with live's strict rules."""
    header = read_header(dgram)
    if isinstance(header, Rejected):
        return header
    address, tags, offset = header
    if address in (LEAD_ADDRESS, PARTNER_ADDRESS) or address in TROUPE_ADDRESSES:
        result = parse_joints(dgram, tags, offset)
    elif address == STATUS_ADDRESS:
        result = parse_status(dgram, tags, offset)
    else:
        return Rejected("unknown_address", address[:64])
    return result if isinstance(result, Rejected) else (address, result)


class OscSource(LiveSource):
    """Listens on (host, port) for the couple's OSC streams and keeps the latest frames."""

    def __init__(self, host: str, port: int, *, clock=time.monotonic):
        super().__init__()
        self.clock = clock
        self.dropped = 0  # malformed messages (other addresses are ignored)
        self._troupe: dict[int, object] = {}  # a troupe's partners after the first, by number
        # (local receive time - lead time) samples: the lead's clock against ours
        self._offsets: list[tuple[float, float]] = []
        self.dispatcher = RawDispatcher(self.handle)
        self.host, self.port = host, port
        self._server: OscServer | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> OscSource:
        """Bind the UDP port and serve on a daemon thread."""
        self._server = OscServer((self.host, self.port), self.dispatcher)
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

    def handle(self, dgram: bytes, _source=None) -> None:
        """Handle one datagram (a message or a bundle); never raises."""
        try:
            for message in osc_messages(dgram):
                result = message if isinstance(message, Rejected) else parse_view_message(message)
                if isinstance(result, Rejected):
                    self.dropped += result.reason != "unknown_address"
                    continue
                address, value = result
                if address == LEAD_ADDRESS:
                    self.on_lead(value)
                elif address == PARTNER_ADDRESS:
                    self.on_partner(value)
                elif address in TROUPE_ADDRESSES:
                    self.on_troupe(TROUPE_ADDRESSES[address], value)
                else:
                    self.on_status(value)
        except Exception:  # the receive thread must survive any datagram
            self.dropped += 1

    def on_lead(self, msg: LeadFrame) -> None:
        """A `/lead/joints` frame."""
        now = self.clock()
        self._offsets = [(t, o) for t, o in self._offsets if now - t < OFFSET_WINDOW_S]
        self._offsets.append((now, now - msg.time))
        self.update(lead=msg.joints, frame=msg.frame, time=msg.time)

    def on_partner(self, msg: LeadFrame) -> None:
        """A `/partner/joints` frame; its time is in the lead's time base, which gives the latency."""
        fields = {"partner": msg.joints}
        if self._offsets:
            # the smallest offset is the lead message that travelled fastest: the least jitter
            offset = min(o for _, o in self._offsets)
            fields["latency_ms"] = 1000.0 * (self.clock() - offset - msg.time)
        self.update(**fields)

    def on_troupe(self, i: int, msg: LeadFrame) -> None:
        """A `/partner/<i>/joints` frame: partner i of a troupe."""
        self._troupe[i] = msg.joints
        self.update(troupe=tuple(self._troupe[k] for k in sorted(self._troupe)))

    def on_status(self, status: UnitResult) -> None:
        """`/engine/status`: lambda, whether the current unit is aligned, the music's tempo."""
        tempo = status.tempo_bpm if math.isfinite(status.tempo_bpm) else None
        error = (
            status.forecast_error_mm if status.forecast and math.isfinite(status.forecast_error_mm) else None
        )
        self.update(lam=status.lam, aligned=status.aligned, tempo_bpm=tempo, forecast_error_mm=error)
