"""The `dany` command line: one module per subcommand, imported only when used."""

from __future__ import annotations

import argparse
import importlib
import sys

from dany.engine.errors import DanyError

# subcommand -> (module providing configure(parser) and run(args) -> int, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "data": ("dany.live.commands.data", "import takes (CMU BVH pairs, AIST-M) into dany's .npz pair files"),
    "train": ("dany.live.commands.train", "train the VQ-VAE, DPGD and DMTD (vqvae|dpgd|dmtd|all)"),
    "generate": ("dany.live.commands.generate", "generate a partner for a recorded lead, offline"),
    "live": ("dany.live.commands.live", "dance live: lead over OSC, music from the sound card, partner out"),
    "replay": (
        "dany.live.commands.replay",
        "send a recorded lead over OSC at its real pace, like a mocap rig",
    ),
    "view": ("dany.live.commands.view", "see the couple dance: window, PNG, video or GIF"),
    "evaluate": (
        "dany.live.commands.evaluate",
        "the paper's metrics, duet metrics, baselines and the lambda study",
    ),
    "bench": ("dany.live.commands.bench", "latency benchmarks of the stream engine and generation"),
}


def _load(name: str):
    module_name, _ = COMMANDS[name]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            return None
        raise


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dany", description="dany: a live partner dancer (DanY, ACM MM 2023, streaming)."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        module = _load(name)
        p = sub.add_parser(name, help=help_text, description=help_text)
        if module is not None:
            module.configure(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if args._module is None:
        print(f"dany {args.command}: not built yet", file=sys.stderr)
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
