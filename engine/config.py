"""Typed, frozen configs that reject unknown keys, and their round trip through dicts."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A config dict that does not fit its dataclass."""


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Build config `cls` from `data`; unknown keys raise ConfigError naming them."""
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown keys {', '.join(unknown)}")
    kwargs = {}
    for name, value in data.items():
        ftype = fields[name].type
        if isinstance(value, list) and "tuple" in str(ftype):
            value = tuple(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from exc


def to_dict(config: Any) -> dict[str, Any]:
    """Plain dict of a config dataclass (safe for torch.save with weights_only loads)."""
    return dataclasses.asdict(config)


def replace(config: T, **changes: Any) -> T:
    """A copy of `config` with `changes`; unknown keys raise ConfigError."""
    return from_dict(type(config), {**to_dict(config), **changes})
