"""A troupe: N partners around one lead in one batched pass, each dancing what it would dance alone."""

import itertools

import numpy as np
import pytest
from conftest import TINY_MODEL, cmu_take

from dany.engine.motion.files import read_npz, save_take
from dany.engine.motion.placement import TROUPE_GAP, slots
from dany.engine.motion.skeleton import torso_xz
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.offline import generate, troupe_of
from dany.engine.runtime.stream import StreamEngine
from dany.live.cli import main


@pytest.fixture(scope="module")
def model(tiny_model):
    return tiny_model


@pytest.fixture(scope="module")
def take():
    return cmu_take("take_10", 200)


def test_each_partner_dances_what_it_would_dance_alone(model, take):
    lambdas = [0.2, 0.5, 0.9]
    one = Controls(candidates=1)  # with several drafts, the one kept depends on where a partner stands
    _, _, troupe = generate(model, take.lead, take.music, one, partners=3, lambdas=lambdas, seed=4)
    _, _, apart = generate(model, take.lead, take.music, partners=3, lambdas=lambdas, seed=4, together=False)
    for i, lam in enumerate(lambdas):
        _, _, alone = generate(model, take.lead, take.music, Controls(lam=lam, candidates=1), seed=4 + i)
        member = [r.members[i] for r in troupe]
        assert [m.partner_codes for m in member] == [r.partner_codes for r in alone]
        assert [m.aligned for m in member] == [r.aligned for r in alone]
        # apart (batched solos, drafts and all), each is placed as it is alone: the same frames
        solo, _, _ = generate(model, take.lead, take.music, Controls(lam=lam), seed=4 + i)
        placed = np.concatenate([r.members[i].partner for r in apart])[: len(solo)]
        np.testing.assert_allclose(placed, solo, atol=1e-4)
    shares = [np.mean([r.members[i].aligned for r in troupe]) for i in range(3)]
    assert shares[0] < shares[1] < shares[2]  # each its own lambda


def test_troupe_stands_around_the_lead_apart(model, take):
    _, _, results = generate(model, take.lead, take.music, partners=4, seed=1)
    partners = [np.concatenate([p for p in [r.partners[i] for r in results]]) for i in range(4)]
    lead_gap = model.placement.min_gap
    for p in partners:
        assert np.linalg.norm(torso_xz(p) - torso_xz(take.lead), axis=-1).min() >= lead_gap - 1e-3
    for a, b in itertools.combinations(partners, 2):
        assert np.linalg.norm(torso_xz(a) - torso_xz(b), axis=-1).min() >= TROUPE_GAP - 1e-3
    # not all in one place: the troupe spreads around the lead
    bearings = [np.angle(complex(*(p[:, 0, [0, 2]] - take.lead[:, 0, [0, 2]]).mean(0))) for p in partners]
    assert np.ptp(bearings) > np.radians(45)
    assert slots(1) == [0.0] and slots(4) == pytest.approx(np.radians([-90, -30, 30, 90]))


def test_engine_refuses_bad_troupes(model):
    for kw, needle in (
        ({"partners": 0}, "partners must lie in 1..8"),
        ({"partners": 9}, "partners must lie in 1..8"),
        ({"partners": 2, "lambdas": [0.1, 0.2, 0.3]}, "one lambda or one per partner"),
        ({"partners": 2, "lambdas": [0.1, 1.5]}, "lambda must lie in"),
        ({"partners": 2, "seeds": [1]}, "one seed per partner"),
    ):
        with pytest.raises(ValueError, match=needle):
            StreamEngine(model, **kw)
    assert StreamEngine(model, partners=12, together=False).partners == 12  # batched solos: no floor limit


def test_troupe_file_round_trip_and_generate_cli(tmp_path, tiny_model_path, take, capsys):
    out = tmp_path / "troupe.npz"
    lead = tmp_path / "lead.npz"
    save_take(lead, take)
    args = ["generate", "--lead", str(lead), "--out", str(out), "--checkpoint", str(tiny_model_path)]
    assert main([*args, "--partners", "3", "--lambda", "0,0.5,1"]) == 0
    assert "3 partners (lambda 0, 0.5, 1)" in capsys.readouterr().out
    got = read_npz(out)
    assert got.troupe.shape == (len(take), 2, 24, 3) and got.troupe_aligned.shape == (len(take), 2)
    assert not got.aligned.any() and got.troupe_aligned[:, 1].all()  # lambda 0 and lambda 1
    with np.load(out) as f:
        np.testing.assert_array_equal(f["lambdas"], [0, 0.5, 1])
    retimed = read_npz(out, fps=60.0)
    assert retimed.troupe.shape[:2] == (len(retimed), 2) and len(retimed) == 2 * len(take)  # with the rest
    assert main([*args, "--partners", "3", "--lambda", "0.2,0.5"]) == 2
    assert "give one value or one per partner (3), got 2" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    np.savez(bad, lead=take.lead, fps=30.0, troupe=np.zeros((3, 5, 24, 3), np.float32))
    assert main(["view", str(bad), "--png", str(tmp_path / "x.png")]) == 2
    assert "troupe has shape (3, 5, 24, 3)" in capsys.readouterr().err


