"""``loadtwin replay LOG --to HOST:PORT [--speed X]``: stream a log as UDP sensor packets.

Each row becomes one sensor packet, paced by the log's ``t`` column divided by ``--speed``
(0 or ``inf``: as fast as possible), exactly as a machine would send them (see
:mod:`loadtwin.realtime.replay`).
"""

from __future__ import annotations

import argparse

from loadtwin.realtime.replay import run_replay


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser("replay", help="stream a sensor log as UDP sensor packets")
    p.add_argument("log", metavar="LOG", help="log file (.parquet or .csv, the log schema)")
    p.add_argument(
        "--to",
        required=True,
        metavar="HOST:PORT",
        help="where to send the packets (e.g. 127.0.0.1:5005)",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="speed factor (default 1; 0 or inf: as fast as possible)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    return run_replay(args.log, args.to, args.speed)
