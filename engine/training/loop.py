"""One training loop for every stage: batches, AdamW, progress bar, periodic checkpoints, resume."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from dany.engine.checkpoint import load_checkpoint, load_state, save_checkpoint
from dany.engine.training import distributed


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 3000
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 0.0
    warmup: int = 100
    checkpoint_every: int = 500
    seed: int = 0


LossFn = Callable[[torch.nn.Module, dict[str, torch.Tensor], torch.Generator], dict[str, torch.Tensor]]
PayloadFn = Callable[[torch.nn.Module], dict[str, Any]]


def _batches(dataset: torch.utils.data.Dataset, batch_size: int, seed: int, rank: int):
    epoch = 0
    while True:
        dataset.seed = seed * 100_003 + epoch * 101 + rank  # a fresh crop per epoch and rank
        loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, drop_last=True)
        yield from loader
        epoch += 1


def fit(
    model: torch.nn.Module,
    loss_fn: LossFn,
    dataset: torch.utils.data.Dataset,
    cfg: TrainConfig,
    *,
    kind: str,
    checkpoint: Path,
    payload: PayloadFn,
    resume: bool = True,
    desc: str = "training",
) -> dict[str, float]:
    """Train `model` for cfg.steps, checkpointing to `checkpoint`; returns the last smoothed losses."""
    rank, _ = distributed.setup()
    torch.manual_seed(cfg.seed + rank)
    gen = torch.Generator().manual_seed(cfg.seed * 7919 + rank)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, betas=(0.9, 0.99), weight_decay=cfg.weight_decay)
    step = 0
    if resume and checkpoint.exists():
        data = load_checkpoint(checkpoint, kind)
        load_state(model, data["state"], checkpoint)
        if "train" in data:
            opt.load_state_dict(data["train"]["optimizer"])
            step = int(data["train"]["step"])

    def schedule(s: int) -> float:
        if s < cfg.warmup:
            return (s + 1) / cfg.warmup
        return 0.5 * (1 + math.cos(math.pi * min(1.0, (s - cfg.warmup) / max(1, cfg.steps - cfg.warmup))))

    def save() -> None:
        if distributed.is_main():
            train_state = {"step": step, "optimizer": opt.state_dict()}
            save_checkpoint(checkpoint, kind, {**payload(model), "train": train_state})

    smooth: dict[str, float] = {}
    bar = tqdm(
        total=cfg.steps, initial=step, desc=desc, disable=not distributed.is_main(), dynamic_ncols=True
    )
    model.train()
    for batch in _batches(dataset, cfg.batch_size, cfg.seed, rank):
        if step >= cfg.steps:
            break
        for group in opt.param_groups:
            group["lr"] = cfg.lr * schedule(step)
        losses = loss_fn(model, batch, gen)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        distributed.average_gradients(params)
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        step += 1
        for k, v in losses.items():
            if v.dim() == 0 and v.is_floating_point():
                value = float(v.detach())
                smooth[k] = 0.98 * smooth.get(k, value) + 0.02 * value
        bar.update(1)
        bar.set_postfix(loss=f"{smooth['total']:.4f}")
        if step % cfg.checkpoint_every == 0:
            save()
    bar.close()
    save()
    distributed.barrier()
    model.eval()
    return smooth