def test_troupe_of_a_single_partner_is_none(model, take):
    _, _, results = generate(model, take.lead[:40], None)
    assert troupe_of(results, 40) is None
    assert TINY_MODEL.window_units == 4  # the tests above run past a full window (200 frames)


def test_live_troupe_sends_records_holds_and_rests_every_partner(model, take, tmp_path):
    from pythonosc.osc_message import OscMessage

    from dany.live.osc_in import InputHandler, LeadFrame
    from dany.live.osc_out import PartnerSender
    from dany.live.recorder import Recorder
    from dany.live.session import LiveSession

    engine = StreamEngine(model, Controls(), seed=0, partners=3, lambdas=[0.0, 0.5, 1.0], traced=True)
    handler = InputHandler()
    rec = Recorder(tmp_path / "s.npz", 30.0, interval_s=None)
    session = LiveSession(engine, handler, recorder=rec, warmup=False)
    lead = take.lead

    def feed(start: int, stop: int) -> None:
        for k in range(start, stop):
            handler.frames.put(LeadFrame(k, k / 30.0, lead[k], arrival=k / 30.0))

    feed(0, 8)
    (first,) = session.tick(now=0.3)
    assert len(first.partners) == 3 and [m.lam for m in first.troupe] == [0.5, 1.0]
    feed(8, 32)  # three units at once: two held (every partner its last pose), the newest computed
    out = session.tick(now=1.1)
    assert [r.mode for r in out] == ["skipped", "skipped", "full"]
    for i in range(3):
        np.testing.assert_array_equal(out[0].partners[i], np.repeat(first.partners[i][-1:], 8, axis=0))
    rest = session.tick(now=3.0)  # the lead stopped: waiting units, each partner settling on its own
    assert rest and all(r.mode == "waiting" and len(r.partners) == 3 for r in rest)
    assert not np.allclose(rest[-1].partners[1], rest[-1].partners[2])
    rec.close()
    got = read_npz(tmp_path / "s.npz")
    units = [first, *out, *rest]
    np.testing.assert_array_equal(
        got.troupe, np.concatenate([np.stack(r.partners[1:], axis=1) for r in units])
    )
    assert got.troupe_aligned[:8, 1].all() and not got.aligned[:8].any()  # lambda 1 and lambda 0

    sent = []
    sender = PartnerSender(None, 30.0, clock=lambda: 0.0, send=sent.append)
    sender.push(first)
    sender.poll(sender.margin)  # the status, then frame 0 of every partner
    addresses = [OscMessage(d).address for d in sent]
    assert addresses == ["/engine/status", "/partner/joints", "/partner/1/joints", "/partner/2/joints"]
    sender.close()


def test_evaluation_batches_seeds_and_lambdas_into_solos_that_equal_single_runs(model, take):
    from dany.engine.evaluation.baselines import AblationEngine
    from dany.engine.evaluation.evaluate import EvalConfig, Runner
    from dany.engine.model.lam import aligned_units, seed_phase
    from dany.engine.runtime.offline import run_engine

    cfg = EvalConfig(lambdas=(0.0, 1.0), samples=2, methods=("dany", "no_dpgd"))
    runner = Runner(model, [take], [], cfg)
    for method, lam, seed in (("dany", 0.0, 1), ("dany", 0.6, 0), ("no_dpgd", 0.6, 1), ("dany", 0.3, 5)):
        ((partner, aligned),) = runner.run(method, lam, seed)
        controls = Controls(lam=lam)
        phase = [seed_phase(seed)]  # each seed copies the lead under its own lambda phase
        if method == "dany":
            engine = StreamEngine(model, controls, seed=seed, phases=phase)
        else:
            engine = AblationEngine(model, controls, without="dpgd", seed=seed, phases=phase)
        solo, solo_aligned, _ = run_engine(engine, take.lead, take.music)
        np.testing.assert_allclose(partner, solo, atol=1e-4)
        np.testing.assert_array_equal(aligned, solo_aligned)
        units = aligned_units(-(-len(take.lead) // 8), lam, phase=phase[0])
        np.testing.assert_array_equal(aligned, np.repeat(units, 8)[: len(aligned)])
    # one batch per method: every (lambda, seed) of the grid, plus the one asked off it
    assert {k for k in runner._cache if k[0] == "dany"} >= {
        ("dany", x, s) for x in (0.0, 0.5, 0.6, 1.0) for s in (0, 1)
    }
