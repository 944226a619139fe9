"""Checks and messages the subcommands share: output paths, thread counts, one-line warnings.

Light: imported by every command module at parse time.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from dany.engine.errors import UserError


def check_out_file(path: Path, option: str = "--out") -> None:
    """Make an output file's folder ready: a missing folder is created, but only inside one that
    exists (`--out out/x.npz` in a fresh clone works; a typo must not create folders wherever it
    points)."""
    folder = path.resolve().parent
    if not folder.is_dir():
        check_out_dir(folder, option)
        folder.mkdir()


def check_out_dir(path: Path, option: str = "--out") -> None:
    """An output folder the command owns: it may be created, but only inside a folder that exists."""
    if path.exists() and not path.is_dir():
        raise UserError(f"{option} {path}: not a folder")
    if not path.exists() and not path.resolve().parent.is_dir():
        raise UserError(f"{option} {path}: folder {path.resolve().parent} does not exist")


def check_at_least(value: int | None, low: int, option: str) -> None:
    """A whole-number option with a lower bound (None: not given)."""
    if value is not None and value < low:
        raise UserError(f"{option} must be at least {low}, got {value}")


def check_positive(value: float | None, option: str) -> None:
    """A finite number above zero (None: not given)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UserError(f"{option} must be a positive number, got {value:g}")


MAX_SEED = 2**63 - 1  # torch and numpy both take 0..2**63-1 (and the evaluation adds to it)


def check_seed(seed: int, option: str = "--seed") -> None:
    """A noise seed torch and numpy accept: a whole number from 0 to 2**63-1."""
    if not 0 <= seed <= MAX_SEED:
        raise UserError(f"{option} must be a whole number from 0 to 2**63-1, got {seed}")


def warn(command: str, text: str) -> None:
    """A one-line warning on stderr, in the form of the CLI's errors."""
    print(f"dany {command}: warning: {text}", file=sys.stderr)
