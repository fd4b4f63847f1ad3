"""One module per CLI verb: ``register(subparsers)`` and ``run(args) -> int``."""

from __future__ import annotations

import argparse

from loadtwin.machine import Machine
from loadtwin.machine.weighing import read_weighing
from loadtwin.stability.weighing import fit_weighing


def add_machine_option(p: argparse.ArgumentParser) -> None:
    """The ``--machine reference|FILE`` option every machine-aware command takes."""
    p.add_argument(
        "--machine",
        default="reference",
        metavar="reference|FILE",
        help="machine file (TOML) or 'reference' for the built-in machine",
    )


def add_weighing_option(p: argparse.ArgumentParser) -> None:
    """The ``--weighing RECORD`` option of the commands that assess stability."""
    p.add_argument(
        "--weighing",
        default=None,
        metavar="RECORD.toml",
        help="weighing record (wheel-scale readings, `loadtwin machine weigh`): the stability "
        "uses the machine file with its chassis mass and COG fitted to it (the estimator "
        "keeps the machine file as given)",
    )


def weighed(machine: Machine, record: str | None) -> Machine:
    """The machine for the stability assessment: ``machine`` fitted to the weighing
    ``record`` (a path), or ``machine`` itself without one."""
    if record is None:
        return machine
    return fit_weighing(machine, read_weighing(record), source=record).machine
