"""The `d3human` command line. Each subcommand lives in `commands/<name>.py`.

A command module defines `HELP` (one line), `add_arguments(parser)` and `run(args) -> int`.
Commands whose module is not built yet answer "not implemented yet" with exit code 2.
Heavy imports (torch, bpy) happen inside `run`, so `d3human --help` stays instant.
"""

from __future__ import annotations

import argparse
import importlib
import io
import sys

from .core.errors import D3HumanError

# subcommand name -> module under d3human_addon.commands (import is a Python keyword)
COMMANDS = {
    "synth": "synth",
    "reconstruct": "reconstruct",
    "eval": "evaluate",
    "build-blend": "build_blend",
    "export": "export",
    "validate": "validate",
    "import": "import_sequence",
    "prepare": "prepare",
    "batch": "batch",
    "demo": "demo",
}


def _load(module_name: str):
    try:
        return importlib.import_module(f"{__package__}.commands.{module_name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"{__package__}.commands.{module_name}":
            return None
        raise


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    parser = argparse.ArgumentParser(
        prog="d3human",
        description="Reconstruct separate clothing and body meshes from a monocular video.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = {}
    for name, module_name in COMMANDS.items():
        module = _load(module_name)
        modules[name] = module
        if module is None:
            sub.add_parser(name, help="(not implemented yet)", add_help=False)
            continue
        module.add_arguments(sub.add_parser(name, help=module.HELP, description=module.HELP))
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    for stream in (sys.stdout, sys.stderr):
        # A file name that is not valid UTF-8 prints escaped rather than raising
        # UnicodeEncodeError after the command has done its work.
        if isinstance(stream, io.TextIOWrapper):
            stream.reconfigure(errors="backslashreplace")
    parser, modules = build_parser()
    args, extra = parser.parse_known_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    module = modules[args.command]
    if module is None:
        print(f"d3human {args.command}: not implemented yet", file=sys.stderr)
        return 2
    if extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return int(module.run(args) or 0)
    except D3HumanError as exc:
        from .core.io.report import printable

        print(f"d3human {args.command}: error: {printable(exc, keep_newlines=True)}",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"d3human {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
