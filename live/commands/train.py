"""`dany train vqvae|dpgd|dmtd|all`: train the model stages, resumable, torchrun-ready."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from dany.engine.config import replace
from dany.engine.errors import UserError
from dany.engine.model.danymodel import PAPER_CONFIG, ModelConfig
from dany.engine.model.denoiser import DenoiserConfig
from dany.engine.model.vqvae import VQVAEConfig
from dany.engine.training import distributed
from dany.engine.training.pipeline import (
    HELD_OUT_CMU,
    STAGES,
    PipelineConfig,
    prepare_data,
    run_stage,
    vqvae_report,
)

TINY = ModelConfig(
    window_units=4,
    vqvae=VQVAEConfig(codebook_size=32, code_dim=16, hidden=32, res_blocks=1),
    denoiser=DenoiserConfig(dim=32, layers=1, heads=2),
)


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("stage", choices=[*STAGES, "all"], help="which stage; 'all' runs vqvae, dpgd, dmtd")
    p.add_argument(
        "--data", type=Path, default=Path("data/cmu_salsa"), help="folder of takes (default %(default)s)"
    )
    p.add_argument("--run-dir", type=Path, default=Path("runs/default"), help="folder for stage checkpoints")
    p.add_argument("--out", type=Path, help="final model file (default RUN_DIR/model.pt)")
    p.add_argument("--held-out", default=",".join(HELD_OUT_CMU), help="comma-separated held-out take names")
    p.add_argument("--size", choices=["default", "paper", "tiny"], default="default", help="model size")
    p.add_argument("--steps", type=int, help="training steps for every stage (default: per-stage defaults)")
    p.add_argument("--batch-size", type=int, help="batch size for every stage")
    p.add_argument("--fps", type=float, help="model frame rate (default 30)")
    p.add_argument("--fresh", action="store_true", help="start over instead of resuming from checkpoints")


def _config(args: argparse.Namespace) -> PipelineConfig:
    model = {"default": ModelConfig(), "paper": PAPER_CONFIG, "tiny": TINY}[args.size]
    if args.fps:
        model = dataclasses.replace(model, fps=args.fps)
    cfg = PipelineConfig(model=model)
    changes = {}
    if args.steps:
        changes["steps"] = args.steps
    if args.batch_size:
        changes["batch_size"] = args.batch_size
    if changes:
        cfg = PipelineConfig(model, *(replace(getattr(cfg, s), **changes) for s in STAGES))
    return cfg


def run(args: argparse.Namespace) -> int:
    if not args.data.is_dir():
        raise UserError(f"{args.data}: no such data folder (make one with `dany data import`)")
    if args.steps is not None and args.steps < 1:
        raise UserError("--steps must be at least 1")
    cfg = _config(args)
    data = prepare_data(args.data, cfg.model.fps, [h for h in args.held_out.split(",") if h])
    if distributed.is_main():
        names = ", ".join(t.name for t in data.held_out) or "none"
        print(f"{len(data.train)} training takes, held out: {names}")
    stages = STAGES if args.stage == "all" else (args.stage,)
    for stage in stages:
        model = run_stage(stage, data, cfg, args.run_dir, resume=not args.fresh)
        if stage == "vqvae" and distributed.is_main():
            print(vqvae_report(model, data))
    if stages[-1] == "dmtd" and distributed.is_main():
        out = args.out or args.run_dir / "model.pt"
        model.save(out, held_out=[t.name for t in data.held_out])
        print(f"wrote {out}")
    distributed.teardown()
    return 0
