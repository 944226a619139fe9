"""The device a `--device` option names, checked once at the boundary.

The engine then builds or moves every tensor the model sees onto that device; the
noise generator stays on the CPU, so every device draws the same noise.
"""

from __future__ import annotations

import torch

from dany.engine.errors import UserError


def resolve_device(text: str) -> torch.device:
    """The torch device for "cpu", "cuda" or "cuda:N"; UserError (one line) for others or absent ones."""
    name = str(text).strip().lower()
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        device = None
    if device is None or device.type not in ("cpu", "cuda") or (device.type == "cpu" and device.index):
        raise UserError(f"unknown device {text!r}: use cpu or cuda[:N]")
    if device.type == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise UserError(f"--device {text}: no CUDA device here")
    count = torch.cuda.device_count()
    if device.index is not None and device.index >= count:
        raise UserError(
            f"--device {text}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}"
        )
    return device
