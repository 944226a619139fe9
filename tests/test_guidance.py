import torch

from dany.engine.model.guidance import compose, guided


def _preds():
    u = torch.tensor([[[1.0, 2.0]], [[0.0, 0.0]]]).reshape(1, 2, 2)
    l = torch.tensor([[3.0, 2.0], [1.0, 1.0]])[None]
    m = torch.tensor([[1.0, 4.0], [2.0, -1.0]])[None]
    lm = torch.tensor([[5.0, 5.0], [0.0, 3.0]])[None]
    phi = torch.tensor([1.0, 0.0]).reshape(1, 2, 1)  # token 0 aligned, token 1 not
    return u, l, m, lm, phi


def test_formula_against_hand_computation():
    u, l, m, lm, phi = _preds()
    out = compose(u, l, m, lm, phi, alpha=2.0, chi=0.5)
    # token 0 (aligned): u + 2 * (0.5 * (lm - u) + 0.5 * (l - u))
    #   = [1,2] + 2 * (0.5*[4,3] + 0.5*[2,0]) = [1,2] + [6,3] = [7,5]
    # token 1 (free):    u + 2 * (0.5 * (lm - u) + 0.5 * (m - u))
    #   = [0,0] + 2 * (0.5*[0,3] + 0.5*[2,-1]) = [2, 2]
    assert torch.allclose(out, torch.tensor([[[7.0, 5.0], [2.0, 2.0]]]))


def test_alpha_zero_is_unconditional():
    u, l, m, lm, phi = _preds()
    assert torch.equal(compose(u, l, m, lm, phi, alpha=0.0, chi=0.9), u)


def test_chi_one_is_joint_term_only():
    u, l, m, lm, phi = _preds()
    out = compose(u, l, m, lm, phi, alpha=3.0, chi=1.0)
    assert torch.allclose(out, u + 3.0 * (lm - u))


def test_batched_wrapper_calls_four_variants_in_one_pass():
    calls = []

    def forward4(x, t):
        calls.append(x.shape[0])
        # a toy denoiser whose four variants differ by a constant: 0, 1, 2, 3
        return x + torch.arange(4.0).repeat_interleave(x.shape[0] // 4).view(-1, 1, 1)

    x = torch.zeros(1, 2, 2)
    phi = torch.tensor([1.0, 0.0]).reshape(1, 2, 1)
    out = guided(forward4, phi, alpha=1.0, chi=0.0)(x, torch.zeros(1, dtype=torch.long))
    assert calls == [4]
    # chi=0, alpha=1: aligned token -> l = 1, free token -> m = 2
    assert torch.allclose(out[0, :, 0], torch.tensor([1.0, 2.0]))
