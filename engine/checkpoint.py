"""Checkpoints carry their config; loading rebuilds the model from it (weights_only loads)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from dany.engine.errors import CheckpointError

FORMAT = "dany-checkpoint-1"


def save_checkpoint(path: str | Path, kind: str, payload: dict[str, Any]) -> None:
    """Write atomically: a crash mid-write never leaves a broken checkpoint behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, "kind": kind, **payload}, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict[str, Any]:
    """Load with weights_only=True; a corrupt, foreign or wrong-kind file raises CheckpointError."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a dany checkpoint")
    if kind is not None and data.get("kind") != kind:
        raise CheckpointError(f"{path}: is a {data.get('kind')!r} checkpoint, expected {kind!r}")
    return data


def load_state(module: torch.nn.Module, state: dict[str, torch.Tensor], path: str | Path) -> None:
    """Strict state load; a mismatch with the config raises CheckpointError naming the file."""
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "state does not fit"
        raise CheckpointError(f"{path}: weights do not fit the model config ({first})") from exc
