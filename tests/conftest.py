"""Shared fixtures and helpers: a tiny model trained for a few steps on two real CMU takes, OSC packets,
the one-line-error check."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest
import torch
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from dany.engine.model.danymodel import ModelConfig
from dany.engine.model.denoiser import DenoiserConfig
from dany.engine.model.vqvae import VQVAEConfig
from dany.engine.training.loop import TrainConfig
from dany.engine.training.pipeline import STAGES, PipelineConfig, prepare_data, run_stage

ROOT = Path(__file__).resolve().parent.parent
CMU = ROOT / "data" / "cmu_salsa"


def osc_message(address: str, *args) -> bytes:
    """One OSC message (argument types as python-osc infers them: float -> f, int -> i, str -> s)."""
    builder = OscMessageBuilder(address)
    for a in args:
        builder.add_arg(a)
    return builder.build().dgram


def osc_bundle(*messages: bytes) -> bytes:
    """An immediate OSC bundle of messages."""
    builder = OscBundleBuilder(IMMEDIATELY)
    for m in messages:
        builder.add_content(OscMessage(m))
    return builder.build().dgram


def one_line_error(capsys, *needles: str) -> str:
    """The command's stderr: one line, no traceback anywhere, holding every needle."""
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in captured.err + captured.out
    for needle in needles:
        assert needle in err, err
    return err


def udp() -> socket.socket:
    """A UDP socket bound to a free loopback port."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def free_port() -> int:
    """A loopback UDP port free a moment ago (for a child process to bind)."""
    with udp() as s:
        return s.getsockname()[1]


class Collector:
    """A UDP socket keeping every datagram with its arrival time, on a thread."""

    def __init__(self) -> None:
        self.sock = udp()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.got: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.got.append((time.monotonic(), self.sock.recv(65536)))
            except TimeoutError:
                continue

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


TINY_MODEL = ModelConfig(
    window_units=4,
    vqvae=VQVAEConfig(codebook_size=32, code_dim=16, hidden=32, res_blocks=1),
    denoiser=DenoiserConfig(dim=32, layers=1, heads=2),
)


def tiny_pipeline(steps: int = 20) -> PipelineConfig:
    train = TrainConfig(steps=steps, batch_size=8, lr=1e-3, warmup=5, checkpoint_every=1000)
    return PipelineConfig(model=TINY_MODEL, vqvae=train, dpgd=train, dmtd=train, distill=train)


@pytest.fixture(autouse=True)
def _one_thread():
    # Two cores shared with other work: one torch thread avoids OpenMP spin contention. Before every
    # test, since a command run in-process sets its own (`dany evaluate`: every core).
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_data():
    """Two short CMU takes for training and one held out, with percussion music."""
    data = prepare_data(CMU, 30.0, ["take_05"])
    data.train = [t for t in data.train if t.name in ("take_10", "take_12")]
    return data


def cmu_take(name: str, frames: int):
    """A CMU take cut to its first `frames` frames, with percussion on its footwork beat."""
    from dany.engine.motion.files import read_npz
    from dany.engine.music.takemusic import features_for

    take = read_npz(CMU / f"{name}.npz")
    take.lead, take.partner = take.lead[:frames], take.partner[:frames]
    take.music = features_for(take)
    return take


@pytest.fixture(scope="session")
def tiny_model(tiny_model_path):
    """The tiny model, loaded once (tests must not change it)."""
    from dany.engine.model.danymodel import DanyModel

    return DanyModel.load(tiny_model_path)


@pytest.fixture(scope="session")
def tiny_model_path(tmp_path_factory, tiny_data) -> Path:
    """A tiny model file trained for a few steps per stage (seconds, not minutes), its one-pass
    guidance (the distilled DMTD) included, as `dany train all` makes it."""
    run = tmp_path_factory.mktemp("tiny_run")
    cfg = tiny_pipeline()
    for stage in STAGES:
        model = run_stage(stage, tiny_data, cfg, run, resume=False)
    path = run / "model.pt"
    model.save(path)
    return path
