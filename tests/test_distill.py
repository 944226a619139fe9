"""Guidance in one pass: the distilled DMTD's target is the composed guidance the engine runs, its
training moves it there, and the engine uses it only where it was distilled (alpha, chi)."""

import dataclasses

import numpy as np
import pytest
import torch
from conftest import CMU, TINY_MODEL

from dany.engine.model.danymodel import DanyModel
from dany.engine.model.diffusion import cosine_alphas_cumprod
from dany.engine.model.dmtd import composed_prediction
from dany.engine.model.guidance import compose
from dany.engine.motion.files import read_npz
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.stream import StreamEngine
from dany.engine.training.codepool import CodeWindows
from dany.engine.training.diffusion_stage import fit_statistics
from dany.engine.training.distill_stage import distill_step, schedule_timesteps, start_from_teacher
from dany.engine.training.pipeline import DISTILLED

DISTILLED_MODEL = dataclasses.replace(TINY_MODEL, distilled=DISTILLED)


def _random_window(b=3, n=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    c, d = TINY_MODEL.vqvae.code_dim, TINY_MODEL.music_dim
    x_t = torch.randn(b, 2 * n, c, generator=g)
    lead = torch.randn(b, 2 * n, c, generator=g)
    aligned = torch.rand(b, n, generator=g) < 0.5
    music = torch.randn(b, n, TINY_MODEL.unit_frames, d, generator=g)
    t = torch.tensor([999, 400, 10])[:b]
    return x_t, t, lead, aligned, music


def test_the_distillation_target_is_the_four_variants_composed():
    torch.manual_seed(0)
    dmtd = DanyModel(TINY_MODEL).dmtd.eval()
    x_t, t, lead, aligned, music = _random_window()
    no = torch.zeros(3, dtype=torch.bool)
    yes = ~no
    with torch.no_grad():
        u, l, m, lm = (
            dmtd(x_t, t, lead, aligned, music, dl, dm)
            for dl, dm in ((yes, yes), (no, yes), (yes, no), (no, no))
        )
        phi = torch.cat([aligned, aligned], 1)[..., None].float()
        want = compose(u, l, m, lm, phi, 9.0, 0.9)
        got = composed_prediction(dmtd, x_t, t, lead, aligned, music, no, 9.0, 0.9)
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
        # a window composed "without music" is the composition with no music at all
        u0, l0 = (dmtd(x_t, t, lead, aligned, None, dl, yes) for dl in (yes, no))
        quiet = composed_prediction(dmtd, x_t, t, lead, aligned, music, yes, 9.0, 0.9)
        torch.testing.assert_close(quiet, compose(u0, l0, u0, l0, phi, 9.0, 0.9), atol=1e-5, rtol=1e-5)
    assert (want - lm).abs().mean() > 0.1  # guidance moves the prediction: the student has work to do


def test_distillation_moves_the_student_towards_the_teacher(tiny_data):
    torch.manual_seed(0)
    model = DanyModel(DISTILLED_MODEL)
    fit_statistics(model, tiny_data.train)
    model.load_state_dict(
        start_from_teacher({k: v for k, v in model.state_dict().items() if not k.startswith("guided.")})
    )
    codes = CodeWindows(model, tiny_data.train, TINY_MODEL.window_units)
    batch = torch.utils.data.default_collate([codes[i] for i in range(8)])
    step = distill_step(model, cosine_alphas_cumprod(), schedule_timesteps(0.8))

    def loss():
        return step(model, batch, torch.Generator().manual_seed(1))["total"]  # same t, noise, masks

    opt = torch.optim.Adam(model.guided.parameters(), lr=3e-3)
    teacher = [p.detach().clone() for p in model.dmtd.parameters()]
    before = float(loss().detach())
    for _ in range(30):
        opt.zero_grad()
        loss().backward()
        opt.step()
    after = float(loss().detach())
    assert after < 0.5 * before, (before, after)
    assert all(torch.equal(a, b) for a, b in zip(teacher, model.dmtd.parameters(), strict=True))


def test_the_schedule_timesteps_are_the_engines():
    visited = set(schedule_timesteps(0.8).tolist())
    assert {799, 599, 400, 200} <= visited  # the live default: 4 steps from strength 0.8
    assert 999 in visited and all(0 <= v < 1000 for v in visited)


def _dance(model, controls, units=8):
    f = TINY_MODEL.unit_frames
    lead = read_npz(CMU / "take_10.npz").lead[: units * f]
    music = np.random.default_rng(0).normal(size=(units * f, TINY_MODEL.music_dim)).astype(np.float32)
    engine = StreamEngine(model, controls, seed=3)
    return [engine.step(lead[k : k + f], music[k : k + f]) for k in range(0, units * f, f)]


def _rows(module):
    """Batch sizes of every forward of `module` (its memory's rows: one per variant and draft)."""
    seen = []
    module.register_forward_pre_hook(
        lambda _m, _a, kw: seen.append(len(kw["memory"][0][0])), with_kwargs=True
    )
    return seen


@pytest.mark.parametrize("candidates", [1, 4])
def test_the_engine_guides_in_one_pass_where_the_student_was_distilled(tiny_model, candidates):
    model = DanyModel.from_payload(tiny_model.payload(), "tiny")  # hooks on a copy
    assert model.distilled_for(*DISTILLED)
    student, teacher = _rows(model.guided.net), _rows(model.dmtd.net)
    results = _dance(model, Controls(lam=0.5, candidates=candidates))
    assert student and not teacher
    assert max(student) <= candidates  # one row a draft, not three
    assert any(not r.aligned for r in results)
    assert {r.guidance for r in results} == {"one-pass"}  # what /engine/status says


@pytest.mark.parametrize(
    "changes", [{"alpha": 5.0}, {"chi": 0.5}, {"distilled": False}], ids=["alpha", "chi", "asked-off"]
)
def test_elsewhere_the_engine_composes_the_variants_as_without_a_student(tiny_model, changes):
    model = DanyModel.from_payload(tiny_model.payload(), "tiny")
    student = _rows(model.guided.net)
    ctl = Controls(lam=0.5, candidates=1, **changes)
    with_student = _dance(model, ctl)
    plain = _dance(model.without_student(), ctl)
    assert not student
    assert {r.guidance for r in with_student} == {"variants"}
    for a, b in zip(with_student, plain, strict=True):
        assert a.partner_codes == b.partner_codes and np.allclose(a.partner, b.partner)


def test_the_student_changes_what_the_partner_dances(tiny_model):
    """The one-pass partner is the student's own: not the exact one bit for bit (tiny, barely trained
    models differ most), yet the same kind of output."""
    fast = _dance(tiny_model, Controls(lam=0.5, candidates=1))
    exact = _dance(tiny_model, Controls(lam=0.5, candidates=1, distilled=False))
    assert any(a.partner_codes != b.partner_codes for a, b in zip(fast, exact, strict=True))
    assert all(
        np.isfinite(r.partner).all() and r.partner.shape == e.partner.shape
        for r, e in zip(fast, exact, strict=True)
    )


def test_a_model_file_keeps_its_student(tmp_path, tiny_model):
    path = tmp_path / "m.pt"
    tiny_model.save(path)
    loaded = DanyModel.load(path)
    assert loaded.cfg.distilled == DISTILLED and loaded.guided is not None
    for a, b in zip(loaded.guided.parameters(), tiny_model.guided.parameters(), strict=True):
        assert torch.equal(a, b)
    plain = tmp_path / "plain.pt"
    tiny_model.without_student().save(plain)
    assert DanyModel.load(plain).guided is None and not DanyModel.load(plain).distilled_for(*DISTILLED)


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        ([], "guidance in one pass (distilled at alpha 9, chi 0.9)"),
        (["--exact-guidance"], "guidance from DMTD's variants"),
        (["--alpha", "5"], "guidance from DMTD's variants"),
        (["--no-guidance"], "no guidance"),
    ],
)
def test_generate_says_how_it_guided(tmp_path, tiny_model_path, capsys, extra, says):
    from dany.live.cli import main

    out = tmp_path / "p.npz"
    argv = [
        "generate",
        "--lead",
        str(CMU / "take_10.npz"),
        "--out",
        str(out),
        "--checkpoint",
        str(tiny_model_path),
    ]
    assert main([*argv, "--steps", "1", *extra]) == 0
    assert says in capsys.readouterr().out and out.exists()
