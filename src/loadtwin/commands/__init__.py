"""One module per CLI verb: ``register(subparsers)`` and ``run(args) -> int``."""

from __future__ import annotations

import argparse


def add_machine_option(p: argparse.ArgumentParser) -> None:
    """The ``--machine reference|FILE`` option every machine-aware command takes."""
    p.add_argument(
        "--machine",
        default="reference",
        metavar="reference|FILE",
        help="machine file (TOML) or 'reference' for the built-in machine",
    )
