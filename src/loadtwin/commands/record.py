"""``loadtwin record recover FILE [-o OUT]``: make a recording readable after a crash.

``serve --record`` writes MCAP segments; after ``kill -9``, a power cut of the process or a
full disk the live segment has no footer and the standard readers refuse it. ``recover``
copies every complete record of it into a finished file (default ``NAME.recovered.mcap``),
written atomically (:func:`loadtwin.realtime.recorder.recover`).
"""

from __future__ import annotations

import argparse
import sys

from loadtwin.realtime.recorder import recover


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser("record", help="recordings of serve: recover a live or damaged file")
    verbs = p.add_subparsers(dest="record_command", metavar="ACTION", required=True)
    r = verbs.add_parser(
        "recover",
        help="copy the complete records of an MCAP file without footer into a finished one",
    )
    r.add_argument("file", metavar="FILE", help="the MCAP file (e.g. the live segment)")
    r.add_argument(
        "-o",
        "--output",
        default=None,
        metavar="OUT",
        help="output file (default NAME.recovered.mcap beside FILE)",
    )
    r.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    prog = "loadtwin record recover"
    try:
        out, st = recover(args.file, args.output)
    except FileNotFoundError:
        print(f"{prog}: {args.file}: no such file", file=sys.stderr)
        return 2
    except (OSError, ValueError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    state = "complete (had its footer)" if st.complete else "recovered up to the damaged tail"
    print(f"{prog}: {out}: {st.messages} messages, {state}")
    return 0
