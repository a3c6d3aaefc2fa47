"""The ``exotraj`` command line: a thin dispatcher over :mod:`exotraj.commands`.

Each module in ``exotraj.commands`` defines ``register(subparsers)``, adding its sub-commands
with ``set_defaults(func=...)``; ``func(args)`` returns the exit code. A sub-command with
``--config FILE.toml`` (:mod:`exotraj.commands.config_file`) takes its defaults from the file. User errors
(:class:`~exotraj.errors.ExotrajError`) print one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from exotraj import __version__
from exotraj.errors import ExotrajError

COMMAND_MODULES = ("data", "demo", "models", "control", "runtime", "export", "report", "hardware", "transfer",
                   "loop", "faults", "sweep")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="exotraj",
        description="Hip-exoskeleton assistance: predict the next 200 ms of hip motion (one-step flow "
                    "matching), turn it into torque (MPC), run both in a 200 Hz loop.")
    parser.add_argument("--version", action="version", version=f"exotraj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(f"exotraj.commands.{name}")
        except ModuleNotFoundError as e:  # a command group not built yet
            if e.name == f"exotraj.commands.{name}":
                continue
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from exotraj.commands.config_file import apply_config

    parser = build_parser()
    try:
        apply_config(parser, argv)  # a sub-command's --config FILE.toml: its defaults, before parsing
    except ExotrajError as e:
        print(f"exotraj: error: {e}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ExotrajError as e:
        print(f"exotraj: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("exotraj: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
