"""`dany replay`: a recorded lead over OSC on loopback, received frame by frame."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dany.engine.motion.files import load_take, resample, save_take
from dany.engine.motion.take import Take
from dany.live.cli import main
from dany.live.lead_stream import LeadStream, ModelFrame
from dany.live.osc_in import InputHandler

ROOT = Path(__file__).resolve().parents[1]
TAKE = ROOT / "data" / "cmu_salsa" / "take_10.npz"
pytestmark = pytest.mark.skipif(not TAKE.exists(), reason="CMU takes not converted")


@pytest.fixture
def rx():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    yield sock
    sock.close()


def received(sock: socket.socket) -> list[bytes]:
    out = []
    try:
        while True:
            out.append(sock.recv(4096))
    except TimeoutError:
        return out


def replay(sock: socket.socket, *args: str) -> tuple[int, InputHandler]:
    port = sock.getsockname()[1]
    rc = main(["replay", str(TAKE), "--osc-out", f"127.0.0.1:{port}", "--quiet", *args])
    handler = InputHandler()
    for dgram in received(sock):
        handler.handle(dgram)
    return rc, handler


def test_replay_sends_every_frame_in_order(rx):
    rc, handler = replay(rx, "--duration", "1", "--speed", "4")
    assert rc == 0
    frames = handler.frames.drain()
    assert handler.stats.total_rejected == 0
    # 1 s of replay at 4x a 30 fps take: 120 frames, numbered and stamped from the start
    assert [f.frame for f in frames] == list(range(120))
    np.testing.assert_allclose([f.time for f in frames], np.arange(120) / 120.0, atol=1e-12)
    lead = load_take(TAKE).lead
    for f in frames[::17]:
        np.testing.assert_array_equal(f.joints, lead[f.frame])


def test_replay_resampled_rate_and_start_frame(rx):
    rc, handler = replay(rx, "--rate", "60", "--start-frame", "100", "--count", "12", "--speed", "4")
    assert rc == 0
    frames = handler.frames.drain()
    assert [f.frame for f in frames] == list(range(12))
    np.testing.assert_allclose([f.time for f in frames], np.arange(12) / 240.0, atol=1e-12)
    expected = resample(load_take(TAKE).lead[100:], 30.0, 60.0)[:12]
    np.testing.assert_array_equal(np.stack([f.joints for f in frames]), expected)


def test_replay_loops_with_continuing_counter(rx):
    rc, handler = replay(rx, "--start-frame", "295", "--loop", "--count", "12", "--speed", "8")
    frames = handler.frames.drain()
    assert rc == 0 and [f.frame for f in frames] == list(range(12))
    lead = load_take(TAKE).lead
    np.testing.assert_array_equal(frames[5].joints, lead[295])  # the loop starts over at --start-frame


def test_replay_into_lead_stream_gives_the_take_at_model_rate(rx):
    """Through the real parser and resampler: at 2x, every other sent frame is a model frame."""
    rc, handler = replay(rx, "--count", "24", "--speed", "2")
    stream = LeadStream(30.0, 8)
    out = [o for f in handler.frames.drain() for o in stream.push(f)]
    model = [o for o in out if isinstance(o, ModelFrame)]
    assert [m.index for m in model] == list(range(12))
    lead = load_take(TAKE).lead
    for m in model:
        np.testing.assert_allclose(m.joints, lead[2 * m.index], atol=1e-5)


@pytest.mark.parametrize(
    "args,message",
    [
        (["--osc-out", "localhost"], "port must be a number"),
        (["--speed", "0"], "--speed must be above 0"),
        (["--duration", "inf"], "--duration must be a positive number"),
        (["--start-frame", "100000"], "has 300 frames"),
        (["--count", "0"], "--count must be at least 1"),
        (["--music", "/nonexistent/song.wav"], "no such file"),
    ],
)
def test_user_mistakes_are_one_line(args, message, capsys):
    assert main(["replay", str(TAKE), "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_replay_never_loads_torch(rx):
    """In a fresh interpreter: `dany replay` sends the take without importing torch."""
    port = rx.getsockname()[1]
    argv = ["replay", str(TAKE), "--osc-out", f"127.0.0.1:{port}", "--duration", "0.2", "--quiet"]
    code = (
        "import sys\n"
        "from dany.live.cli import main\n"
        f"assert main({argv!r}) == 0\n"
        "print('torch' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
    assert len(received(rx)) == 6  # 0.2 s at 30 fps


def test_a_lead_in_millimetres_is_sent_with_a_warning(tmp_path, rx, capsys):
    take = load_take(TAKE)
    mm = tmp_path / "mm.npz"
    save_take(mm, Take("mm", take.lead[:10] * 1000.0, take.fps))
    port = rx.getsockname()[1]
    assert main(["replay", str(mm), "--osc-out", f"127.0.0.1:{port}", "--quiet", "--speed", "10"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is it in millimetres? dany expects metres" in err
    assert err.startswith(f"dany replay: warning: {mm}: the lead is ")
    assert len(received(rx)) == 10


def test_missing_file_is_one_line(capsys):
    assert main(["replay", "/nonexistent/take.npz"]) == 2
    assert "no such file" in capsys.readouterr().err


def test_view_shows_the_replay_in_a_window_under_xvfb(rx):
    """--view: the window on the main thread, the frames still all sent, the end closes it."""
    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run not installed (apt-get install xvfb)")
    port = rx.getsockname()[1]
    cmd = [sys.executable, "-m", "dany", "replay", str(TAKE), "--view", "--duration", "1", "--speed", "4"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        ["xvfb-run", "-a", *cmd, "--osc-out", f"127.0.0.1:{port}"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert "sent 120 frames" in done.stderr
    handler = InputHandler()
    for dgram in received(rx):
        handler.handle(dgram)
    assert [f.frame for f in handler.frames.drain()] == list(range(120))


def test_view_without_a_display_is_one_line(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["replay", str(TAKE), "--quiet", "--view", "--count", "1", "--osc-out", "127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "dany replay: error:" in err
