import pytest
import torch

from dany.engine.model.diffusion import (
    cosine_alphas_cumprod,
    ddim_step,
    ddim_timesteps,
    inpaint,
    q_sample,
    sample,
)


def toy(x, t):
    # diffusers-style toy model, here as an x0 prediction
    return x * t.view(-1, 1, 1) / (t.view(-1, 1, 1) + 1)


def test_timesteps_any_count_from_1_to_50():
    for n in (1, 2, 4, 10, 50):
        ts = ddim_timesteps(n)
        assert len(ts) == n and ts[0] == 999 and ts == sorted(ts, reverse=True) and len(set(ts)) == n
    assert ddim_timesteps(4, strength=0.5)[0] == 499


def test_ddim_step_hand_computation():
    abar = torch.tensor([0.9, 0.5])
    x_t = torch.tensor([1.0])
    x0 = torch.tensor([0.5])
    eps = (1.0 - 0.5**0.5 * 0.5) / 0.5**0.5
    expected = 0.9**0.5 * 0.5 + 0.1**0.5 * eps
    assert torch.allclose(ddim_step(x_t, x0, 1, 0, abar), torch.tensor([expected]))
    assert torch.equal(ddim_step(x_t, x0, 1, None, abar), x0)


def test_ddim_is_deterministic_for_a_seed():
    abar = cosine_alphas_cumprod()
    outs = []
    for _ in range(2):
        g = torch.Generator().manual_seed(3)
        x = torch.randn(2, 4, 3, generator=g)
        outs.append(sample(toy, x, ddim_timesteps(10), abar))
    assert torch.equal(outs[0], outs[1])
    g = torch.Generator().manual_seed(4)
    other = sample(toy, torch.randn(2, 4, 3, generator=g), ddim_timesteps(10), abar)
    assert not torch.allclose(outs[0], other)


def test_q_sample_endpoints():
    abar = cosine_alphas_cumprod()
    x0 = torch.ones(1, 2, 2)
    noise = torch.full((1, 2, 2), 3.0)
    assert torch.allclose(q_sample(x0, torch.tensor([0]), noise, abar), x0, atol=0.05)
    assert torch.allclose(q_sample(x0, torch.tensor([999]), noise, abar), noise, atol=0.01)


def test_inpainting_keeps_known_tokens():
    abar = cosine_alphas_cumprod()
    known = torch.full((1, 4, 2), 7.0)
    mask = torch.tensor([True, True, False, False]).view(1, 4, 1)
    out = sample(inpaint(toy, known, mask), torch.randn(1, 4, 2), ddim_timesteps(5), abar)
    assert torch.equal(out[:, :2], known[:, :2])
    assert not torch.allclose(out[:, 2:], known[:, 2:])


def toy_x0(x, t):
    # a fixed deterministic x0 prediction that depends on both x_t and t
    s = t.view(-1, 1, 1).float() / 1000
    return torch.tanh(x) * (1 - s) + 0.25 * s


def test_ddim_timesteps_exact():
    assert ddim_timesteps(4) == [999, 749, 500, 250]
    assert ddim_timesteps(4, strength=0.5) == [499, 374, 250, 125]
    assert ddim_timesteps(3, strength=0.8) == [799, 533, 266]
    assert ddim_timesteps(1) == [999]
    assert ddim_timesteps(1, strength=0.001) == [0]


def test_ddim_loop_pinned_numbers():
    # Pinned from this code and checked against a float64 numpy re-implementation of
    # the cosine schedule and the DDIM (eta = 0) update; a changed formula moves them.
    abar = cosine_alphas_cumprod()
    noise = torch.randn(2, 6, 3, generator=torch.Generator().manual_seed(0))
    out = sample(toy_x0, noise, ddim_timesteps(4), abar)
    assert out.sum().item() == pytest.approx(5.774894, abs=1e-4)
    assert out.abs().mean().item() == pytest.approx(0.350794, abs=1e-4)


def test_ddim_inpainting_loop_pinned_numbers():
    # As the stream engine refines: noise known codes to strength 0.5, denoise with tokens pinned.
    abar = cosine_alphas_cumprod()
    noise = torch.randn(2, 6, 3, generator=torch.Generator().manual_seed(0))
    known = torch.linspace(-1, 1, 36).reshape(2, 6, 3)
    mask = torch.tensor([True, True, False, True, False, False]).view(1, 6, 1)
    ts = ddim_timesteps(4, strength=0.5)
    x = q_sample(known, torch.full((2,), ts[0]), noise, abar)
    out = sample(inpaint(toy_x0, known, mask), x, ts, abar)
    pinned = mask.expand_as(out)
    assert torch.equal(out[pinned], known[pinned])
    assert out[~pinned].sum().item() == pytest.approx(0.794598, abs=1e-4)
    assert out[~pinned].abs().mean().item() == pytest.approx(0.317423, abs=1e-4)
