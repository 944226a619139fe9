import numpy as np
import torch
from conftest import CMU, TINY_MODEL

from dany.engine.model.danymodel import DanyModel
from dany.engine.model.guidance import compose
from dany.engine.motion.files import read_npz
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.stream import StreamEngine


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


def test_engine_batched_guidance_equals_sequential():
    """The condition variants in one batched pass give what one pass per variant gives; a unit
    copied from the lead (aligned, pinned) needs no pass, and an own unit no lead-only variant."""
    torch.manual_seed(0)
    model = DanyModel(TINY_MODEL).eval()  # random weights: nothing to train
    f, units = TINY_MODEL.unit_frames, 6
    lead = read_npz(CMU / "take_10.npz").lead[: units * f]
    music = np.random.default_rng(0).normal(size=(units * f, TINY_MODEL.music_dim)).astype(np.float32)
    passes = []
    model.dmtd.net.register_forward_pre_hook(
        lambda _m, args, kwargs: passes.append((args[0].shape[0], len(kwargs["memory"][0][0]))),
        with_kwargs=True,
    )
    outs = {}
    for batched in (True, False):
        engine = StreamEngine(model, Controls(lam=0.5, candidates=1), seed=3, batch_guidance=batched)
        outs[batched] = [engine.step(lead[k : k + f], music[k : k + f]) for k in range(0, units * f, f)]
    own = sum(not r.aligned for r in outs[True])
    assert 0 < own < units
    steps = own * Controls().steps
    # batched: one pass per step, the x_t widened to 3 variants (none, music, both); then one per variant
    assert passes == [(1, 3)] * steps + [(1, 1)] * (3 * steps)
    for a, b in zip(outs[True], outs[False], strict=True):
        assert a.partner_codes == b.partner_codes
        np.testing.assert_allclose(a.partner, b.partner, atol=1e-5)
    assert all(r.partner_codes == r.lead_codes for r in outs[True] if r.aligned)
