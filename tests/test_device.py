"""One device boundary: --device is checked once, and the engine runs wholly on that device."""

import copy

import numpy as np
import pytest
import torch
from conftest import CMU, TINY_MODEL

from dany.engine.errors import UserError
from dany.engine.model.danymodel import DanyModel
from dany.engine.motion.files import read_npz
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.device import resolve_device
from dany.engine.runtime.stream import StreamEngine


def test_resolve_cpu():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(" CPU ") == torch.device("cpu")


@pytest.mark.parametrize("text", ["tpu", "meta", "", "cuda:x", "cpu:1", "gpu"])
def test_unknown_devices_are_user_errors(text):
    with pytest.raises(UserError) as err:
        resolve_device(text)
    assert str(err.value) == f"unknown device {text!r}: use cpu or cuda[:N]"


def test_absent_cuda_is_a_user_error(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(UserError, match=r"^--device cuda: no CUDA device here$"):
        resolve_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("cuda") == torch.device("cuda")
    assert resolve_device("cuda:0") == torch.device("cuda:0")
    with pytest.raises(UserError, match=r"^--device cuda:1: this machine has 1 CUDA device"):
        resolve_device("cuda:1")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
def test_cuda_engine_matches_cpu(monkeypatch):
    # TF32 convolutions (cuDNN's default) would round enough to flip a nearest code now and then;
    # TF32 matmuls are off by default.
    monkeypatch.setattr(torch.backends.cudnn, "allow_tf32", False)
    torch.manual_seed(0)
    model = DanyModel(TINY_MODEL).eval()  # random weights
    f, units = TINY_MODEL.unit_frames, 6
    lead = read_npz(CMU / "take_10.npz").lead[: units * f]
    music = np.random.default_rng(0).normal(size=(units * f, TINY_MODEL.music_dim)).astype(np.float32)
    out = {}
    for device in ("cpu", "cuda"):
        engine = StreamEngine(copy.deepcopy(model), Controls(lam=0.5), seed=3, device=device)
        assert next(engine.model.parameters()).device.type == device
        out[device] = [engine.step(lead[k : k + f], music[k : k + f]) for k in range(0, units * f, f)]
    for c, g in zip(out["cpu"], out["cuda"], strict=True):
        assert isinstance(g.partner, np.ndarray) and g.aligned == c.aligned
        np.testing.assert_allclose(g.partner, c.partner, atol=1e-3)
