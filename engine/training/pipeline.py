"""The training pipeline: VQ-VAE, DPGD, DMTD, then DMTD distilled under guidance, each resumable,
into one model file."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from dany.engine.checkpoint import load_checkpoint, load_state, save_checkpoint
from dany.engine.model.danymodel import DanyModel, ModelConfig
from dany.engine.motion.placement import Placement
from dany.engine.motion.take import Take
from dany.engine.music.features import AUDIO_SUFFIXES
from dany.engine.music.takemusic import attach_music
from dany.engine.runtime.controls import KNOB
from dany.engine.training import distributed
from dany.engine.training.dataset import load_takes, split_by_take
from dany.engine.training.diffusion_stage import fit_statistics, train_stage
from dany.engine.training.distill_stage import start_from_teacher, train_distill
from dany.engine.training.loop import TrainConfig
from dany.engine.training.variants import training_variants
from dany.engine.training.vqvae_stage import KIND as VQVAE_KIND
from dany.engine.training.vqvae_stage import ReconReport, reconstruction_report, train_vqvae
from dany.engine.training.vqvae_stage import payload as vqvae_payload

STAGES = ("vqvae", "dpgd", "dmtd", "distill")
DIFFUSION_STAGES = ("dpgd", "dmtd", "distill")  # trained on the training variants
# the guidance the student composes in one pass: the controls' defaults
DISTILLED = (KNOB["alpha"].default, KNOB["chi"].default)
HELD_OUT_CMU = ("take_03", "take_10")


@dataclass(frozen=True)
class PipelineConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    vqvae: TrainConfig = field(default_factory=lambda: TrainConfig(steps=8000, batch_size=32, lr=1e-3))
    dpgd: TrainConfig = field(default_factory=lambda: TrainConfig(steps=6000, batch_size=64, lr=3e-4))
    dmtd: TrainConfig = field(default_factory=lambda: TrainConfig(steps=12000, batch_size=64, lr=3e-4))
    distill: TrainConfig = field(default_factory=lambda: TrainConfig(steps=8000, batch_size=64, lr=2e-4))
    # the diffusion stages also learn the takes with the roles swapped (the follower as the lead); off
    # since 2026-12-24, so the partner is a follower (docs/design.md, "Whose partner it learns")
    swap_roles: bool = False


@dataclass
class Data:
    train: list[Take]
    held_out: list[Take]
    tracks: list[Path] = field(default_factory=list)  # recordings to fit to the training takes

    def diffusion_takes(self, run_dir: Path, progress=None) -> list[Take]:
        """The training takes as the diffusion stages see them: time-warped, under several soundtracks."""
        return training_variants(self.train, self.tracks, run_dir, progress=progress)


def music_tracks(folder: str | Path | None) -> list[Path]:
    """The audio files in a folder (sorted), none for None or a missing folder."""
    if folder is None or not Path(folder).is_dir():
        return []
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in AUDIO_SUFFIXES)


def prepare_data(
    folder: str | Path, fps: float, held_out: Sequence[str], tracks: Sequence[Path] = ()
) -> Data:
    """Takes at the model rate, split by take, with music features (percussion where none)."""
    takes = attach_music(load_takes(folder, fps))
    train, test = split_by_take(takes, [h for h in held_out if h in {t.name for t in takes}])
    return Data(train, test, list(tracks))


def run_stage(
    stage: str, data: Data, cfg: PipelineConfig, run_dir: Path, *, resume: bool = True
) -> DanyModel:
    """Train one stage (earlier stages must exist in run_dir) and return the model so far."""
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(getattr(cfg, stage).seed)  # the same initial weights on every run
    model_cfg = dataclasses.replace(cfg.model, distilled=DISTILLED) if stage == "distill" else cfg.model
    model = DanyModel(model_cfg, Placement.fit(data.train))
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
    takes = data.diffusion_takes(run_dir, progress=_progress) if stage in DIFFUSION_STAGES else data.train
    fit_statistics(model, takes)
    if stage == "dmtd" and (run_dir / "dpgd.pt").exists():
        load_state(model, load_checkpoint(run_dir / "dpgd.pt", "dpgd")["state"], run_dir / "dpgd.pt")
    if stage == "distill":
        teacher = run_dir / "dmtd.pt"
        load_state(model, start_from_teacher(load_checkpoint(teacher, "dmtd")["state"]), teacher)
        train_distill(
            model,
            takes,
            cfg.distill,
            run_dir / "distill.pt",
            strength=KNOB["strength"].default,
            resume=resume,
            swap_roles=cfg.swap_roles,
        )
    elif stage in ("dpgd", "dmtd"):
        train_stage(
            model,
            stage,
            takes,
            getattr(cfg, stage),
            run_dir / f"{stage}.pt",
            resume=resume,
            swap_roles=cfg.swap_roles,
        )
    if distributed.is_main():
        (run_dir / f"{stage}.seconds").write_text(f"{time.time() - started:.0f}\n")
    return model.eval()


def checkpoints_to_seed(run_dir: Path, stage: str) -> list[Path]:
    """The checkpoint files `seed_run` writes for `stage` (the stages before it); FileExistsError
    when the folder has one already (a run folder is started from a model file only once)."""
    paths = [run_dir / f"{s}.pt" for s in STAGES[: STAGES.index(stage)]]
    for path in paths:
        if path.exists():
            raise FileExistsError(f"{path} exists: --from starts a new run folder (or use another --run-dir)")
    return paths


def seed_run(model: DanyModel, run_dir: Path, stage: str) -> list[Path]:
    """Write the checkpoints of the stages before `stage` from a model file's parts, as those stages
    would have left them, so that `stage` trains on top of them (`dany train STAGE --from MODEL.pt`).

    The one-pass student is left out: a DPGD or DMTD checkpoint holds none. Refuses to write
    over a checkpoint the run folder already has. Returns the files written."""
    paths = checkpoints_to_seed(run_dir, stage)
    plain = model.without_student()
    for s, path in zip(STAGES[: len(paths)], paths, strict=True):
        if s == "vqvae":
            save_checkpoint(path, VQVAE_KIND, vqvae_payload(model.vqvae))
        else:
            save_checkpoint(path, s, plain.payload())
    return paths


def _progress(done: int, total: int) -> None:
    if distributed.is_main() and (done == total or done % 5 == 0):
        print(f"training variants (time warps x soundtracks): {done}/{total} takes", flush=True)


def vqvae_report(model: DanyModel, data: Data) -> ReconReport:
    return reconstruction_report(model.vqvae, data.held_out or data.train)
