"""`delta4` command-line entry point.

Each subcommand lives in its own module of this package exposing ``add_parser(subparsers)``
and ``run(args) -> int``. A user's mistake (a :class:`~delta4_env.errors.Delta4Error` or a
``ValueError``) prints one line on stderr and exits 2; never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from delta4_env.errors import Delta4Error

SUBCOMMANDS = ("benchmark", "evaluate", "perf", "train", "hil")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="delta4", description="4-DOF parallel robot: simulate, control, learn, run on the rig."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"delta4_env.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"delta4_env.cli.{name}":
                continue  # subcommand not part of this build
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print("delta4: interrupted", file=sys.stderr)
        return 130
    except (Delta4Error, ValueError, FileNotFoundError) as exc:
        print(f"delta4 {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
