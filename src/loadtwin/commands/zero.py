"""``loadtwin zero EMPTY_LOG --calibration CAL.json --out CAL.json``: tare a calibration.

From a short empty-bucket recording (a hold at the carry pose, or one empty lift), re-estimates
one force offset per cylinder so that the calibration reads 0 kg on it, and records the zero
(time, size) in the calibration file. A zero that moves the reading by more than ``--limit``
is refused as "not empty?" and nothing is written.
"""

from __future__ import annotations

import argparse
import json
import sys

from loadtwin.commands import add_machine_option


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "zero",
        help="tare a calibration from an empty-bucket recording (start of a shift)",
        description="Re-estimate one force offset per cylinder from an empty-bucket hold and "
        "write the calibration with the zero recorded (dynamic calibrations).",
    )
    p.add_argument("log", metavar="EMPTY_LOG", help="empty-bucket recording (Parquet or CSV)")
    p.add_argument("--calibration", required=True, metavar="CAL.json", help="calibration file")
    p.add_argument("--out", required=True, metavar="CAL.json", help="calibration file to write")
    add_machine_option(p)
    p.add_argument(
        "--limit",
        type=float,
        default=None,
        metavar="KG",
        help="refuse a zero that shifts the reading by more than this [kg] (default 5 %% of "
        "the rated payload)",
    )
    p.add_argument("--json", action="store_true", help="print the zero's record as JSON")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from loadtwin.errors import CalibrationError
    from loadtwin.estimation import load_calibration

    est = load_calibration(args.calibration, args.machine)
    zero = getattr(est, "zero", None)
    if zero is None:
        print(
            f"loadtwin zero: a {est.method} calibration has no zero (dynamic only)", file=sys.stderr
        )
        return 2
    try:
        rec = zero(args.log, limit_kg=args.limit)
    except CalibrationError as exc:
        print(f"loadtwin zero: {exc}", file=sys.stderr)
        return 1
    path = est.save(args.out)
    if args.json:
        print(json.dumps(rec, allow_nan=False))
    else:
        f = rec["force_offset_change_n"]
        print(
            f"wrote {path}: zero at {rec['time']} from {rec['log']}: the empty recording read "
            f"{rec['payload_before_kg']:.1f} kg; force offsets changed by {f['arm']:.0f} N (arm), "
            f"{f['implement']:.0f} N (implement)"
        )
    return 0
