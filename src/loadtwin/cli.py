"""The ``loadtwin`` command line: a thin argparse front over typed command functions.

Why argparse: it is in the standard library (no dependency for a tool that runs on machine PCs),
subcommands map one-to-one to modules in :mod:`loadtwin.commands`, and every command is a plain
``run(args) -> int`` that tests call directly. Each module defines ``register(subparsers)`` and
``run(args)``. Only the module of the verb that runs is imported (:data:`VERBS` lists the rest
for ``--help``), so ``loadtwin --help`` loads no numerical library.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
import warnings
from collections.abc import Sequence
from typing import Any

from loadtwin import __version__
from loadtwin.errors import LoadtwinError

VERBS: dict[str, str] = {
    "machine": "show or check a machine file",
    "simulate": "run the digital twin on a scenario and write a log (Parquet, or CSV)",
    "calibrate": "calibrate a payload estimator from logs with known payloads",
    "estimate": "estimate the payload over a log with a calibration",
    "zero": "tare a calibration from an empty-bucket recording (start of a shift)",
    "buckets": "the buckets and loads of a log (fill/dump events, weights, totals)",
    "stability": "stability over a log: margins, allowable weight, status (and a plot)",
    "reproduce": "reproduce the papers' experiments on the twin (figures and tables)",
    "replay": "stream a sensor log as UDP sensor packets or CAN frames",
    "serve": "live service: UDP sensor packets in, payload and stability out, browser display",
    "record": "recordings of serve: recover a live or damaged file",
    "tickets": "the tickets (closed loads) of a serve recording",
    "log": "import CAN files / ROS 2 bags as logs, export logs as bags / CAN files",
    "demo": "the twin as a live machine + the service + the browser display",
    "study": "Monte-Carlo studies over machines, builds, payloads and slopes on Dask",
    "bench": "benchmark twin, estimators, pipeline, service and accuracy against baselines",
}
"""Verb → its one-line help (the same text its module registers; a test checks they agree).
``--help`` and ``--version`` list these without importing any command module (start-up)."""


def _verb_of(argv: Sequence[str]) -> str | None:
    """The command verb of ``argv`` (its first argument that is not an option), if any."""
    for a in argv:
        if not a.startswith("-"):
            return a if a in VERBS else None
    return None


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The parser: every verb listed; ``verb``'s arguments registered by its command module
    (imported here, and only that one: the heavy libraries load for the command that runs).
    ``verb=None`` registers them all."""
    parser = argparse.ArgumentParser(
        prog="loadtwin",
        description="Digital twin of a tractor front loader: payload estimation, stability, "
        "real-time display. SI units throughout.",
    )
    parser.add_argument("--version", action="version", version=f"loadtwin {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in VERBS.items():
        if verb is None or name == verb:
            importlib.import_module(f"loadtwin.commands.{name}").register(sub)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``loadtwin`` console script; returns the exit code."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    verb = _verb_of(args_in)
    parser = build_parser(verb) if verb is not None else _listing_parser()
    args = parser.parse_args(args_in)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        with warnings.catch_warnings():
            warnings.showwarning = functools.partial(_show_warning, args.command)
            code: int = args.run(args)
        return code
    except LoadtwinError as exc:
        print(f"loadtwin {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"loadtwin {args.command}: interrupted", file=sys.stderr)
        return 130


def _show_warning(
    command: str, message: Warning | str, category: type[Warning], *_: Any, **__: Any
) -> None:
    """A warning on stderr as the command's own line (not Python's file:line form)."""
    print(f"loadtwin {command}: warning: {message}", file=sys.stderr)


def _listing_parser() -> argparse.ArgumentParser:
    """The parser without any command module (``loadtwin``, ``--help``, ``--version``)."""
    return build_parser(verb="")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
