"""``loadtwin calibrate METHOD LOG... --out CAL.json``: calibrate a payload estimator.

Each log is paired with its known payload (``--known-payload KG``, one per log, in order; a
``dynamic`` calibration from a single no-payload log may omit it). Settings go through the
named options below or ``--set KEY=VALUE`` (a JSON value, else text), for any setting of the
method (``loadtwin calibrate dynamic --help`` lists the common ones; ``docs/estimators.md`` all).
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
from typing import Any

from loadtwin.commands import add_machine_option
from loadtwin.errors import CalibrationError
from loadtwin.estimation import ESTIMATORS, PRESETS, make_estimator
from loadtwin.estimation.calfile import to_json
from loadtwin.estimation.check import check_logs
from loadtwin.machine import load_machine

# option dest → (setting name, help)
_OPTIONS: dict[str, tuple[str, str, Any]] = {
    "damping": ("damping", "dynamic: none | ideal (paper) | ls", str),
    "friction": (
        "friction",
        "dynamic: viscous | coulomb | coulomb_tanh | line_loss | full | "
        "full_tanh | full_seal (Coulomb growing with pressure; identify it with a "
        "loaded log)",
        str,
    ),
    "latency": ("latency", "none | machine | identify (dynamic)", str),
    "payload_point": ("payload_point", "implement | nominal | estimate (dynamic)", str),
    "accel_gate": ("accel_gate", "dynamic: invalid above this |θ̈| [rad/s²]", float),
    "cutoff_hz": ("cutoff_hz", "state-filter natural frequency [Hz]", float),
    "window_s": ("window_s", "moving-window length [s]", float),
}


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]

    p = sub.add_parser(
        "calibrate",
        help="calibrate a payload estimator from logs with known payloads",
        description="Calibrate a payload estimator (interpolation, static, dynamic) and write "
        "its calibration file (JSON). Estimators read only the sensor channels of the logs.",
    )
    p.add_argument(
        "method",
        choices=sorted(ESTIMATORS),
        metavar="METHOD",
        help=f"one of: {', '.join(sorted(ESTIMATORS))}",
    )
    p.add_argument("logs", nargs="+", metavar="LOG", help="calibration log(s) (Parquet or CSV)")
    p.add_argument(
        "--out", metavar="CAL.json", help="calibration file to write (needed unless --check)"
    )
    p.add_argument(
        "--preset",
        default=None,
        metavar="NAME",
        help="a paper's configuration instead of the defaults (the best measured): "
        + "; ".join(f"{m}: {', '.join(sorted(v))}" for m, v in sorted(PRESETS.items())),
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="only check the logs (before any fitting): does each have what the method needs, "
        "and what to record in addition",
    )
    p.add_argument(
        "--accept-warnings",
        action="store_true",
        help="write the calibration even if its check refuses it",
    )
    p.add_argument(
        "--known-payload",
        type=float,
        action="append",
        default=None,
        metavar="KG",
        help="known payload of each log [kg], in the order of the logs (repeat)",
    )
    add_machine_option(p)
    for dest, (_, hlp, typ) in _OPTIONS.items():
        p.add_argument("--" + dest.replace("_", "-"), dest=dest, type=typ, default=None, help=hlp)
    p.add_argument(
        "--eta",
        default=None,
        metavar="machine|identify|A,I",
        help="pressure factors η_P: the machine file's, identified (dynamic, ls), or "
        "two numbers arm,implement",
    )
    p.add_argument("--median", action="store_true", help="also output the moving median")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any estimator setting (JSON value), repeatable",
    )
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(run=run)


def _parse_set(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for it in items:
        if "=" not in it:
            raise SystemExit(f"loadtwin calibrate: --set needs KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def settings_from_args(method: str, args: argparse.Namespace) -> dict[str, Any]:
    """The estimator settings the options ask for (checked against the method's)."""

    cls = ESTIMATORS[method]
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self", "machine"}
    s: dict[str, Any] = {}
    for dest, (name, _, _) in _OPTIONS.items():
        v = getattr(args, dest, None)
        if v is not None:
            s[name] = v
    if getattr(args, "eta", None) is not None:
        e = args.eta
        s["eta"] = e if e in ("machine", "identify") else [float(x) for x in e.split(",")]
    if getattr(args, "median", False):
        s["median"] = True
    s.update(_parse_set(getattr(args, "set", [])))
    bad = sorted(set(s) - allowed)
    if bad:
        raise SystemExit(
            f"loadtwin calibrate: {', '.join(bad)} is not a setting of {method} "
            f"(settings: {', '.join(sorted(allowed))})"
        )
    return s


def summary(est: Any) -> dict[str, Any]:
    """A JSON-friendly summary of a calibrated estimator."""

    learned = {n: getattr(est, n) for n in type(est).learned_names if n != "report_"}
    return to_json(
        {
            "method": est.method,
            "machine": est.machine.identity,
            "settings": est.get_params(),
            "learned": learned,
            "filter_delay_s": est.filter_delay,
        }
    )


def run(args: argparse.Namespace) -> int:

    machine = load_machine(args.machine)
    try:
        est = make_estimator(
            args.method, machine, preset=args.preset, **settings_from_args(args.method, args)
        )
    except ValueError as exc:
        raise SystemExit(f"loadtwin calibrate: {exc}") from None
    known = args.known_payload
    if known is not None and len(known) != len(args.logs):
        print(
            f"loadtwin calibrate: {len(args.logs)} logs but {len(known)} --known-payload",
            file=sys.stderr,
        )
        return 2
    if not args.check and not args.out:
        print("loadtwin calibrate: --out CAL.json is needed (or --check)", file=sys.stderr)
        return 2
    pre = check_logs(est, args.logs, known)
    out = sys.stderr if args.json else sys.stdout
    if args.check:
        print(pre.text(), file=out)
        if args.json:
            print(json.dumps(pre.as_dict(), allow_nan=False))
        return 1 if pre.refused else 0
    if pre.refused and not args.accept_warnings:
        print(pre.text(), file=sys.stderr)
        print(
            "loadtwin calibrate: the logs cannot give a trustworthy calibration: "
            + "; ".join(pre.reasons())
            + " (nothing written; --accept-warnings writes it anyway)",
            file=sys.stderr,
        )
        return 1
    try:
        est.calibrate(args.logs, known)
    except CalibrationError as exc:
        print(f"loadtwin calibrate: refused: {exc}", file=sys.stderr)
        return 1
    est._prefit_findings = pre.findings
    rep = est.check()
    print(rep.text(), file=out)
    if rep.refused and not args.accept_warnings:
        print(
            "loadtwin calibrate: calibration refused: "
            + "; ".join(rep.reasons())
            + " (nothing written; --accept-warnings writes it anyway)",
            file=sys.stderr,
        )
        return 1
    path = est.save(args.out)
    info = summary(est)
    info["check"] = rep.as_dict()
    if args.json:
        print(json.dumps(info, allow_nan=False))
    else:
        print(
            f"wrote {path} ({args.method} calibration for machine {machine.name!r}, "
            f"hash {machine.hash}; verdict: {rep.verdict})"
        )
        for k, v in info["learned"].items():
            if k != "report_":
                print(f"  {k:<20} {v}")
    return 0
