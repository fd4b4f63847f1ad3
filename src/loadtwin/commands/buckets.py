"""``loadtwin buckets LOG --calibration CAL.json [--target KG] [--json]``: the buckets and
loads of a log.

The calibration's estimator runs over the log's sensor channels (never ``true_*``), then the
bucket detector and the load book of ``loadtwin.estimation.weighing`` take its per-sample estimate,
sample by sample: the same code ``serve`` runs per packet, so the buckets are the ones the
display shows for the same log. ``--json`` prints one object ``{"buckets": [{"t_start",
"t_end", "weight_kg", "sigma_kg", "method", "flags", ...}], "loads": [{"total_kg",
"target_kg", "buckets", ...}]}``; ``--tickets DIR`` writes each closed load's ticket there
(JSON, and a line in ``tickets.csv``), atomically.
"""

from __future__ import annotations

import argparse
import json
import math

from loadtwin.commands import add_machine_option


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "buckets",
        help="the buckets and loads of a log (fill/dump events, weights, totals)",
        description="Detect every bucket of a log (fill, weighing, dump), weigh it and add it "
        "into loads toward a target: the same code serve runs live.",
    )
    p.add_argument("log", metavar="LOG", help="sensor log (Parquet or CSV)")
    p.add_argument("--calibration", required=True, metavar="CAL.json", help="calibration file")
    add_machine_option(p)
    p.add_argument(
        "--target", type=float, default=None, metavar="KG", help="target weight of a load [kg]"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--tickets", metavar="DIR", help="write the closed loads' tickets here")
    p.set_defaults(run=run)


def _kg(x: object) -> str:
    return f"{x:.0f} kg" if isinstance(x, float) and math.isfinite(x) else "n/a"


def run(args: argparse.Namespace) -> int:
    from loadtwin.estimation import load_calibration
    from loadtwin.estimation.weighing import WeighingConfig, weigh_estimate, write_ticket
    from loadtwin.io import read_log
    from loadtwin.machine import load_machine

    if args.target is not None and not (math.isfinite(args.target) and args.target > 0):
        raise SystemExit(
            f"loadtwin buckets: --target must be a positive mass [kg], got {args.target}"
        )
    est = load_calibration(args.calibration, args.machine)
    log = read_log(args.log)
    out = est.estimate(log)
    machine = load_machine(args.machine)
    cfg = WeighingConfig(full_scale=machine.spec.loader.rated_payload)
    run_ = weigh_estimate(log.df, out, cfg, target_kg=args.target)
    if args.tickets:
        for ticket in run_.loads.closed:
            write_ticket(ticket, args.tickets)
    doc = run_.as_json()
    if args.json:
        print(json.dumps(doc, allow_nan=False))
        return 0
    print(f"{args.log}: {len(run_.buckets)} buckets (full scale {cfg.full_scale:.0f} kg)")
    for b in run_.buckets:
        flags = f"  CHECK: {', '.join(b.flags)}" if b.flags else ""
        print(
            f"  #{b.index:<3d} {b.t_start:8.2f}-{b.t_end:8.2f} s  {_kg(b.weight_kg):>8s} "
            f"± {_kg(b.sigma_kg)}  ({b.method}){flags}"
        )
    for ld in doc["loads"]:
        tgt = f" of {_kg(ld['target_kg'])}" if ld["target_kg"] is not None else ""
        state = "open" if ld.get("open") else "closed"
        pend = f", pending {_kg(ld['pending_kg'])}" if ld["pending"] else ""
        print(
            f"  load {ld['number']} ({state}): {_kg(ld['total_kg'])}{tgt} from buckets "
            f"{ld['buckets']}{pend}"
        )
    return 0
