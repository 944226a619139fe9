"""Traced kernels: the same partner as the eager engine, graphs made once, in the warm-up."""

import numpy as np
import pytest
import torch
from conftest import TINY_MODEL, cmu_take

from dany.engine.model.denoiser import attend
from dany.engine.model.tokens import newest_positions
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.kernels import Kernels, ShapeTraced
from dany.engine.runtime.offline import generate, run_engine
from dany.engine.runtime.stream import StreamEngine


@pytest.fixture(scope="module")
def model(tiny_model):
    return tiny_model


@pytest.fixture(scope="module")
def take():
    return cmu_take("take_10", 160)


def test_traced_engine_dances_what_the_eager_one_does(model, take):
    eager, _, eager_units = generate(model, take.lead, take.music, Controls(lam=0.5), seed=2)
    traced, _, traced_units = generate(model, take.lead, take.music, Controls(lam=0.5), seed=2, traced=True)
    assert [r.partner_codes for r in traced_units] == [r.partner_codes for r in eager_units]
    np.testing.assert_allclose(traced, eager, atol=1e-4)  # float rounding of the graphs (about 1e-6 m)


def test_warm_up_makes_every_graph_a_performance_needs(model, take):
    engine = StreamEngine(model, Controls(lam=0.5), seed=0, traced=True, partners=2)
    engine.warm_up(music=True)
    graphs = {name: len(fn.graphs) for name, fn in engine.kernels._graphs.items()}
    # 1 or 2 partners needing the models, with 1 or 4 drafts each; the troupe, 1 or 2 partners' drafts,
    # each also with the lead's guess decoded in the same call (forecasting may be switched on: /ctl/forecast);
    # DMTD's guidance in one pass (the distilled DMTD) and from its variants (a /ctl/alpha may need them)
    assert graphs == {"dpgd": 4, "dmtd": 4, "guided": 4, "encode": 1, "decode": 6}
    run_engine(engine, take.lead, take.music)  # past a full window (4 units), both own and aligned
    engine.set_controls(alpha=5.0)  # off the distilled DMTD's alpha: the variants' graphs are ready
    run_engine(engine, take.lead, take.music)
    assert {name: len(fn.graphs) for name, fn in engine.kernels._graphs.items()} == graphs


def test_a_failed_trace_runs_eagerly(caplog):
    owner = torch.nn.Linear(2, 2)
    fn = ShapeTraced(owner, lambda x: owner(x).detach().numpy())  # numpy out: a trace cannot hold it
    x = torch.ones(1, 2)
    np.testing.assert_allclose(fn(x), owner(x).detach().numpy())
    assert "tracing failed" in caplog.text and TINY_MODEL.window_units == 4


def test_warm_up_covers_a_forecasting_troupe_without_guidance(model, take):
    engine = StreamEngine(model, Controls(guidance=False), traced=True, partners=2, forecast=True)
    engine.warm_up(music=True)
    graphs = {name: len(fn.graphs) for name, fn in engine.kernels._graphs.items()}
    assert graphs["decode"] == 6  # the troupe's windows, 1 or 2 partners' 4 drafts; each with the lead's
    run_engine(engine, take.lead, take.music)
    assert {name: len(fn.graphs) for name, fn in engine.kernels._graphs.items()} == graphs


def test_the_kernels_predict_the_newest_unit_as_the_whole_window_would(model):
    """DPGD and DMTD run their last block on the newest unit's two tokens only (the stream holds
    the rest): the same predictions there as the full networks', zeros at the held tokens."""
    kernels = Kernels(model, traced=False)
    torch.manual_seed(0)
    n, c = model.cfg.window_units, model.cfg.vqvae.code_dim
    x, t = torch.randn(3, 2 * n, c), torch.tensor([10, 400, 900])
    selected, known = torch.randn(3, 2 * n, c), torch.rand(3, 2 * n) < 0.5
    newest = list(newest_positions(n))
    held = [i for i in range(2 * n) if i not in newest]
    full = model.dpgd(x, t, selected, known)
    out = kernels.dpgd(x, t, selected, known)
    torch.testing.assert_close(out[:, newest], full[:, newest], atol=1e-5, rtol=1e-5)
    assert (out[:, held] == 0).all() and (full[:, held] != 0).any()
    net = model.dmtd.net
    memory = net.memory(torch.randn(6, 3 * n, model.cfg.denoiser.dim))  # 2 condition variants per x_t
    full = net(x, t, memory=memory)
    out = kernels.dmtd(x, t, memory)
    assert out.shape == full.shape == (6, 2 * n, c)
    torch.testing.assert_close(out[:, newest], full[:, newest], atol=1e-5, rtol=1e-5)
    assert (out[:, held] == 0).all()


def test_attention_is_pytorchs_attention_written_out():
    """`attend` (two batched products, faster at a window's sizes) is scaled dot-product attention."""
    torch.manual_seed(0)
    q, k, v = torch.randn(12, 4, 16, 32), torch.randn(12, 4, 24, 32), torch.randn(12, 4, 24, 32)
    torch.testing.assert_close(
        attend(q, k, v), torch.nn.functional.scaled_dot_product_attention(q, k, v), atol=2e-6, rtol=1e-5
    )
    torch.manual_seed(1)
    dropped = attend(q, k, v, dropout=0.5)
    assert not torch.allclose(dropped, attend(q, k, v))


def test_a_long_lead_is_generated_with_graphs(model, take, monkeypatch):
    """`generate` traces the model calls for a lead of TRACE_FROM_S seconds or more, not for a shorter one."""
    from dany.engine.runtime import offline

    made = []

    class Recording(StreamEngine):
        def __init__(self, *args, traced=False, **kw):
            made.append(traced)
            super().__init__(*args, traced=traced, **kw)

    monkeypatch.setattr(offline, "StreamEngine", Recording)
    monkeypatch.setattr(offline, "TRACE_FROM_S", len(take) / model.cfg.fps)
    long, _, _ = offline.generate(model, take.lead, take.music, Controls(lam=0.5), seed=2)
    eager, _, _ = offline.generate(model, take.lead, take.music, Controls(lam=0.5), seed=2, traced=False)
    offline.generate(model, take.lead[:-1], take.music[:-1], Controls(lam=0.5), seed=2)
    assert made == [True, False, False]
    np.testing.assert_allclose(long, eager, atol=1e-4)
