"""`dany evaluate` end to end on the tiny model, and the baselines' known answers."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import cmu_take

from dany.engine.evaluation.baselines import (
    AblationEngine,
    NearestNeighbour,
    copy_lead,
    mirror_lead,
    random_walk,
    run_engine,
    used_codes,
)
from dany.engine.evaluation.evaluate import METHODS, METRICS, EvalConfig, Runner, find_run
from dany.engine.evaluation.metrics import canonical_pose
from dany.engine.model.danymodel import DanyModel
from dany.engine.motion.files import save_take
from dany.engine.motion.skeleton import mirror, torso_xz
from dany.engine.motion.take import Take
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.offline import generate
from dany.live.cli import main


def _piece(take: Take, start: int, n: int, name: str) -> Take:
    sl = slice(start, start + n)
    return Take(name, take.lead[sl], take.fps, take.partner[sl], take.music[sl])


@pytest.fixture(scope="module")
def folders(tmp_path_factory, tiny_data) -> tuple[Path, Path]:
    """Two short held-out takes (with music) and one short training pair, as .npz folders."""
    root = tmp_path_factory.mktemp("eval_data")
    held, train = root / "held", root / "train"
    source = tiny_data.held_out[0]
    save_take(held / "a.npz", _piece(source, 0, 100, "a"))
    save_take(held / "b.npz", _piece(source, 200, 92, "b"))
    save_take(train / "t.npz", _piece(tiny_data.train[0], 0, 160, "t"))
    return held, train


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory, tiny_model_path, folders) -> Path:
    held, train = folders
    out = tmp_path_factory.mktemp("eval_out")
    rc = main(
        [
            "evaluate",
            "--checkpoint",
            str(tiny_model_path),
            "--data",
            str(held),
            "--train-data",
            str(train),
            "--lambdas",
            "0,1",
            "--samples",
            "2",
            "--steps",
            "2",
            "--dpgd-steps",
            "1",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def model(tiny_model_path) -> DanyModel:
    return DanyModel.load(tiny_model_path)


def test_metrics_json_has_every_method_and_metric(evaluated):
    results = json.loads((evaluated / "metrics.json").read_text())
    assert {r["method"] for r in results["runs"]} == set(METHODS)
    for run in results["runs"]:
        assert set(run["metrics"]) == set(METRICS)
    assert results["settings"]["held_out"] == ["a", "b"]
    assert results["settings"]["fps"] == 30.0
    # DanY at the study's lambdas and both tables'; ablations at 0.6 only
    assert sorted(r["lambda"] for r in results["runs"] if r["method"] == "dany") == [0.0, 0.5, 0.6, 1.0]
    assert [r["lambda"] for r in results["runs"] if r["method"] == "no_dmtd"] == [0.6]


def test_report_has_the_three_tables_and_plots(evaluated):
    report = (evaluated / "report.md").read_text()
    for title in (
        "Table 3",
        "Table 4",
        "Table 5",
        "Partner quality",
        "Seam ratio",
        "Facing (°)",
        "Lower bound",
        "w/o DMTD",
        "w/o DPGD",
        "Held-out takes: a",
    ):
        assert title in report
    pngs = sorted(p.name for p in evaluated.glob("*.png"))
    assert "lambda_mfid.png" in pngs and len(pngs) >= 5
    assert (evaluated / "lambda_mfid.png").read_bytes()[:4] == b"\x89PNG"


def test_seeds_of_the_shipped_model_dance_differently_and_copying_does_not():
    """GenDiv: the tiny test model collapses to a code or two, so its seeds dance alike; the
    shipped model's do not."""
    from dany.engine.evaluation.evaluate import EvalConfig, evaluate

    model = DanyModel.load()
    take = cmu_take("take_10", 240)
    cfg = EvalConfig(lambdas=(0.5,), samples=2, methods=("dany", "copy_lead", "real_partner"))
    results = evaluate(model, [take], [cmu_take("take_05", 240)], cfg)
    assert find_run(results, "dany", 0.5)["metrics"]["gen_div"] > 1.0
    assert find_run(results, "copy_lead", 0.5)["metrics"]["gen_div"] == 0.0
    assert results["generation"]["partner_s"] == pytest.approx(
        2 * 2 * 240 / 30
    )  # lambda 0.5 and 0.6, 2 seeds
    assert results["generation"]["realtime_factor"] > 0


