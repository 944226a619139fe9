"""The distribution: one top-level `dany` package, no generic names, `python -m dany`."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import dany

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("generic", ["engine", "live", "viewer"])
def test_generic_top_level_names_are_not_importable(generic: str, tmp_path: Path) -> None:
    result = _python(f"import {generic}", tmp_path)
    assert result.returncode != 0 and f"No module named '{generic}'" in result.stderr


def test_a_users_own_engine_module_does_not_shadow_dany(tmp_path: Path) -> None:
    (tmp_path / "engine.py").write_text("RAISE = 1\n")
    result = _python(
        "import dany.engine.errors, dany.live.cli; print(dany.engine.errors.DanyError.__name__)", tmp_path
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "DanyError"


def test_python_dash_m_dany_is_the_command(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "dany", "--version"], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"dany {dany.__version__}"


def test_every_package_folder_is_listed_for_the_build() -> None:
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"dany"} | {
        "dany." + ".".join(init.parent.relative_to(ROOT).parts)
        for top in ("engine", "live", "viewer")
        for init in (ROOT / top).rglob("__init__.py")
    }
    assert listed == found


def test_the_wheel_holds_only_dany_and_the_default_model(tmp_path: Path) -> None:
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns(
        ".git", ".venv", "data", "tests", "docs", "build", "*.egg-info", "__pycache__"
    )
    shutil.copytree(ROOT, src, ignore=ignore)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            str(src),
            "-w",
            str(tmp_path),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = tmp_path.glob("dany-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        top_level = next(n for n in names if n.endswith("top_level.txt"))
        assert zf.read(top_level).decode().split() == ["dany"]
    tops = {n.split("/")[0] for n in names}
    assert tops == {"dany", f"dany-{dany.__version__}.dist-info"}
    assert "dany/engine/models/default.pt" in names
    assert "dany/__main__.py" in names and "dany/live/cli.py" in names


def test_engine_imports_nothing_from_live_or_viewer() -> None:
    offenders = []
    for path in (ROOT / "engine").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [
                f"{path.relative_to(ROOT)}: {n}" for n in names if n.startswith(("dany.live", "dany.viewer"))
            ]
    assert offenders == []
