"""The training pipeline: VQ-VAE, then DPGD, then DMTD, each resumable, into one model file."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dany.engine.checkpoint import load_checkpoint, load_state
from dany.engine.model.danymodel import DanyModel, ModelConfig
from dany.engine.motion.placement import Placement
from dany.engine.motion.take import Take
from dany.engine.music.takemusic import attach_music
from dany.engine.training import distributed
from dany.engine.training.dataset import load_takes, split_by_take
from dany.engine.training.diffusion_stage import fit_statistics, train_stage
from dany.engine.training.loop import TrainConfig
from dany.engine.training.vqvae_stage import KIND as VQVAE_KIND
from dany.engine.training.vqvae_stage import ReconReport, reconstruction_report, train_vqvae

STAGES = ("vqvae", "dpgd", "dmtd")
HELD_OUT_CMU = ("take_03", "take_10")


@dataclass(frozen=True)
class PipelineConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    vqvae: TrainConfig = field(default_factory=lambda: TrainConfig(steps=1200, batch_size=16, lr=1e-3))
    dpgd: TrainConfig = field(default_factory=lambda: TrainConfig(steps=3000, batch_size=64, lr=3e-4))
    dmtd: TrainConfig = field(default_factory=lambda: TrainConfig(steps=6000, batch_size=64, lr=3e-4))


@dataclass
class Data:
    train: list[Take]
    held_out: list[Take]


def prepare_data(folder: str | Path, fps: float, held_out: Sequence[str]) -> Data:
    """Takes at the model rate, split by take, with music features (percussion where none)."""
    takes = attach_music(load_takes(folder, fps))
    train, test = split_by_take(takes, [h for h in held_out if h in {t.name for t in takes}])
    return Data(train, test)


def run_stage(
    stage: str, data: Data, cfg: PipelineConfig, run_dir: Path, *, resume: bool = True
) -> DanyModel:
    """Train one stage (earlier stages must exist in run_dir) and return the model so far."""
    run_dir.mkdir(parents=True, exist_ok=True)
    model = DanyModel(cfg.model, Placement.fit(data.train))
    started = time.time()
    if stage == "vqvae":
        train_vqvae(
            data.train,
            cfg.model.vqvae,
            cfg.vqvae,
            run_dir / "vqvae.pt",
            window_units=cfg.model.window_units,
            resume=resume,
        )
    vq = load_checkpoint(run_dir / "vqvae.pt", VQVAE_KIND)
    load_state(model.vqvae, vq["state"], run_dir / "vqvae.pt")
    fit_statistics(model, data.train)
    if stage in ("dmtd",) and (run_dir / "dpgd.pt").exists():
        load_state(model, load_checkpoint(run_dir / "dpgd.pt", "dpgd")["state"], run_dir / "dpgd.pt")
    if stage in ("dpgd", "dmtd"):
        train_stage(model, stage, data.train, getattr(cfg, stage), run_dir / f"{stage}.pt", resume=resume)
    if distributed.is_main():
        (run_dir / f"{stage}.seconds").write_text(f"{time.time() - started:.0f}\n")
    return model.eval()


def vqvae_report(model: DanyModel, data: Data) -> ReconReport:
    return reconstruction_report(model.vqvae, data.held_out or data.train)
