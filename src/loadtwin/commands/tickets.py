"""``loadtwin tickets RECORD.mcap [...] [--out DIR] [--json]``: the tickets of a recording.

``serve`` records every weighed bucket on ``/loadtwin/buckets`` and every closed load's
ticket on ``/loadtwin/tickets`` (JSON messages). This prints them (one line per ticket, a day
summary), or with ``--json`` one object ``{"tickets": [...], "days": [...]}``; ``--out DIR``
writes them as ticket files and ``tickets.csv`` (atomically), as ``serve --tickets`` does.
Give the segments of a segmented recording in order (``NAME-0000.mcap NAME-0001.mcap ...``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "tickets",
        help="the tickets (closed loads) of a serve recording",
        description="Read the tickets serve recorded (/loadtwin/tickets) and print, summarise "
        "or write them.",
    )
    p.add_argument("records", nargs="+", metavar="RECORD.mcap", help="recording(s) of serve")
    p.add_argument("--out", metavar="DIR", help="write ticket-NNNN.json and tickets.csv here")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(run=run)


def read_tickets(paths: list[str]) -> list[dict[str, Any]]:
    """The ticket messages of MCAP recordings, in order.

    Raises:
        loadtwin.errors.LogFormatError: Not a readable MCAP file (names it).
    """
    from mcap.reader import make_reader

    from loadtwin.errors import LogFormatError
    from loadtwin.realtime.recorder import TICKETS_TOPIC

    out: list[dict[str, Any]] = []
    for p in paths:
        try:
            with open(p, "rb") as f:
                for _schema, _chan, msg in make_reader(f).iter_messages(topics=[TICKETS_TOPIC]):
                    out.append(json.loads(msg.data))
        except (OSError, ValueError) as e:
            raise LogFormatError(f"{p}: cannot read the recording ({e})") from None
        except Exception as e:  # the mcap library's own errors (truncated, not an MCAP)
            raise LogFormatError(
                f"{p}: not a readable MCAP recording ({type(e).__name__}: {e}); "
                "`loadtwin record recover` mends a damaged one"
            ) from None
    return out


def run(args: argparse.Namespace) -> int:
    from loadtwin.errors import LogFormatError
    from loadtwin.estimation.weighing import day_summary, write_ticket

    try:
        tickets = read_tickets(args.records)
    except LogFormatError as e:
        print(f"loadtwin tickets: {e}", file=sys.stderr)
        return 1
    if args.out:
        for t in tickets:
            write_ticket(t, Path(args.out))
    days = day_summary(tickets)
    if args.json:
        print(json.dumps({"tickets": tickets, "days": days}, allow_nan=False))
        return 0
    for t in tickets:
        tgt = f" of {t['target_kg']:.0f} kg" if t.get("target_kg") is not None else ""
        job = ", ".join(f"{k} {v}" for k, v in (t.get("job") or {}).items())
        print(
            f"ticket {t['ticket']}: {t['total_kg']:.0f} kg{tgt}, buckets {t['buckets']}, "
            f"closed {t['closed_at']}" + (f" ({job})" if job else "")
        )
    for d in days:
        print(f"{d['day']}: {d['loads']} loads, {d['buckets']} buckets, {d['total_kg']:.0f} kg")
    if not tickets:
        print("no tickets in the recording")
    return 0
