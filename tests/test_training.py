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


def test_the_partner_side_holds_the_followers_unless_roles_are_swapped(tiny_data):
    torch.manual_seed(0)
    model = DanyModel(TINY_MODEL)
    model.vqvae.eval()
    fit_statistics(model, tiny_data.train)
    takes = [t for t in tiny_data.train if len(t) >= TINY_MODEL.window_units * TINY_MODEL.unit_frames]
    follow = CodeWindows(model, takes, TINY_MODEL.window_units)
    both = CodeWindows(model, takes, TINY_MODEL.window_units, swap_roles=True)
    assert len(follow.items) == 2 * len(takes) and len(both.items) == 4 * len(takes)  # x mirror (x swap)
    followers = model.dancer_codes(takes)[1::2]  # (lead, partner) per take
    partner_codes = {tuple(model.vqvae.codes(z[None])[0].flatten().tolist()) for z in followers}
    unmirrored = [follow.items[2 * i][1] for i in range(len(takes))]
    assert {tuple(c.flatten().tolist()) for c in unmirrored} == partner_codes
    leads_as_partners = [both.items[4 * i + 2][1] for i in range(len(takes))]  # swapped, not mirrored
    assert not {tuple(c.flatten().tolist()) for c in leads_as_partners} & partner_codes


def test_pipeline_writes_resumable_checkpoints(tmp_path, tiny_data):
    from dany.engine.training.pipeline import run_stage

    cfg = tiny_pipeline(steps=3)
    run_stage("vqvae", tiny_data, cfg, tmp_path, resume=False)
    first = torch.load(tmp_path / "vqvae.pt", weights_only=True)
    assert first["train"]["step"] == 3
    more = tiny_pipeline(steps=5)
    run_stage("vqvae", tiny_data, more, tmp_path, resume=True)
    assert torch.load(tmp_path / "vqvae.pt", weights_only=True)["train"]["step"] == 5


def test_a_stage_trains_on_top_of_a_model_file(tmp_path, tiny_model_path, capsys):
    """`dany train distill --from MODEL.pt`: the VQ-VAE, DPGD, DMTD and their statistics are the
    file's, bit for bit; only the one-pass student is trained again. A second start into the same
    run folder is refused in one line, before any work."""
    import shutil

    from conftest import CMU

    from dany.live.cli import main

    data = tmp_path / "takes"
    data.mkdir()
    for name in ("take_10", "take_12"):
        shutil.copy(CMU / f"{name}.npz", data / f"{name}.npz")
    run = tmp_path / "run"
    argv = ["train", "distill", "--from", str(tiny_model_path), "--run-dir", str(run), "--data", str(data)]
    argv += ["--music", str(tmp_path / "no-music"), "--steps", "3", "--batch-size", "4"]
    assert main(argv) == 0
    assert "from " in capsys.readouterr().out
    source, made = DanyModel.load(tiny_model_path), DanyModel.load(run / "model.pt")
    assert made.cfg == source.cfg
    kept = {k: v for k, v in source.state_dict().items() if not k.startswith("guided.")}
    assert all(torch.equal(v, made.state_dict()[k]) for k, v in kept.items())
    student = [k for k in source.state_dict() if k.startswith("guided.")]
    assert any(not torch.equal(source.state_dict()[k], made.state_dict()[k]) for k in student)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "vqvae.pt exists" in err and len(err.strip().splitlines()) == 1
    assert main(["train", "all", "--from", str(tiny_model_path), "--run-dir", str(tmp_path / "r2")]) == 2
