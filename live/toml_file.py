"""Reading a TOML file the user names (`--config`, `--osc-map`): a table, or one line saying why not."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dany.engine.errors import UserError


def read_toml(path: str | Path, option: str) -> dict[str, Any]:
    """The file's top-level table; UserError naming `option` and the file otherwise."""
    path = Path(path)
    where = f"{option} {path}"
    try:
        import tomllib
    except ImportError:  # Python 3.10
        try:
            import tomli as tomllib
        except ImportError:
            raise UserError(f"{option} needs Python 3.11 or the tomli package") from None
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise UserError(f"{where}: no such file") from None
    except UnicodeDecodeError as exc:
        raise UserError(f"{where}: not UTF-8 text (byte {exc.start}), so not a TOML file") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise UserError(f"{where}: not a readable TOML file ({exc})") from exc
