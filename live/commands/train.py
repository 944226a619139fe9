"""`dany train vqvae|dpgd|dmtd|distill|all`: train the model stages, resumable, torchrun-ready."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from dany.engine.errors import UserError
from dany.live.commands.common import check_at_least, check_out_file, check_positive


def _tiny():
    """The `--size tiny` model: seconds per stage, for trying the pipeline out."""
    from dany.engine.model.danymodel import ModelConfig
    from dany.engine.model.denoiser import DenoiserConfig
    from dany.engine.model.vqvae import VQVAEConfig

    return ModelConfig(
        window_units=4,
        vqvae=VQVAEConfig(codebook_size=32, code_dim=16, hidden=32, res_blocks=1),
        denoiser=DenoiserConfig(dim=32, layers=1, heads=2),
    )


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "stage",
        metavar="STAGE",
        help="vqvae, dpgd, dmtd, distill (DMTD in one pass at the default alpha and chi), or all (the four in "
        "that order)",
    )
    p.add_argument(
        "--data", type=Path, default=Path("data/cmu_salsa"), help="folder of takes (default %(default)s)"
    )
    p.add_argument("--run-dir", type=Path, default=Path("runs/default"), help="folder for stage checkpoints")
    p.add_argument("--out", type=Path, help="final model file (default RUN_DIR/model.pt)")
    p.add_argument(
        "--held-out",
        help="comma-separated held-out take names (default: the CMU takes the shipped model holds out)",
    )
    p.add_argument("--size", choices=["default", "paper", "tiny"], default="default", help="model size")
    p.add_argument("--steps", type=int, help="training steps for every stage (default: per-stage defaults)")
    p.add_argument("--batch-size", type=int, help="batch size for every stage")
    p.add_argument("--fps", type=float, help="model frame rate (default 30)")
    p.add_argument(
        "--music",
        type=Path,
        default=Path("data/music/train"),
        help="folder of recordings fitted to the takes' footwork beats for training (default %(default)s; "
        "a missing folder: percussion only)",
    )
    p.add_argument(
        "--swap-roles",
        action="store_true",
        help="the diffusion stages also learn each take with its roles swapped, the follower as the lead "
        "(the recipe before 2026-12-24: the partner then stands and moves like a lead as often as a follower)",
    )
    p.add_argument("--fresh", action="store_true", help="start over instead of resuming from checkpoints")
    p.add_argument(
        "--from",
        dest="start_from",
        type=Path,
        metavar="MODEL.pt",
        help="start a new run folder from a model file (the shipped one: engine/models/default.pt): the "
        "stages before STAGE are the file's, its sizes too, and STAGE trains on top of them",
    )


def _config(args: argparse.Namespace, start=None):
    from dany.engine.config import replace
    from dany.engine.model.danymodel import PAPER_CONFIG, ModelConfig
    from dany.engine.training.pipeline import STAGES, PipelineConfig

    if start is not None:  # the model file's sizes, without its student (the pipeline adds it)
        model = dataclasses.replace(start.cfg, distilled=None)
    else:
        model = {"default": ModelConfig, "paper": lambda: PAPER_CONFIG, "tiny": _tiny}[args.size]()
    if args.fps:
        model = dataclasses.replace(model, fps=args.fps)
    cfg = PipelineConfig(model=model, swap_roles=args.swap_roles)
    changes = {}
    if args.steps:
        changes["steps"] = args.steps
    if args.batch_size:
        changes["batch_size"] = args.batch_size
    if changes:
        cfg = dataclasses.replace(cfg, **{s: replace(getattr(cfg, s), **changes) for s in STAGES})
    return cfg


def run(args: argparse.Namespace) -> int:
    from dany.engine.training import distributed
    from dany.engine.training.pipeline import (
        HELD_OUT_CMU,
        STAGES,
        checkpoints_to_seed,
        music_tracks,
        prepare_data,
        run_stage,
        seed_run,
        vqvae_report,
    )

    if args.stage not in (*STAGES, "all"):
        raise UserError(f"unknown stage {args.stage!r}; choose from {', '.join(STAGES)} or all")
    if not args.data.is_dir():
        raise UserError(f"{args.data}: no such data folder (make one with `dany data import`)")
    check_at_least(args.steps, 1, "--steps")
    check_at_least(args.batch_size, 1, "--batch-size")
    check_positive(args.fps, "--fps")
    if args.out is not None:
        check_out_file(args.out)
    start = None
    if args.start_from is not None:
        from dany.engine.errors import CheckpointError
        from dany.engine.model.danymodel import DanyModel

        if args.stage in ("all", "vqvae"):
            raise UserError(
                f"--from gives the stages before STAGE; {args.stage} has none (name dpgd, dmtd or distill)"
            )
        if args.fps:
            raise UserError("--fps with --from: the model file's frame rate is kept")
        try:
            checkpoints_to_seed(args.run_dir, args.stage)  # none of them there yet
            start = DanyModel.load(args.start_from)
        except (FileExistsError, CheckpointError) as exc:
            raise UserError(str(exc)) from exc
    cfg = _config(args, start)
    held_out = HELD_OUT_CMU if args.held_out is None else [h for h in args.held_out.split(",") if h]
    data = prepare_data(args.data, cfg.model.fps, held_out, music_tracks(args.music))
    if distributed.is_main():
        names = ", ".join(t.name for t in data.held_out) or "none"
        print(f"{len(data.train)} training takes, held out: {names}")
        print("training music: " + (", ".join(p.name for p in data.tracks) or "percussion only"))
    stages = STAGES if args.stage == "all" else (args.stage,)
    if start is not None:
        distributed.setup()  # under torchrun one process writes them, the others wait
        if distributed.is_main():
            written = seed_run(start, args.run_dir, args.stage)
            print(f"from {args.start_from}: " + ", ".join(str(p) for p in written))
        distributed.barrier()
    for stage in stages:
        model = run_stage(stage, data, cfg, args.run_dir, resume=not args.fresh)
        if stage == "vqvae" and distributed.is_main():
            print(vqvae_report(model, data))
    if stages[-1] in ("dmtd", "distill") and distributed.is_main():
        out = args.out or args.run_dir / "model.pt"
        model.save(out, held_out=[t.name for t in data.held_out])
        print(f"wrote {out}")
    distributed.teardown()
    return 0