def test_known_answers(evaluated):
    results = json.loads((evaluated / "metrics.json").read_text())
    copy1 = find_run(results, "copy_lead", 1.0)["metrics"]
    walk1 = find_run(results, "random_walk", 1.0)["metrics"]
    real = find_run(results, "real_partner", 0.0)["metrics"]
    assert copy1["aligned_error_mm"] < 1e-3
    assert copy1["mfid"] < 1e-3 < walk1["mfid"]
    assert find_run(results, "copy_lead", 0.0)["metrics"]["aligned_error_mm"] is None  # no aligned frames
    assert abs(real["fid_k"]) < 1e-6 and abs(real["fid_cd"]) < 1e-6 and abs(real["mfid"]) < 1e-6
    assert find_run(results, "copy_lead", 0.5)["metrics"]["gen_div"] == 0.0
    for run in (copy1, walk1, real):  # the partner-quality metrics are defined on every run
        assert 0.0 <= run["torso_overlap"] <= 1.0 and run["min_gap_m"] >= 0.0 and run["couple_distance"] > 0.0
        assert 0.0 <= run["facing_deg"] <= 180.0 and run["accel_p99"] > 0.0 and run["jump_p999_m"] > 0.0
        assert run["seam_ratio"] > 0.0 and run["last_frame_ratio"] >= 0.0


def test_evaluate_scores_the_forecast_partner_that_generate_makes(model, tiny_data):
    """With `forecast` the evaluated DanY partner is `dany generate --forecast`'s, not the lagged one."""
    take = _piece(tiny_data.held_out[0], 0, 96, "a")
    cfg = EvalConfig(methods=("dany",), lambdas=(0.5,), samples=1, controls=Controls(steps=2, dpgd_steps=1))
    ahead = Runner(model, [take], [], replace(cfg, forecast=True)).run("dany", 0.5, 0)[0][0]
    lagged = Runner(model, [take], [], cfg).run("dany", 0.5, 0)[0][0]
    made = generate(model, take.lead, take.music, cfg.controls, seed=0, forecast=True)[0]
    np.testing.assert_allclose(ahead, made, atol=1e-5)  # a batch of one solo: the same, to float rounding
    assert np.abs(ahead - lagged).max() > 1e-3  # 100x the rounding: made from a guess of the lead


def test_baseline_shapes(model, tiny_data):
    take = _piece(tiny_data.held_out[0], 0, 45, "x")  # not a whole number of units
    nn = NearestNeighbour.fit(tiny_data.train, model.cfg.unit_frames)
    for partner in (
        copy_lead(model, take.lead),
        mirror_lead(model, take.lead),
        nn(model, take.lead),
        random_walk(model, take.lead, used_codes(model, tiny_data.train), seed=1),
    ):
        assert partner.shape == (45, 24, 3) and partner.dtype == np.float32
        assert np.isfinite(partner).all()
    for without in ("dmtd", "dpgd"):
        engine = AblationEngine(model, Controls(lam=0.6, steps=1, dpgd_steps=1), without=without)
        partner, aligned = run_engine(engine, take.lead, take.music)
        assert partner.shape == (45, 24, 3) and aligned.shape == (45,)


