"""The `dany` command line: subcommands listed, unbuilt ones say so, user errors are one line."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

import pytest
import torch

from dany.engine.model.danymodel import DanyModel, ModelConfig
from dany.engine.model.denoiser import DenoiserConfig
from dany.engine.model.vqvae import VQVAEConfig
from dany.live import cli
from dany.live.cli import COMMANDS, main

SUBCOMMANDS = ("data", "train", "generate", "live", "replay", "view", "evaluate", "bench")
TINY_MODEL = ModelConfig(
    window_units=4,
    vqvae=VQVAEConfig(codebook_size=32, code_dim=16, hidden=32, res_blocks=1),
    denoiser=DenoiserConfig(dim=32, layers=1, heads=2),
)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("cli_model") / "model.pt"
    DanyModel(TINY_MODEL).save(path)
    return path


def one_line_error(capsys, *needles: str) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in captured.err + captured.out
    for needle in needles:
        assert needle in err
    return err


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: dany")
    for name in SUBCOMMANDS:
        assert f"    {name} " in out, name


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_each_subcommand_has_help(name, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([name, "--help"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: dany {name}")


def test_no_subcommand_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "usage: dany" in capsys.readouterr().out


def test_missing_subcommand_module_says_not_built_yet(monkeypatch, capsys):
    monkeypatch.setitem(
        COMMANDS, "bench", ("dany.live.commands.no_such_command_module", "latency benchmarks")
    )
    assert main(["bench"]) == 2
    assert one_line_error(capsys) == "dany bench: not built yet"


def test_broken_import_inside_a_subcommand_is_not_hidden(monkeypatch, tmp_path):
    (tmp_path / "dany_broken_cmd.py").write_text("import a_dependency_that_is_not_installed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(COMMANDS, "bench", ("dany_broken_cmd", "latency benchmarks"))
    with pytest.raises(ModuleNotFoundError, match="a_dependency_that_is_not_installed"):
        cli.build_parser()


def test_console_script_points_at_the_cli():
    try:
        scripts = metadata.entry_points(group="console_scripts")
    except metadata.PackageNotFoundError:
        pytest.skip("dany is not installed")
    dany = [ep for ep in scripts if ep.name == "dany"]
    if not dany:
        pytest.skip("dany is not installed")
    assert dany[0].value == "dany.live.cli:main"


def test_missing_lead_file_exits_2_with_one_line_and_no_traceback(tmp_path, model_file, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["generate", "--lead", "missing.bvh", "--out", "x.npz", "--checkpoint", str(model_file)]
    assert main(argv) == 2
    err = one_line_error(capsys, "missing.bvh", "no such file")
    assert err.startswith("dany generate: error:")
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.parametrize(
    ("out_name", "extra", "needles"),
    [
        ("x.npz", ["--lambda", "1.5"], ["lambda must lie in [0, 1]", "1.5"]),
        ("x.npz", ["--steps", "0"], ["steps"]),
        ("x.txt", [], ["x.txt", "must be a .npz file"]),
    ],
)
def test_bad_generate_options_are_one_line_errors(tmp_path, model_file, capsys, out_name, extra, needles):
    argv = [
        "generate",
        "--lead",
        "missing.bvh",
        "--out",
        str(tmp_path / out_name),
        "--checkpoint",
        str(model_file),
    ]
    assert main(argv + extra) == 2
    one_line_error(capsys, "dany generate: error:", *needles)


def test_corrupt_checkpoint_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00not a checkpoint")
    argv = ["generate", "--lead", "lead.bvh", "--out", str(tmp_path / "x.npz"), "--checkpoint", str(bad)]
    assert main(argv) == 2
    one_line_error(capsys, "dany generate: error:", "bad.pt", "not a readable checkpoint")


def test_unreadable_lead_file_is_a_one_line_error(tmp_path, model_file, capsys):
    lead = tmp_path / "lead.bvh"
    lead.write_text("HIERARCHY\nROOT hip\n{\n")
    argv = [
        "generate",
        "--lead",
        str(lead),
        "--out",
        str(tmp_path / "x.npz"),
        "--checkpoint",
        str(model_file),
    ]
    assert main(argv) == 2
    one_line_error(capsys, "dany generate: error:", "lead.bvh", "not a valid BVH")


def test_data_import_of_missing_folder_is_a_one_line_error(tmp_path, capsys):
    assert main(["data", "import", str(tmp_path / "nowhere"), "--out", str(tmp_path / "out")]) == 2
    one_line_error(capsys, "dany data: error:", "nowhere", "not a folder")


def test_missing_required_option_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["generate", "--out", "x.npz"])
    assert exit_.value.code == 2
    assert "--lead" in capsys.readouterr().err
