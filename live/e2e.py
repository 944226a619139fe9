"""End-to-end latency on loopback: `dany replay` -> (timing proxy) -> `dany live` -> here.

The proxy stamps the arrival of every lead frame before forwarding it, and the
partner frames carry the lead time of the instant they belong to, so latency is
the partner frame's arrival minus the arrival of the lead data that completed
that instant. Everything runs on this machine's monotonic clock.
"""

from __future__ import annotations

import bisect
import select
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from pythonosc.osc_message import OscMessage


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


def _wait_listening(proc: subprocess.Popen, timeout: float) -> list[str]:
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        for line in proc.stderr:
            lines.append(line)
            if "listening on" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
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
) -> dict:
    """Run replay and live as processes; return latency and pacing statistics (seconds)."""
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
    live = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    lines = _wait_listening(live, 120)
    replay_cmd = [
        sys.executable,
        "-m",
        "dany.live.cli",
        "replay",
        str(take),
        "--osc-out",
        f"127.0.0.1:{proxy.getsockname()[1]}",
        "--duration",
        str(seconds),
        "--quiet",
    ]
    if rate:
        replay_cmd += ["--rate", str(rate)]
    replay = subprocess.Popen(replay_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    lead_times: list[float] = []
    lead_arrivals: list[float] = []
    partner: list[tuple[int, float, float]] = []
    done_at: float | None = None
    while True:
        now = time.monotonic()
        if done_at is None and replay.poll() is not None:
            done_at = now
        if done_at is not None and now - done_at > 1.5:
            break
        ready, _, _ = select.select([proxy, out], [], [], 0.05)
        for s in ready:
            dgram = s.recv(65536)
            arrival = time.monotonic()
            if s is proxy:
                live_in_addr = ("127.0.0.1", live_port)
                proxy.sendto(dgram, live_in_addr)
                msg = OscMessage(dgram)
                lead_times.append(float(msg.params[1]))
                lead_arrivals.append(arrival)
            else:
                msg = OscMessage(dgram)
                if msg.address == "/partner/joints":
                    partner.append((int(msg.params[0]), float(msg.params[1]), arrival))
    rss = _peak_rss_mb(live.pid)
    live.send_signal(2)
    try:
        live.wait(30)
    except subprocess.TimeoutExpired:
        live.kill()
    proxy.close()
    out.close()
    if not partner:
        raise RuntimeError("no partner frames arrived: " + "".join(lines[-5:]).strip())
    latency = []
    for _, t, arrival in partner[warmup_frames:]:
        i = bisect.bisect_left(lead_times, t - 1e-6)
        if i < len(lead_times):
            latency.append(arrival - lead_arrivals[i])
    gaps = np.diff([p[2] for p in partner[warmup_frames:]])
    jitter = gaps - 1.0 / fps
    frames = [p[0] for p in partner]
    lat = np.array(latency)
    return {
        "lead_frames_sent": len(lead_times),
        "partner_frames": len(partner),
        "in_order": bool(np.all(np.diff(frames) == 1)),
        "warmup_frames_excluded": warmup_frames,
        "latency_median_ms": float(np.median(lat) * 1000),
        "latency_p99_ms": float(np.percentile(lat, 99) * 1000),
        "latency_min_ms": float(lat.min() * 1000),
        "latency_samples_ms": (lat * 1000).round(2).tolist(),
        "pacing_interval_median_ms": float(np.median(gaps) * 1000),
        "pacing_jitter_median_abs_ms": float(np.median(np.abs(jitter)) * 1000),
        "pacing_jitter_p99_abs_ms": float(np.percentile(np.abs(jitter), 99) * 1000),
        "live_peak_rss_mb": rss,
    }
