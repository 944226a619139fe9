"""End-to-end latency on loopback: `dany replay` -> (timing proxy) -> `dany live` -> here.

The proxy stamps the arrival of every lead frame before forwarding it, and the
partner frames carry the lead time of the instant they belong to, so latency is
the partner frame's arrival minus the arrival of the lead data that completed
that instant. Everything runs on this machine's monotonic clock.
"""

from __future__ import annotations

import bisect
import contextlib
import re
import select
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from pythonosc.osc_message import OscMessage

from dany.live.osc_out import PLACED_IN_TIME

PLACED = re.compile(rf"(\d+) of (\d+) {PLACED_IN_TIME}")


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    return s


def _peak_rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def follow_stderr(proc: subprocess.Popen) -> tuple[list[str], threading.Event]:
    """A `dany live` child's stderr lines as they come (on a thread), and an event set once it
    says it is listening."""
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        for line in proc.stderr:
            lines.append(line)
            if "listening on" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    return lines, ready


def _wait_listening(proc: subprocess.Popen, timeout: float) -> list[str]:
    lines, ready = follow_stderr(proc)
    if not ready.wait(timeout):
        proc.kill()
        raise RuntimeError("dany live did not start: " + "".join(lines[-5:]).strip())
    return lines


def end_to_end(
    take: Path,
    *,
    seconds: float,
    rate: float | None,
    live_args: list[str],
    fps: float,
    warmup_frames: int = 16,
    lead_first: bool = False,
) -> dict:
    """Run replay and live as processes; return latency and pacing statistics (seconds).

    lead_first: the rig is already streaming (a looping replay) when `dany live` starts, as
    on stage; otherwise (as `dany bench`) the replay starts once live listens. Either way
    `seconds` of lead are measured from the moment live listens.
    """
    proxy, out = _socket(), _socket()
    live_in = _socket()
    live_port = live_in.getsockname()[1]
    live_in.close()  # the live process binds it
    cmd = [
        sys.executable,
        "-m",
        "dany.live.cli",
        "live",
        "--osc-in",
        f"127.0.0.1:{live_port}",
        "--osc-out",
        f"127.0.0.1:{out.getsockname()[1]}",
        "--audio",
        "none",
        "--quiet",
        "--duration",
        str(seconds + 30),
        *live_args,
    ]
    replay_cmd = [
        sys.executable,
        "-m",
        "dany.live.cli",
        "replay",
        str(take),
        "--osc-out",
        f"127.0.0.1:{proxy.getsockname()[1]}",
        "--quiet",
    ]
    replay_cmd += ["--loop", "--duration", str(seconds + 150)] if lead_first else ["--duration", str(seconds)]
    if rate:
        replay_cmd += ["--rate", str(rate)]
    lead_times: list[float] = []
    lead_arrivals: list[float] = []
    partner: list[tuple[int, float, float]] = []
    replay = None
    if lead_first:
        replay = subprocess.Popen(replay_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stop_lead = threading.Event()

    def forward() -> None:
        # the proxy: stamps each lead frame's arrival, then hands it on to live (even before it listens)
        while not stop_lead.is_set():
            ready, _, _ = select.select([proxy], [], [], 0.05)
            if ready:
                dgram = proxy.recv(65536)
                arrival = time.monotonic()
                with contextlib.suppress(OSError):  # live is not listening yet: the rig streams on
                    proxy.sendto(dgram, ("127.0.0.1", live_port))
                msg = OscMessage(dgram)
                lead_times.append(float(msg.params[1]))
                lead_arrivals.append(arrival)

    forwarder = threading.Thread(target=forward, daemon=True)
    forwarder.start()
    live = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        lines = _wait_listening(live, 120)
    except RuntimeError:
        if replay is not None:
            replay.kill()
        raise
    listening = time.monotonic()
    if replay is None:
        replay = subprocess.Popen(replay_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    done_at: float | None = None
    while True:
        now = time.monotonic()
        if done_at is None and (replay.poll() is not None or (lead_first and now - listening > seconds)):
            done_at = now
            if replay.poll() is None:
                replay.send_signal(2)
        if done_at is not None and now - done_at > 1.5:
            break
        ready, _, _ = select.select([out], [], [], 0.05)
        if ready:
            dgram = out.recv(65536)
            arrival = time.monotonic()
            msg = OscMessage(dgram)
            if msg.address == "/partner/joints":
                partner.append((int(msg.params[0]), float(msg.params[1]), arrival))
    stop_lead.set()
    forwarder.join(2)
    rss = _peak_rss_mb(live.pid)
    live.send_signal(2)
    try:
        live.wait(30)
    except subprocess.TimeoutExpired:
        live.kill()
    try:
        replay.wait(10)
    except subprocess.TimeoutExpired:
        replay.kill()
    proxy.close()
    out.close()
    if not partner:
        raise RuntimeError("no partner frames arrived: " + "".join(lines[-5:]).strip())
    latency = []
    order = np.argsort(lead_times, kind="stable")
    times_sorted = np.asarray(lead_times)[order]
    arrivals_sorted = np.asarray(lead_arrivals)[order]
    for _, t, arrival in partner[warmup_frames:]:
        i = bisect.bisect_left(times_sorted, t - 1e-6)
        # the lead data that completed this instant; waiting frames after the lead ended have none
        if i < len(times_sorted) and times_sorted[i] - t < 0.1:
            latency.append(arrival - arrivals_sorted[i])
    gaps = np.diff([p[2] for p in partner[warmup_frames:]])
    jitter = gaps - 1.0 / fps
    frames = [p[0] for p in partner]
    times = [p[1] for p in partner]
    lat = np.array(latency)
    placed = [re.search(PLACED, line) for line in lines]
    placed = [m for m in placed if m]
    return {
        "lead_first": lead_first,
        "lead_frames_sent": len(lead_times),
        "partner_frames": len(partner),
        "in_order": bool(np.all(np.diff(frames) > 0) and np.all(np.diff(times) > 0)),
        "skipped_slots": int(np.sum(np.maximum(np.diff(frames) - 1, 0))),
        "warmup_frames_excluded": warmup_frames,
        "latency_median_ms": float(np.median(lat) * 1000),
        "latency_p99_ms": float(np.percentile(lat, 99) * 1000),
        "latency_min_ms": float(lat.min() * 1000),
        # a forecasting partner can arrive before the lead frame of its instant: how far either way
        "latency_abs_median_ms": float(np.median(np.abs(lat)) * 1000),
        "latency_abs_p99_ms": float(np.percentile(np.abs(lat), 99) * 1000),
        "latency_samples_ms": (lat * 1000).round(2).tolist(),
        "pacing_interval_median_ms": float(np.median(gaps) * 1000),
        "pacing_jitter_median_abs_ms": float(np.median(np.abs(jitter)) * 1000),
        "pacing_jitter_p99_abs_ms": float(np.percentile(np.abs(jitter), 99) * 1000),
        "live_peak_rss_mb": rss,
        # forecasting: the share of frames made a unit early that went out placed against the lead
        # frame of their instant (the rest went out as first made, placed against a guess)
        "forecast_placed_in_time": int(placed[-1][1]) / int(placed[-1][2]) if placed else None,
    }
