"""``loadtwin bench [--quick|--smoke] [--json OUT] [--readme README.md]``: measure the whole
system against baselines in the same run, print a table, write the figures as JSON."""

from __future__ import annotations

import argparse
import sys

from loadtwin.studies.bench.config import SIZES
from loadtwin.studies.bench.report import (
    compare_docs,
    comparison_markdown,
    markdown,
    read_json,
    update_section,
    write_json,
)
from loadtwin.studies.bench.runner import run_bench


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "bench",
        help="benchmark twin, estimators, pipeline, service and accuracy against baselines",
        description="Measure the twin's real-time factor, batch estimation throughput and "
        "memory on a 1-hour log, the streaming pipeline against a per-sample NumPy baseline, "
        "the service's latency at 1 kHz and each estimator's accuracy on the twin, each "
        "against its baseline in the same run. Prints a table and the wall time of each "
        "section. Full run: a few minutes, and it loads every core it gets.",
    )
    size = p.add_mutually_exclusive_group()
    size.add_argument(
        "--quick", action="store_true", help="fewer repeats and shorter twin logs (under 2 minutes)"
    )
    size.add_argument(
        "--smoke",
        action="store_true",
        help="tiny inputs through every section (for tests; figures mean little)",
    )
    p.add_argument("--json", metavar="OUT", default=None, help="write the figures as JSON here")
    p.add_argument(
        "--readme",
        metavar="README.md",
        default=None,
        help="rewrite the section between <!-- bench:start --> and "
        "<!-- bench:end --> of this file with the table (markers appended if absent)",
    )
    p.add_argument(
        "--from-json",
        metavar="IN",
        default=None,
        help="do not measure: render (and --readme) the tables of an earlier --json",
    )
    p.add_argument(
        "--compare",
        metavar="PREV.json",
        default=None,
        help="print the change of every headline figure and of each method's accuracy against "
        "an earlier --json (exit 3 if an accuracy got worse)",
    )
    p.add_argument(
        "--sections",
        default=None,
        metavar="LIST",
        help="comma-separated subset of startup,setup,twin,batch,stream,latency,accuracy",
    )
    p.add_argument(
        "--cache",
        default=None,
        metavar="DIR",
        help="twin log cache (default: the reproductions' cache, $LOADTWIN_CACHE)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the twin runs (default 0)")
    p.add_argument("--marker", default="bench", help=argparse.SUPPRESS)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:

    if args.from_json:
        doc = read_json(args.from_json)
    else:
        size = "smoke" if args.smoke else ("quick" if args.quick else "full")
        assert size in SIZES
        secs = [s.strip() for s in args.sections.split(",") if s.strip()] if args.sections else None
        try:
            doc = run_bench(size, sections=secs, cache=args.cache, seed=args.seed)
        except ValueError as exc:
            print(f"loadtwin bench: {exc}", file=sys.stderr)
            return 2
    text = markdown(doc)
    print(text)
    worse = False
    if args.compare:
        cmp = compare_docs(read_json(args.compare), doc)
        doc["compared_with"] = cmp
        print(comparison_markdown(cmp))
        worse = bool(cmp["accuracy_worse"])
    if args.json and not args.from_json:
        print(f"loadtwin bench: figures written to {write_json(doc, args.json)}")
    if args.readme:
        print(f"loadtwin bench: table written to {update_section(args.readme, text, args.marker)}")
    if doc.get("errors"):
        return 1
    return 3 if worse else 0
