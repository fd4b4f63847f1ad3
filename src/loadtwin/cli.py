"""The ``loadtwin`` command line: a thin argparse front over typed command functions.

Why argparse: it is in the standard library (no dependency for a tool that runs on machine PCs),
subcommands map one-to-one to modules in :mod:`loadtwin.commands`, and every command is a plain
``run(args) -> int`` that tests call directly. Each module defines ``register(subparsers)`` and
``run(args)``; a verb whose module is not installed is simply absent from ``--help``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from loadtwin import __version__
from loadtwin.errors import LoadtwinError

VERBS = (
    "machine",
    "simulate",
    "calibrate",
    "estimate",
    "stability",
    "reproduce",
    "replay",
    "serve",
    "log",
    "demo",
    "bench",
)


def build_parser() -> argparse.ArgumentParser:
    """The full parser, with every available command registered."""
    parser = argparse.ArgumentParser(
        prog="loadtwin",
        description="Digital twin of a tractor front loader: payload estimation, stability, "
        "real-time display. SI units throughout.",
    )
    parser.add_argument("--version", action="version", version=f"loadtwin {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for verb in VERBS:
        try:
            mod = importlib.import_module(f"loadtwin.commands.{verb}")
        except ModuleNotFoundError as exc:
            if exc.name == f"loadtwin.commands.{verb}":
                continue
            raise
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``loadtwin`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        code: int = args.run(args)
        return code
    except LoadtwinError as exc:
        print(f"loadtwin {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"loadtwin {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
