"""A few training steps lower each stage's loss (on a fixed batch, fixed noise)."""

import torch
from conftest import TINY_MODEL, tiny_pipeline

from dany.engine.model.danymodel import DanyModel
from dany.engine.model.diffusion import cosine_alphas_cumprod
from dany.engine.training.codepool import CodeWindows
from dany.engine.training.dataset import Augment, PairWindows
from dany.engine.training.diffusion_stage import dmtd_step, dpgd_step, fit_statistics
from dany.engine.training.vqvae_stage import vqvae_loss


def _batch(takes, frames):
    data = PairWindows(takes, frames, augment=Augment())
    return torch.utils.data.default_collate([data[i] for i in range(8)])


def _improves(params, loss_of, steps=30, lr=3e-3):
    opt = torch.optim.Adam(params, lr=lr)
    before = float(loss_of()["total"].detach())
    for _ in range(steps):
        opt.zero_grad()
        loss_of()["total"].backward()
        opt.step()
    after = float(loss_of()["total"].detach())
    return before, after


def test_a_few_steps_lower_every_loss(tiny_data):
    torch.manual_seed(0)
    model = DanyModel(TINY_MODEL)
    frames = TINY_MODEL.window_units * TINY_MODEL.unit_frames
    batch = _batch(tiny_data.train, frames)

    model.vqvae.train()
    before, after = _improves(model.vqvae.parameters(), lambda: vqvae_loss(model.vqvae, batch, None))
    assert after < 0.7 * before, (before, after)
    model.vqvae.eval()
    fit_statistics(model, tiny_data.train)

    codes = CodeWindows(model, tiny_data.train, TINY_MODEL.window_units)
    batch = torch.utils.data.default_collate([codes[i] for i in range(8)])
    abar = cosine_alphas_cumprod()
    for name, make in (("dpgd", dpgd_step), ("dmtd", dmtd_step)):
        step = make(model, abar)
        part = getattr(model, name)

        def loss(step=step):
            return step(model, batch, torch.Generator().manual_seed(1))  # same t, noise and masks

        before, after = _improves(part.parameters(), loss)
        assert after < 0.7 * before, (name, before, after)


def test_pipeline_writes_resumable_checkpoints(tmp_path, tiny_data):
    from dany.engine.training.pipeline import run_stage

    cfg = tiny_pipeline(steps=3)
    run_stage("vqvae", tiny_data, cfg, tmp_path, resume=False)
    first = torch.load(tmp_path / "vqvae.pt", weights_only=True)
    assert first["train"]["step"] == 3
    more = tiny_pipeline(steps=5)
    run_stage("vqvae", tiny_data, more, tmp_path, resume=True)
    assert torch.load(tmp_path / "vqvae.pt", weights_only=True)["train"]["step"] == 5
