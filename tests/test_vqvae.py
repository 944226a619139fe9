"""The pose VQ-VAE: shapes, causality, an overfit check, dead codes, checkpoints and configs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from dany.engine.checkpoint import load_checkpoint, load_state, save_checkpoint
from dany.engine.config import ConfigError, from_dict, replace, to_dict
from dany.engine.errors import CheckpointError
from dany.engine.model.danymodel import DanyModel, ModelConfig
from dany.engine.model.denoiser import DenoiserConfig
from dany.engine.model.vqvae import Codebook, PoseVQVAE, VQVAEConfig, reconstruction_losses
from dany.engine.motion.files import read_npz
from dany.engine.motion.placement import Placement
from dany.engine.motion.pose import MODEL_ROWS, to_model
from dany.engine.motion.skeleton import FEET, PELVIS
from dany.engine.training.loop import TrainConfig
from dany.engine.training.vqvae_stage import reconstruction_report, train_vqvae

TAKE_10 = Path(__file__).resolve().parents[1] / "data" / "cmu_salsa" / "take_10.npz"

TINY = VQVAEConfig(codebook_size=32, code_dim=16, hidden=32, res_blocks=1)
TINY_MODEL = ModelConfig(window_units=4, vqvae=TINY, denoiser=DenoiserConfig(dim=32, layers=1, heads=2))


def make_vqvae(seed: int = 0, cfg: VQVAEConfig = TINY) -> PoseVQVAE:
    torch.manual_seed(seed)
    return PoseVQVAE(cfg).eval()


def random_poses(batch: int, frames: int, seed: int = 1) -> torch.Tensor:
    return torch.randn(batch, frames, MODEL_ROWS, 3, generator=torch.Generator().manual_seed(seed)) * 0.3


@pytest.fixture(scope="module")
def take():
    if not TAKE_10.exists():
        pytest.skip("CMU takes not converted")
    return read_npz(TAKE_10)


# ---- shapes and causality -----------------------------------------------------------------------


def test_shapes_from_poses_to_codes_and_back():
    model = make_vqvae()
    poses = random_poses(3, 48)
    with torch.no_grad():
        latents = model.encode(poses)
        idx = model.quantize(latents)
        vectors = model.codes(idx)
        recon = model.decode(vectors)
    assert latents.shape == (3, 6, 2, 16)
    assert idx.shape == (3, 6, 2) and idx.dtype == torch.long
    assert int(idx.min()) >= 0 and int(idx.max()) < 32**TINY.levels  # one index per level, packed base K
    assert vectors.shape == (3, 6, 2, 16)
    assert recon.shape == (3, 48, MODEL_ROWS, 3)


def test_single_codebook_vectors_are_their_own_nearest_codes():
    model = make_vqvae(cfg=replace(TINY, levels=1))
    with torch.no_grad():
        idx = model.quantize(model.encode(random_poses(3, 48)))
    assert int(idx.max()) < 32
    assert torch.equal(model.quantize(model.codes(idx)), idx)


def test_residual_levels_quantise_what_the_first_codebook_leaves():
    """Coarse codes in the first codebook, fine ones in the second: a latent that is a coarse
    plus a fine code is found exactly, where the first codebook alone misses by the fine part."""
    half = make_vqvae(cfg=replace(TINY, levels=2)).upper
    coarse = torch.eye(16) * 3.0  # 16 far-apart codes; the book's other 16 lie far away
    fine = torch.randn(32, 16, generator=torch.Generator().manual_seed(4)) * 0.1
    half.codebook.embedding.data = torch.cat([coarse, 100 + torch.zeros(16, 16)])
    half.residuals[0].embedding.data = fine
    i, j = torch.tensor([[3, 7, 0]]), torch.tensor([[5, 31, 12]])
    latents = coarse[i] + fine[j]  # (1, 3, 16)
    packed = half.indices(latents)
    assert torch.equal(packed, i + 32 * j)
    assert torch.equal(half.levels_of(packed)[0], i) and torch.equal(half.levels_of(packed)[1], j)
    torch.testing.assert_close(half.lookup(packed), latents)
    first_only = half.codebook.lookup(half.codebook.indices(latents))
    assert float((first_only - latents).norm(dim=-1).min()) > 0.2


@pytest.mark.parametrize("frames", [7, 12, 50])
def test_frames_not_a_multiple_of_the_unit_raise(frames):
    with pytest.raises(ValueError, match=f"{frames} frames is not a multiple of 8"):
        make_vqvae().encode(random_poses(1, frames))


def test_downsample_must_be_a_power_of_two():
    with pytest.raises(ValueError, match="power of two"):
        VQVAEConfig(downsample=6)


@pytest.mark.parametrize("frame_in_unit", [0, 7])
def test_changing_unit_k_changes_no_earlier_code(frame_in_unit):
    model = make_vqvae()
    poses = random_poses(2, 48)
    k = 3
    changed = poses.clone()
    changed[:, 8 * k + frame_in_unit] += 0.5
    with torch.no_grad():
        a, b = model.encode(poses), model.encode(changed)
    torch.testing.assert_close(a[:, :k], b[:, :k], rtol=0, atol=1e-6)
    assert (a[:, k] - b[:, k]).abs().max() > 1e-3  # every frame of a unit reaches its code


def test_changing_codes_of_unit_k_changes_no_earlier_frame():
    model = make_vqvae()
    vectors = torch.randn(2, 6, 2, 16, generator=torch.Generator().manual_seed(3))
    k = 2
    changed = vectors.clone()
    changed[:, k] += 1.0
    with torch.no_grad():
        a, b = model.decode(vectors), model.decode(changed)
    torch.testing.assert_close(a[:, : 8 * k], b[:, : 8 * k], rtol=0, atol=1e-6)
    assert (a[:, 8 * k : 8 * k + 8] - b[:, 8 * k : 8 * k + 8]).abs().amax(dim=(0, 2, 3)).min() > 1e-4


def test_upper_and_lower_codes_drive_their_own_joints():
    model = make_vqvae()
    vectors = torch.randn(1, 4, 2, 16, generator=torch.Generator().manual_seed(4))
    changed = vectors.clone()
    changed[:, :, 1] += 1.0  # lower-body codes only
    with torch.no_grad():
        a, b = model.decode(vectors), model.decode(changed)
    upper, lower = list(model.upper.joints), list(model.lower.joints)
    assert torch.equal(a[:, :, upper], b[:, :, upper])
    assert (a[:, :, lower] - b[:, :, lower]).abs().max() > 1e-3


# ---- training ------------------------------------------------------------------------------------


def test_overfits_one_real_window(take):
    poses = torch.from_numpy(to_model(take.lead[64:96]))[None]  # one 32-frame window, 4 units
    model = make_vqvae(seed=0, cfg=replace(TINY, foot_weight=0.0)).train()  # the network's capacity
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    first = None
    for _ in range(150):
        _, losses = model(poses)
        first = losses["position"].item() if first is None else first
        opt.zero_grad()
        losses["total"].backward()
        opt.step()
    last = losses["position"].item()
    assert first > 0.1  # an untrained model is off by decimetres
    assert last < 0.03 and last < first / 8  # mean L1 per coordinate, metres
    model.eval()
    with torch.no_grad():
        recon = model.decode(model.codes(model.quantize(model.encode(poses))))
    mpjpe = float((recon - poses).norm(dim=-1).mean())
    mean_pose = float((poses - poses.mean(dim=1, keepdim=True)).norm(dim=-1).mean())
    assert mpjpe < 0.045, f"quantised reconstruction {mpjpe * 1000:.0f} mm"
    assert mpjpe < 0.4 * mean_pose  # better than standing still in the average pose


@pytest.mark.parametrize(("ema_decay", "foot_weight"), [(0.0, 0.0), (0.99, 0.0), (0.99, 2.0)])
def test_losses_follow_the_paper_weights(ema_decay, foot_weight):
    torch.manual_seed(0)
    model = PoseVQVAE(replace(TINY, ema_decay=ema_decay, foot_weight=foot_weight)).train()
    poses = random_poses(2, 32)
    recon, losses = model(poses)
    torch.testing.assert_close(losses["position"], (recon - poses).abs().mean())
    # Codes updated by moving averages take no codebook-loss gradient (it stays a reported number).
    codebook = losses["codebook"] if ema_decay == 0 else 0.0
    expected = losses["position"] + losses["velocity"] + losses["acceleration"] + codebook
    expected = expected + foot_weight * losses["feet"]  # the feet term at the weight asked for
    torch.testing.assert_close(losses["total"], expected + 0.1 * losses["commitment"])
    assert losses["indices"].shape == (2, 4, 2)


def test_the_feet_term_weighs_how_high_the_feet_are(take):
    poses = torch.from_numpy(to_model(take.lead[:16]))[None].float()
    assert float(reconstruction_losses(poses, poses, TINY)["feet"]) == 0.0
    low = poses.clone()
    low[:, :, PELVIS, 1] -= 0.05  # the whole body 5 cm lower: every foot 5 cm nearer the floor
    assert float(reconstruction_losses(low, poses, TINY)["feet"]) == pytest.approx(0.05, abs=1e-6)
    shuffled = poses.clone()
    shuffled[:, 8:, list(FEET), 1] += 0.1  # the feet lift 10 cm half-way: height and its velocity off
    feet = float(reconstruction_losses(shuffled, poses, TINY)["feet"])
    assert feet == pytest.approx(0.05 + 0.1 / 15, abs=1e-6)


def test_quantisation_passes_gradients_straight_through():
    book = Codebook(8, 4, dead_after=1000).eval()
    z = torch.randn(2, 5, 4, requires_grad=True)
    out, idx, q = book(z)
    torch.testing.assert_close(out, q)
    torch.testing.assert_close(q, book.embedding[idx])
    out.sum().backward()
    torch.testing.assert_close(z.grad, torch.ones_like(z))


def clustered_batch() -> torch.Tensor:
    return torch.full((1, 20, 4), 5.0) + 0.01 * torch.randn(
        1, 20, 4, generator=torch.Generator().manual_seed(5)
    )


def seeded_book(dead_after: int) -> Codebook:
    book = Codebook(16, 4, dead_after=dead_after).train()
    book.embedding.data = torch.arange(64, dtype=torch.float32).reshape(16, 4) / 8.0
    book.seeded.fill_(True)
    return book


def test_dead_codes_are_reseeded_from_the_batch_after_dead_after_idle_steps():
    book = seeded_book(dead_after=2)
    before = book.embedding.detach().clone()
    z = clustered_batch()
    for _ in range(2):
        _, idx, _ = book(z)
    used = set(idx.reshape(-1).tolist())
    assert len(used) == 1 and torch.equal(book.embedding, before)  # idle 2: not dead yet
    book(z)  # the third idle step revives every unused code
    dead = [k for k in range(16) if k not in used]
    assert torch.equal(book.embedding[list(used)], before[list(used)])
    dist = torch.cdist(book.embedding[dead].detach(), z[0]).amin(dim=1)
    assert float(dist.max()) < 0.1  # revived codes sit on latents of the batch
    assert int(book.idle.max()) == 0
    _, idx, _ = book(z + 0.01 * torch.randn(1, 20, 4, generator=torch.Generator().manual_seed(6)))
    assert len(set(idx.reshape(-1).tolist())) > 3  # the batch now spreads over several codes


def test_no_revival_before_the_idle_limit_or_in_eval_mode():
    book = seeded_book(dead_after=1000)
    book.idle.fill_(500)
    before = book.embedding.detach().clone()
    book(clustered_batch())
    assert torch.equal(book.embedding, before)
    book.dead_after = 2
    book.idle.fill_(500)
    book.eval()
    book(clustered_batch())
    assert torch.equal(book.embedding, before)
    assert int(book.idle.max()) == 500


def test_first_training_batch_seeds_every_code_from_latents():
    torch.manual_seed(0)
    book = Codebook(16, 4, dead_after=1000).train()
    z = clustered_batch()
    book(z)
    assert bool(book.seeded)
    assert float(torch.cdist(book.embedding.detach(), z[0]).amin(dim=1).max()) < 0.1


# ---- checkpoints ---------------------------------------------------------------------------------


def test_model_checkpoint_round_trip_gives_identical_output(tmp_path):
    torch.manual_seed(0)
    model = DanyModel(TINY_MODEL, Placement(lateral=0.2, forward=1.1)).eval()
    with torch.no_grad():
        model.code_mean.normal_()
    path = tmp_path / "model.pt"
    model.save(path)
    loaded = DanyModel.load(path)
    assert loaded.cfg == TINY_MODEL and loaded.placement == model.placement
    assert not loaded.training
    for (name, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert torch.equal(a, b), name
    poses = random_poses(2, 32)
    with torch.no_grad():
        idx = model.encode(poses)
        assert torch.equal(idx, loaded.encode(poses))
        assert torch.equal(
            model.vqvae.decode(model.vqvae.codes(idx)), loaded.vqvae.decode(loaded.vqvae.codes(idx))
        )
        assert torch.equal(model.tokens(model.vqvae.codes(idx)), loaded.tokens(loaded.vqvae.codes(idx)))


def test_a_model_saved_before_residual_codebooks_loads_with_one(tmp_path):
    """Model files written before `levels` existed have one codebook per half and still load."""
    torch.manual_seed(0)
    single = dataclasses.replace(TINY_MODEL, vqvae=replace(TINY, levels=1))
    model = DanyModel(single).eval()
    payload = model.payload()
    del payload["config"]["vqvae"]["levels"]
    path = tmp_path / "old.pt"
    save_checkpoint(path, "dany", payload)
    loaded = DanyModel.load(path)
    assert loaded.cfg.vqvae.levels == 1 and len(loaded.vqvae.upper.books) == 1
    poses = to_model(np.random.default_rng(3).normal(size=(32, 24, 3)) * 0.2 + [0, 1, 0], 30.0)[None]
    assert torch.equal(loaded.encode(poses), model.encode(poses))


def test_vqvae_training_checkpoint_reloads_and_resumes(tmp_path, take):
    ckpt = tmp_path / "vqvae.pt"
    train = TrainConfig(steps=4, batch_size=2, lr=1e-3, warmup=1, checkpoint_every=2)
    model = train_vqvae([take], TINY, train, ckpt, window_units=2, resume=False)
    data = load_checkpoint(ckpt, "vqvae")
    assert data["train"]["step"] == 4
    rebuilt = PoseVQVAE(from_dict(VQVAEConfig, data["config"]))
    load_state(rebuilt, data["state"], ckpt)
    rebuilt.eval()
    poses = torch.from_numpy(to_model(take.lead[:32]))[None]
    outputs = []
    with torch.no_grad():
        for m in (model, rebuilt):
            outputs.append(m.decode(m.codes(m.quantize(m.encode(poses)))))
    assert torch.equal(outputs[0], outputs[1])
    resumed = train_vqvae([take], TINY, train, ckpt, window_units=2, resume=True)  # already at step 4
    for a, b in zip(resumed.state_dict().values(), model.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    longer = TrainConfig(steps=6, batch_size=2, lr=1e-3, warmup=1, checkpoint_every=100)
    train_vqvae([take], TINY, longer, ckpt, window_units=2, resume=True)
    assert load_checkpoint(ckpt, "vqvae")["train"]["step"] == 6
    report = reconstruction_report(rebuilt, [take])
    assert report.frames == 2 * 296 and 0 < report.mpjpe_mm < 1000
    assert len(report.usage_upper) == len(report.usage_lower) == TINY.levels
    assert all(0 < u <= 1 for u in report.usage_upper + report.usage_lower)
    assert "mm MPJPE" in str(report)


@pytest.mark.parametrize("content", [np.random.default_rng(7).bytes(2000), b"", b"PK\x03\x04garbage"])
def test_corrupt_checkpoint_names_the_file(tmp_path, content):
    path = tmp_path / "broken.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match="broken.pt: not a readable checkpoint"):
        DanyModel.load(path)


def test_missing_checkpoint_names_the_file(tmp_path):
    with pytest.raises(CheckpointError, match="absent.pt: no such checkpoint"):
        DanyModel.load(tmp_path / "absent.pt")


def test_wrong_kind_checkpoint_names_the_file_and_kinds(tmp_path):
    path = tmp_path / "codebook_only.pt"
    save_checkpoint(path, "vqvae", {"config": to_dict(TINY), "state": PoseVQVAE(TINY).state_dict()})
    with pytest.raises(CheckpointError, match="codebook_only.pt: is a 'vqvae' checkpoint, expected 'dany'"):
        DanyModel.load(path)


def test_foreign_torch_file_is_not_a_dany_checkpoint(tmp_path):
    path = tmp_path / "someone_elses.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, path)
    with pytest.raises(CheckpointError, match="someone_elses.pt: not a dany checkpoint"):
        DanyModel.load(path)


def test_weights_that_do_not_fit_the_config_name_the_file(tmp_path):
    payload = DanyModel(TINY_MODEL).payload()
    payload["config"]["vqvae"]["hidden"] = 16
    path = tmp_path / "mismatch.pt"
    save_checkpoint(path, "dany", payload)
    with pytest.raises(CheckpointError, match="mismatch.pt: weights do not fit the model config"):
        DanyModel.load(path)


def test_checkpoint_config_with_unknown_keys_names_the_file(tmp_path):
    payload = DanyModel(TINY_MODEL).payload()
    payload["config"]["vqvae"]["quantum_flux"] = 3
    path = tmp_path / "future.pt"
    save_checkpoint(path, "dany", payload)
    with pytest.raises(CheckpointError, match="future.pt: config does not fit.*quantum_flux"):
        DanyModel.load(path)


# ---- configs -------------------------------------------------------------------------------------


def test_from_dict_rejects_unknown_keys_by_name():
    with pytest.raises(ConfigError, match="VQVAEConfig: unknown keys codebok_size, hiden"):
        from_dict(VQVAEConfig, {"codebook_size": 64, "codebok_size": 64, "hiden": 3})
    with pytest.raises(ConfigError, match="TrainConfig: unknown keys epochs"):
        from_dict(TrainConfig, {"epochs": 3})


def test_from_dict_builds_the_typed_config():
    cfg = from_dict(VQVAEConfig, {"codebook_size": 64, "hidden": 48})
    assert cfg == VQVAEConfig(codebook_size=64, hidden=48)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.hidden = 8  # type: ignore[misc]
    assert replace(cfg, code_dim=8).code_dim == 8
    with pytest.raises(ConfigError, match="nope"):
        replace(cfg, nope=1)


def test_model_config_rebuilds_from_a_checkpoint(tmp_path):
    path = tmp_path / "model.pt"
    DanyModel(TINY_MODEL).save(path)
    stored = load_checkpoint(path, "dany")["config"]
    assert isinstance(stored, dict) and isinstance(stored["vqvae"], dict)
    rebuilt = ModelConfig.from_dict(stored)
    assert rebuilt == TINY_MODEL
    assert isinstance(rebuilt.vqvae, VQVAEConfig) and isinstance(rebuilt.denoiser, DenoiserConfig)
    assert ModelConfig.from_dict(to_dict(rebuilt)) == rebuilt


def test_model_config_rejects_unknown_nested_keys():
    with pytest.raises(ConfigError, match="VQVAEConfig: unknown keys bogus"):
        ModelConfig.from_dict({"vqvae": {"bogus": 1}})
    with pytest.raises(ConfigError, match="ModelConfig: unknown keys windows"):
        ModelConfig.from_dict({"windows": 4})
