"""The output side attacked with real processes on loopback: a rig already streaming when
`dany live` starts, and `dany live --record` killed with SIGKILL (then started again)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from dany.live.addresses import LEAD_ADDRESS
from dany.live.e2e import end_to_end, follow_stderr
from dany.live.osc_out import encode_joints
from dany.live.recorder import chunk_dir

ROOT = Path(__file__).resolve().parents[1]
TAKE = ROOT / "data" / "cmu_salsa" / "take_10.npz"
pytestmark = pytest.mark.skipif(not TAKE.exists(), reason="CMU takes not converted")


def test_a_rig_already_streaming_when_live_starts_gets_the_steady_latency(tiny_model_path):
    """It used to cost 624 ms of latency for the whole session (bench, lead after start: 287)."""
    live_args = ["--checkpoint", str(tiny_model_path), "--threads", "1"]
    r = end_to_end(TAKE, seconds=6, rate=60.0, live_args=live_args, fps=30.0, lead_first=True)
    assert r["in_order"]
    print(
        f"rig streaming before start: latency median {r['latency_median_ms']:.0f} ms, p99 {r['latency_p99_ms']:.0f}"
    )
    # one unit (267 ms) less a frame, the tiny model's compute and the margin; not a backlog
    assert r["latency_median_ms"] < 330, r["latency_median_ms"]
    late = np.array(r["latency_samples_ms"])
    assert np.percentile(late[len(late) // 2 :], 99) < 360


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _live(record: Path, port: int, model: Path) -> tuple[subprocess.Popen, list[str], threading.Event]:
    cmd = [sys.executable, "-m", "dany", "live", "--osc-in", f"127.0.0.1:{port}", "--osc-out", "127.0.0.1:9"]
    cmd += ["--audio", "none", "--quiet", "--checkpoint", str(model), "--record", str(record)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    lines, ready = follow_stderr(proc)
    return proc, lines, ready


def test_sigkill_before_ten_seconds_loses_at_most_two_and_the_next_start_recovers(tiny_model_path, tmp_path):
    from dany.engine.motion.files import load_take

    lead = load_take(TAKE, 30.0).lead
    record = tmp_path / "show.npz"
    port = _free_port()
    proc, lines, ready = _live(record, port, tiny_model_path)
    try:
        assert ready.wait(60), "".join(lines)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            start = time.monotonic()
            for k in range(120):  # 4 s of lead
                time.sleep(max(0.0, start + k / 30 - time.monotonic()))
                s.sendto(encode_joints(LEAD_ADDRESS, k, k / 30, lead[k]), ("127.0.0.1", port))
        proc.send_signal(signal.SIGKILL)  # no clean end: no join, no last flush
        proc.wait(10)
    finally:
        proc.kill()
    chunks = sorted(chunk_dir(record).glob("chunk_*.npz"))
    assert chunks and not record.exists()  # the first flush came within 2 s of the first unit
    proc, lines, ready = _live(record, _free_port(), tiny_model_path)  # the next start, same path
    try:
        assert ready.wait(60), "".join(lines)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0
    finally:
        proc.kill()
    said = [line for line in lines if "recovered an interrupted recording" in line]
    assert len(said) == 1 and said[0].startswith("live: "), "".join(lines)
    (recovered,) = tmp_path.glob("show.recovered-*.npz")
    with np.load(recovered) as f:
        frames = int((~f["held"]).sum())
        lead_units = f["unit_mode"] != "waiting"
        # the latency of each unit's first frame, from the recording alone (the soak reads it so)
        latency = (f["unit_due_s"] - f["unit_arrival_s"])[lead_units] + 7 / 30
        late = (f["unit_ready_s"] > f["unit_due_s"])[lead_units]
    assert 0.24 < np.nanmedian(latency) < 0.36, latency
    assert late.sum() <= 2
    assert frames >= 120 - 2 * 30 - 16, frames  # at most the last 2 s (and the unit in progress) lost
    assert not chunk_dir(record).exists()