def test_the_random_walk_draws_only_codes_the_training_dancers_use(model, tiny_data):
    codes = used_codes(model, tiny_data.train)
    k = model.cfg.vqvae.codebook_size
    assert all(0 < len(c) <= model.cfg.vqvae.code_count for c in codes)
    assert all(len(c) < k * k // 2 for c in codes)  # most pairs of residual codes never occur
    lead = tiny_data.held_out[0].lead[:64]
    walks = [random_walk(model, lead, codes, seed=seed) for seed in (1, 2)]
    assert not np.allclose(walks[0], walks[1])


def test_nn_retrieval_finds_the_real_partner_of_a_training_lead(model, tiny_data):
    take = tiny_data.train[0]
    nn = NearestNeighbour.fit([take], model.cfg.unit_frames)
    out = nn(model, take.lead[:8])
    # the retrieved unit is the real partner's pose; where it stands and faces is the placement's
    np.testing.assert_allclose(canonical_pose(out), canonical_pose(take.partner[:8]), atol=1e-4)


def test_copy_is_the_lead_target_and_mirror_its_mirror_image(model, tiny_data):
    lead = tiny_data.held_out[0].lead[:40]
    copy = copy_lead(model, lead)
    # seen facing its own way, the copy dances the lead's own pose, standing where the partner stands
    np.testing.assert_allclose(canonical_pose(copy), canonical_pose(lead), atol=1e-4)
    gap = np.linalg.norm(torso_xz(copy) - torso_xz(lead), axis=-1)
    assert gap.min() >= model.placement.min_gap - 1e-4
    # seen facing its own way, the mirror partner is the lead's left/right mirror image
    np.testing.assert_allclose(
        canonical_pose(mirror_lead(model, lead)), mirror(canonical_pose(lead)), atol=1e-4
    )


def test_user_errors(tiny_model_path, folders, capsys):
    held, train = folders
    base = ["evaluate", "--checkpoint", str(tiny_model_path), "--out", "unused"]
    assert main([*base, "--data", str(held), "--lambdas", "0,2"]) == 2
    assert "--lambdas" in capsys.readouterr().err
    assert main([*base, "--data", str(held), "--methods", "dany,nope"]) == 2
    assert "nope" in capsys.readouterr().err
    # the tiny checkpoint has no held-out list: scoring its own training folder needs --held-out
    assert main([*base, "--data", str(train), "--train-data", str(train)]) == 2
    assert "--held-out" in capsys.readouterr().err


def test_output_folder_is_made_only_inside_an_existing_folder(tiny_model_path, folders, tmp_path, capsys):
    held, _ = folders
    base = ["evaluate", "--checkpoint", str(tiny_model_path), "--data", str(held)]
    assert main([*base, "--out", "/nonexistent/dir/eval"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "dany evaluate: error: --out /nonexistent/dir/eval: folder /nonexistent/dir does not exist"
    assert not Path("/nonexistent").exists()
    (tmp_path / "taken").write_text("a file, not a folder")
    assert main([*base, "--out", str(tmp_path / "taken")]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_music_study_scores_the_tracker_over_the_recording_and_a_tempo_step(
    tiny_model_path, folders, tmp_path
):
    import soundfile as sf

    from dany.engine.music.beatgrid import render_percussion
    from dany.engine.music.layout import SAMPLE_RATE

    held, train = folders
    song = tmp_path / "kick.wav"
    sf.write(song, render_percussion(np.arange(0.25, 19.9, 0.5), 20.0, SAMPLE_RATE), SAMPLE_RATE)
    out = tmp_path / "eval"
    args = ["evaluate", "--checkpoint", str(tiny_model_path), "--data", str(held), "--train-data", str(train)]
    extra = ["--methods", "dany", "--lambdas", "0", "--samples", "1", "--steps", "1", "--dpgd-steps", "1"]
    assert main([*args, *extra, "--music", str(song), "--out", str(out)]) == 0
    study = json.loads((out / "metrics.json").read_text())["music"]
    tracker = study["tracker"]
    # the tempo step is danced as live and on the model clock that follows it, each run paired with
    # the same partner without the step: two takes, two step points, one seed
    tempo = json.loads((out / "metrics.json").read_text())["tempo"]
    assert [(r["lambda"], r["clock"], r["runs"]) for r in tempo["rows"]] == [
        (lam, clock, 4) for lam in (0.0, 0.5) for clock in ("room", "model")
    ]
    assert tempo["rate"] == 1.25 and tempo["music"] == str(song)
    assert tracker["seconds"] == pytest.approx(20.0)  # the whole recording, not the takes' 3 s
    assert tracker["f1"] > 0.8  # a steady kick: the streaming beats are librosa's once it has locked
    assert tracker["stepped"]["rate"] == 1.25 and 0.0 <= tracker["stepped"]["f1"] <= 1.0
    # 120 -> 150 BPM: heard 3.3 s after the step (the tracker before 2026-12-25: not in the 8 s left)
    assert tracker["stepped"]["tempo_heard_s"] < 4.5
    report = (out / "report.md").read_text()
    assert "Played 1.25x faster from its middle" in report and "s after the step (and for 2 s on)" in report
    assert "### Following a change of tempo" in report and "![tempo_following.png]" in report
    assert (out / "tempo_following.png").stat().st_size > 10_000


def test_a_tempo_step_without_music_steps_the_takes_percussion_and_bad_rates_are_refused(
    tiny_model_path, folders, tmp_path, capsys
):
    held, train = folders
    args = ["evaluate", "--checkpoint", str(tiny_model_path), "--data", str(held), "--train-data", str(train)]
    extra = ["--methods", "dany", "--lambdas", "0", "--samples", "1", "--steps", "1", "--dpgd-steps", "1"]
    assert main([*args, *extra, "--tempo-step", "3", "--out", str(tmp_path / "no")]) == 2
    assert "--tempo-step 3.0: give a rate in 0.5..2 (1: no tempo study)" in capsys.readouterr().err
    assert main([*args, *extra, "--tempo-lead", "--out", str(tmp_path / "no")]) == 2
    assert "give --tempo-step RATE too" in capsys.readouterr().err
    out = tmp_path / "eval"
    assert (
        main([*args, *extra, "--tempo-step", "0.8", "--tempo-varispeed", "--tempo-lead", "--out", str(out)])
        == 0
    )
    results = json.loads((out / "metrics.json").read_text())
    tempo = results["tempo"]
    assert tempo["music"] == "percussion on each couple's footwork beat" and tempo["rate"] == 0.8
    assert tempo["stepped_by"].startswith("varispeed") and tempo["lead"] == "dances faster from the step too"
    assert "stepped by varispeed" in (out / "report.md").read_text()
    assert [r["clock"] for r in tempo["rows"]] == ["room", "model", "room", "model"]
    for r in tempo["rows"]:
        assert len(r["step"]) == len(r["control"]) == len(tempo["edges_s"]) - 1
        assert r["asked"] == 0.8


def test_mfid_halves_of_a_partner_that_ignores_lambda_do_not_move_with_lambda(tiny_model):
    # The real follower dances the same whatever lambda asks; only the mask changes. Under one
    # lambda phase its lead half on take_03 went 10.7 -> 24.1 from lambda 0.5 to 0.6 on the
    # shipped model's masks, which copy the same moments of the take every time; over the
    # seeds' phases each moment is copied about as often, and the halves stay put.
    from dany.engine.evaluation.evaluate import evaluate

    take = cmu_take("take_03", 600)
    cfg = EvalConfig(lambdas=(0.2, 0.5, 0.6, 0.8), samples=16, methods=("real_partner",))
    results = evaluate(tiny_model, [take], [], cfg)
    halves = [find_run(results, "real_partner", lam)["metrics"] for lam in (0.2, 0.5, 0.6, 0.8)]
    lead = np.array([h["mfid_lead"] for h in halves])
    assert np.ptp(lead) < 0.15 * lead.mean()
    assert all(h["mfid_partner"] == pytest.approx(0.0, abs=1e-6) for h in halves)
    mfids = [h["mfid"] for h in halves]
    assert mfids == sorted(mfids)  # more frames copied, more frames judged against the lead
