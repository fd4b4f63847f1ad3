"""``loadtwin replay LOG --to HOST:PORT [--speed X]``: stream a log as UDP sensor packets.

Each row becomes one sensor packet, paced by the log's ``t`` column divided by ``--speed``
(0 or ``inf``: as fast as possible), exactly as a machine would send them (see
:mod:`loadtwin.realtime.replay`). With ``--can-interface KIND --can-channel NAME [--dbc FILE]
[--map MAP.toml]`` the log goes out as CAN frames instead (each DBC message at its cycle time,
:mod:`loadtwin.realtime.can_source`), and the bus load is printed first.
"""

from __future__ import annotations

import argparse
import sys

from loadtwin.commands.canopts import add_can_options, can_input
from loadtwin.realtime.can_source import run_can_replay
from loadtwin.realtime.replay import run_replay


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser("replay", help="stream a sensor log as UDP sensor packets or CAN frames")
    p.add_argument("log", metavar="LOG", help="log file (.parquet or .csv, the log schema)")
    p.add_argument(
        "--to",
        default=None,
        metavar="HOST:PORT",
        help="where to send the packets (e.g. 127.0.0.1:5005); or --can-interface",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="speed factor (default 1; 0 or inf: as fast as possible)",
    )
    add_can_options(p, "send the log as CAN frames on this bus instead of UDP")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    can = can_input(args)
    if can is not None:
        if args.to is not None:
            print("loadtwin replay: give --to or --can-interface, not both", file=sys.stderr)
            return 2
        return run_can_replay(args.log, can, args.speed)
    if args.to is None:
        print("loadtwin replay: --to HOST:PORT (or --can-interface) is required", file=sys.stderr)
        return 2
    return run_replay(args.log, args.to, args.speed)
