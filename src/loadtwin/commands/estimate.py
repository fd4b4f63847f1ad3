"""``loadtwin estimate --calibration CAL.json LOG``: estimate the payload over a log.

Prints a summary (or, with ``--json``, ONE strict-JSON object on stdout: ``payload_mean``,
``payload_mvrms_mean``, ``E_percent``, ``E_mvrms_percent``, ``abs_error_kg``,
``valid_fraction`` and more; percent errors are null when the true payload is 0 or unknown).
``--out`` writes the per-sample estimate (Parquet, or CSV by suffix); ``--plot`` draws it
against the truth like the 2025 paper's Fig. 11-12. The estimator never sees ``true_*``
columns; only the metrics read them.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from loadtwin.commands import add_machine_option
from loadtwin.estimation import evaluate, load_calibration
from loadtwin.estimation.plotting import plot_estimate
from loadtwin.io import read_log


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "estimate",
        help="estimate the payload over a log with a calibration",
        description="Estimate the payload at every sample of a log.",
    )
    p.add_argument("log", metavar="LOG", help="sensor log (Parquet or CSV)")
    p.add_argument(
        "--calibration",
        required=True,
        metavar="CAL.json",
        help="calibration file (loadtwin calibrate)",
    )
    add_machine_option(p)
    p.add_argument("--out", metavar="EST.parquet", help="write the per-sample estimate")
    p.add_argument("--plot", metavar="EST.png", help="draw the estimate against the truth")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument(
        "--full-scale",
        type=float,
        default=None,
        metavar="KG",
        help="full scale of the full-scale error [kg] (default: the log's payload)",
    )
    p.add_argument(
        "--t0",
        type=float,
        default=None,
        metavar="S",
        help="ignore samples before this time in the metrics [s]",
    )
    p.set_defaults(run=run)


def _write_table(df: Any, path: str | Path) -> Path:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        if path.suffix.lower() == ".csv":
            df.to_csv(tmp, index=False, float_format="%.17g")
        else:
            df.to_parquet(tmp, index=False)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def run(args: argparse.Namespace) -> int:

    est = load_calibration(args.calibration, args.machine)
    log = read_log(args.log)
    out = est.estimate(log)
    truth = log.df["true_payload_mass"].to_numpy(float) if log.has_truth else None
    metrics = evaluate(out, truth, full_scale=args.full_scale, t0=args.t0)
    metrics = {"method": est.method, "log": str(args.log), **metrics}
    if args.out:
        _write_table(out, args.out)
    if args.plot:
        title = f"{est.method} on {Path(args.log).name}"
        plot_estimate(out, log.df, est.machine, args.plot, title=title)
    if args.json:
        print(json.dumps(metrics, allow_nan=False))
    else:

        def fmt(v: Any) -> str:
            return "—" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))

        for k, v in metrics.items():
            print(f"{k:<28} {fmt(v)}")
    return 0
