"""The CAN options of ``serve`` and ``replay``: ``--can-interface --can-channel --dbc --map``."""

from __future__ import annotations

import argparse

from loadtwin.realtime.can_source import CanInput

__all__ = ["add_can_options", "can_input"]


def add_can_options(p: argparse.ArgumentParser, what: str) -> None:
    """``--can-interface --can-channel --dbc --map`` (python-can's words)."""
    g = p.add_argument_group("CAN bus", f"{what} (python-can; see docs/interfaces.md)")
    g.add_argument(
        "--can-interface",
        default=None,
        metavar="KIND",
        help="python-can interface: socketcan, virtual, pcan, kvaser, ... (default: no CAN)",
    )
    g.add_argument("--can-channel", default="can0", metavar="NAME", help="bus name (can0)")
    g.add_argument(
        "--dbc", default="reference", metavar="FILE", help="DBC file (default: the reference)"
    )
    g.add_argument(
        "--map",
        default="reference-can",
        metavar="MAP.toml",
        help="map file: DBC signal -> log channel, unit, scale (default: reference-can)",
    )


def can_input(args: argparse.Namespace) -> CanInput | None:
    """The CAN source of ``args``, or None without ``--can-interface``."""
    if not getattr(args, "can_interface", None):
        return None
    return CanInput(args.can_interface, args.can_channel, args.dbc, args.map)
