"""The `dany` command line: one module per subcommand, imported only when used.

`dany --help` lists the subcommands from COMMANDS alone, and `dany CMD ...` imports
only CMD's module, whose top level and `configure` import nothing heavy (no torch,
scipy, librosa or moderngl: those wait for `run`), so help and usage errors are quick.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from dany import __version__
from dany.engine.errors import DanyError

# subcommand -> (module providing configure(parser) and run(args) -> int, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "data": ("dany.live.commands.data", "import takes (CMU BVH pairs, AIST-M) into dany's .npz pair files"),
    "train": (
        "dany.live.commands.train",
        "train the VQ-VAE, DPGD, DMTD and its one-pass student (vqvae|dpgd|dmtd|distill|all)",
    ),
    "generate": ("dany.live.commands.generate", "generate a partner for a recorded lead, offline"),
    "live": ("dany.live.commands.live", "dance live: lead over OSC, music from the sound card, partner out"),
    "replay": (
        "dany.live.commands.replay",
        "send a recorded lead over OSC at its real pace, like a mocap rig",
    ),
    "view": ("dany.live.commands.view", "see the couple dance: window, PNG, video or GIF"),
    "export": (
        "dany.live.commands.export",
        "a motion file as BVH (one dancer, or the couple as two files), or played as a VMC performer",
    ),
    "evaluate": (
        "dany.live.commands.evaluate",
        "the paper's metrics, duet metrics, baselines and the lambda study",
    ),
    "bench": ("dany.live.commands.bench", "latency benchmarks of the stream engine and generation"),
}


def _chosen(argv: list[str]) -> str | None:
    """The subcommand argv names: its first argument that is not an option (dany has no option values)."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; given argv, only the subcommand it names is configured (and its module imported)."""
    parser = argparse.ArgumentParser(
        prog="dany", description="dany: a live partner dancer (DanY, ACM MM 2023, streaming)."
    )
    parser.add_argument("--version", action="version", version=f"dany {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = None if argv is None else _chosen(argv)
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if argv is None or name == chosen:
            module = importlib.import_module(module_name)
            module.configure(p)
            p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._module.run(args) or 0)
    except DanyError as exc:
        print(f"dany {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dany {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
