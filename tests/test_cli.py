"""The `dany` command line: subcommands listed, help without heavy imports, user errors are one line."""

from __future__ import annotations

import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import one_line_error

import dany
from dany.engine.model.danymodel import DanyModel, ModelConfig
from dany.engine.model.denoiser import DenoiserConfig
from dany.engine.model.vqvae import VQVAEConfig
from dany.engine.motion.files import read_npz, save_take
from dany.engine.motion.take import Take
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


HEAVY = ("torch", "scipy", "librosa", "moderngl", "matplotlib")


def test_help_of_dany_and_of_every_subcommand_imports_nothing_heavy():
    """`dany --help` and `dany CMD --help` stay quick: no torch, scipy, librosa, moderngl, matplotlib."""
    code = f"""
import contextlib, io, sys
from dany.live.cli import main
for argv in [["--help"], *([name, "--help"] for name in {SUBCOMMANDS!r}), ["data", "import", "--help"]]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            main(argv)
        except SystemExit as exit_:
            assert exit_.code == 0, (argv, exit_.code)
    assert out.getvalue().startswith("usage: dany"), argv
    loaded = [m for m in {HEAVY!r} if m in sys.modules]
    assert not loaded, (argv, loaded)
print("ok")
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_only_the_chosen_subcommand_module_is_imported():
    modules = sorted(module for module, _ in COMMANDS.values())
    code = (
        "import sys; from dany.live.cli import main\n"
        "try:\n    main(['view', '--help'])\nexcept SystemExit:\n    pass\n"
        f"print([m for m in {modules!r} if m in sys.modules])"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.splitlines()[-1] == "['dany.live.commands.view']", done.stderr


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"dany {dany.__version__}"


def test_broken_import_inside_a_subcommand_is_not_hidden(monkeypatch, tmp_path):
    (tmp_path / "dany_broken_cmd.py").write_text("import a_dependency_that_is_not_installed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(COMMANDS, "bench", ("dany_broken_cmd", "latency benchmarks"))
    with pytest.raises(ModuleNotFoundError, match="a_dependency_that_is_not_installed"):
        cli.build_parser()


def test_evaluate_batches_on_every_core_and_generate_on_one():
    """`dany evaluate` runs many partners in one pass, so its threads default to the machine's cores;
    `dany generate` keeps one (a single partner's calls are too small to share)."""
    for command, threads in (("evaluate", os.cpu_count() or 1), ("generate", 1)):
        argv = [command, "--out", "x", "--lead", "x.npz"]
        args, _ = cli.build_parser(argv).parse_known_args(argv)
        assert args.threads == threads, command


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
        ("x.npz", ["--alpha", "nan"], ["alpha must be a finite number, got nan"]),
        ("x.npz", ["--alpha", "inf"], ["alpha must be a finite number, got inf"]),
        ("x.npz", ["--threads", "0"], ["--threads must be at least 1, got 0"]),
        ("x.npz", ["--device", "tpu"], ["unknown device 'tpu'"]),
        ("x.npz", ["--follow-tempo"], ["--follow-tempo needs --music FILE"]),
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


def standing_lead(frames: int, unit: float = 1.0) -> np.ndarray:
    """A person 1.6 m tall swaying in place, in metres (unit 1000: in millimetres)."""
    pose = np.zeros((24, 3), np.float32)
    pose[:, 1] = np.linspace(0.0, 1.6, 24)
    sway = 0.05 * np.sin(np.arange(frames) / 5.0)
    lead = np.repeat(pose[None], frames, axis=0)
    lead[:, :, 0] += sway[:, None]
    return (lead * unit).astype(np.float32)


def generate_args(tmp_path: Path, model_file: Path, lead: Path) -> list[str]:
    out = tmp_path / "out.npz"
    return [
        "generate",
        "--lead",
        str(lead),
        "--out",
        str(out),
        "--checkpoint",
        str(model_file),
        "--steps",
        "1",
    ]


def test_generate_refuses_an_output_folder_that_does_not_exist(tmp_path, model_file, capsys):
    argv = [
        "generate",
        "--lead",
        "lead.npz",
        "--out",
        "/nonexistent/dir/x.npz",
        "--checkpoint",
        str(model_file),
    ]
    assert main(argv) == 2
    one_line_error(capsys, "dany generate: error:", "folder /nonexistent does not exist")
    assert not Path("/nonexistent").exists()


def test_generate_of_a_lead_shorter_than_one_unit_is_an_error(tmp_path, model_file, capsys):
    lead = tmp_path / "short.npz"
    save_take(lead, Take("short", standing_lead(2), 30.0))
    assert main(generate_args(tmp_path, model_file, lead)) == 2
    one_line_error(capsys, "the lead has 2 frames", "at least one unit (8 frames) is needed")
    assert not (tmp_path / "out.npz").exists()


def test_generate_warns_about_a_lead_in_millimetres(tmp_path, model_file, capsys):
    lead = tmp_path / "mm.npz"
    save_take(lead, Take("mm", standing_lead(16, unit=1000.0), 30.0))
    assert main(generate_args(tmp_path, model_file, lead)) == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if "warning" in line]
    assert warnings == [
        f"dany generate: warning: {lead}: the lead is 1600 m tall: is it in millimetres? dany expects metres"
    ]
    assert "wrote" in captured.out
    # a lead in metres gets no warning
    save_take(lead, Take("m", standing_lead(16), 30.0))
    assert main(generate_args(tmp_path, model_file, lead)) == 0
    assert "warning" not in capsys.readouterr().err


def test_a_text_file_named_npz_is_not_a_motion_file(tmp_path, model_file, capsys):
    lead = tmp_path / "notes.npz"
    lead.write_text("lead: 24 joints, see the README\n")
    assert main(generate_args(tmp_path, model_file, lead)) == 2
    err = one_line_error(capsys, f"{lead}: not a .npz motion file")
    assert "allow_pickle" not in err


def test_generate_follows_the_tempo_of_a_music_file(tmp_path, model_file, capsys):
    lead = tmp_path / "lead.npz"
    save_take(lead, Take("lead", standing_lead(150), 30.0))
    kick = Path(__file__).resolve().parent / "data" / "808kick120bpm.mp3"
    args = [*generate_args(tmp_path, model_file, lead), "--music", str(kick), "--follow-tempo"]
    assert main(args) == 0
    assert "on a clock following the music's tempo (1.00-1.00x)" in capsys.readouterr().out  # a steady loop
    take = read_npz(tmp_path / "out.npz")
    assert take.partner.shape == (150, 24, 3) and take.aligned.shape == (150,)
    # a troupe comes back on the room's frames too
    assert main([*args, "--partners", "2"]) == 0
    take = read_npz(tmp_path / "out.npz")
    assert take.troupe.shape == (150, 1, 24, 3) and take.troupe_aligned.shape == (150, 1)


def test_generate_creates_one_missing_output_folder(tmp_path, model_file, capsys):
    lead = tmp_path / "lead.npz"
    save_take(lead, Take("lead", standing_lead(16), 30.0))
    args = generate_args(tmp_path, model_file, lead)
    out = tmp_path / "out" / "partner.npz"  # `--out out/partner.npz` in a fresh clone
    args[args.index("--out") + 1] = str(out)
    assert main(args) == 0
    assert read_npz(out).partner.shape == (16, 24, 3)
