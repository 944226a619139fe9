"""Where dany's OSC traffic goes: the addresses, the default ports and HOST:PORT parsing.

Imports nothing but the standard library, so the command line can build its options
(and `dany replay` its sockets) without the rest of the live side.
"""

from __future__ import annotations

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 9010  # dany live listens here for /lead/joints and /ctl/*
DEFAULT_OUT_PORT = 9011  # and sends /partner/joints and /engine/status here
DEFAULT_VMC_PORT = 39539  # VMC: where performers send and receivers listen (dany live --vmc-in)
DEFAULT_VMC_OUT_PORT = 39540  # dany's VMC partner, beside a VMC performer on the same machine
LEAD_ADDRESS = "/lead/joints"
PARTNER_ADDRESS = "/partner/joints"
STATUS_ADDRESS = "/engine/status"
BEAT_ADDRESS = "/music/beat"  # a beat of the music, now: dany live's beats while they come


def partner_address(i: int) -> str:
    """Where partner i of a troupe goes: partner 0 on /partner/joints, the others on /partner/<i>/joints."""
    return PARTNER_ADDRESS if i == 0 else f"/partner/{i}/joints"


def parse_address(text: str, default_host: str = DEFAULT_HOST, *, listen: bool = False) -> tuple[str, int]:
    """'HOST:PORT', '[IPv6]:PORT' or 'PORT' as (host, port); ValueError with a clear message.

    With `listen`, port 0 is allowed: the system picks a free port.
    """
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
    low = 0 if listen else 1
    if not port.isdigit() or not low <= int(port) <= 65535:
        raise ValueError(f"{text!r}: port must be a number from {low} to 65535")
    return host, int(port)


def parse_destinations(text: str) -> list[tuple[str, int]]:
    """'HOST:PORT[,HOST:PORT...]' as a list of (host, port); ValueError with a clear message."""
    items = [s for s in text.split(",") if s.strip()]
    if not items:
        raise ValueError(f"{text!r}: expected HOST:PORT[,HOST:PORT]")
    return [parse_address(s) for s in items]
