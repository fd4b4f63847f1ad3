"""``loadtwin stability``: payload estimate → margins, allowable weight, status over a log.

    loadtwin stability --calibration CAL.json LOG [--machine M]
        [--rule tipping|rated-capacity|rear-axle-share] [--preset NAME] [--k-sigma K]
        [--no-compliance] [--json] [--plot PNG] [--out STAB.parquet]

The calibrated estimator (:func:`loadtwin.estimation.load_calibration`) gives the payload and
its σ per sample; :func:`loadtwin.stability.report.stability_frame` turns them into every
stability quantity per sample (the same as the Python API); ``--out`` writes that table
(Parquet, or CSV by suffix), ``--plot`` draws it, ``--json`` prints the summary as one strict
JSON object (``null`` for anything not finite), otherwise a short text summary is printed.
The tipping payload accounts for the machine's tyre and suspension compliance unless
``--no-compliance`` (the rigid model at the current attitude; column ``tipping_mass_rigid``
has it either way).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from loadtwin.commands import add_machine_option, add_weighing_option, weighed
from loadtwin.errors import LoadtwinError
from loadtwin.estimation import load_calibration
from loadtwin.io.logs import read_log
from loadtwin.machine import load_machine
from loadtwin.stability.allowable import (
    RATED_CAPACITY_PRESETS,
    REAR_AXLE_SHARE_PRESETS,
    RatedCapacityRule,
    RearAxleShareRule,
    Rule,
    TippingRule,
)
from loadtwin.stability.report import plot_stability, stability_frame, summary
from loadtwin.stability.vehicle import VehicleStability

RULES = ("tipping", "rated-capacity", "rear-axle-share")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "stability",
        help="stability over a log: margins, allowable weight, status (and a plot)",
        description="Estimate the payload with a calibration file, then assess stability per "
        "sample: static margins per edge [m], allowable weight [kg], status, Force-Angle.",
    )
    p.add_argument("log", metavar="LOG", help="sensor log (Parquet or CSV)")
    p.add_argument(
        "--calibration",
        required=True,
        metavar="CAL.json",
        help="calibration file of a payload estimator (loadtwin calibrate)",
    )
    add_machine_option(p)
    add_weighing_option(p)
    p.add_argument(
        "--rule", choices=RULES, default="tipping", help="allowable-weight rule (default: tipping)"
    )
    p.add_argument(
        "--preset",
        default=None,
        metavar="NAME",
        help="rule preset: rated-capacity "
        f"{'|'.join(RATED_CAPACITY_PRESETS)} (default bucket), rear-axle-share "
        f"{'|'.join(REAR_AXLE_SHARE_PRESETS)} (default minimum-20)",
    )
    p.add_argument(
        "--k-sigma",
        type=float,
        default=2.0,
        metavar="K",
        help="coverage factor of the conservative payload m + K·sigma (default 2)",
    )
    p.add_argument(
        "--no-compliance",
        action="store_true",
        help="tipping payload of the rigid machine at the current attitude (default: with the "
        "attitude change that adding load causes on the tyres and suspension)",
    )
    p.add_argument(
        "--static",
        action="store_true",
        help="the static assessment alone (default: also the operator's status, the log "
        "through the service's pipeline with the dynamic measure: slower, the pipeline's "
        "per-sample cost, docs/performance.md)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--plot", metavar="PNG", default=None, help="draw margins, weights, status")
    p.add_argument(
        "--out",
        metavar="STAB.parquet",
        default=None,
        help="write the per-sample table (Parquet; CSV with a .csv suffix)",
    )
    p.set_defaults(run=run)


def make_rule(name: str, preset: str | None = None) -> Rule:
    """The allowable-weight rule from its CLI name and optional preset."""
    if name == "tipping":
        if preset is not None:
            raise LoadtwinError("--preset applies to rated-capacity and rear-axle-share only")
        return TippingRule()
    try:
        if name == "rated-capacity":
            return RatedCapacityRule.preset(preset or "bucket")
        return RearAxleShareRule.preset(preset or "minimum-20")
    except ValueError as exc:
        raise LoadtwinError(str(exc)) from None


def operator_columns(
    frame: Any, machine: Any, est: Any, df: Any, rule: Rule, k_sigma: float, compliance: bool
) -> None:
    """The operator's status over the log, in place: the log's samples through the service's
    :class:`~loadtwin.realtime.pipeline.AssessmentPipeline` (the static assessment and the
    dynamic measure with the IMU's specific force, as ``loadtwin serve`` shows them), so that a
    machine braking or turning is assessed as in the cab. ``status`` becomes the operator's
    (the static one kept as ``status_static``); ``allowable_operator_kg`` [kg] (the smaller of
    the static and the dynamic allowable weight) and ``load_ratio_operator`` [-] (the larger
    of the static and the predicted dynamic ratio) are added."""
    from loadtwin.realtime.pipeline import AssessmentPipeline

    pipe = AssessmentPipeline(machine, est, rule=rule, k_sigma=k_sigma, compliance=compliance)
    n = len(df)
    status = np.empty(n, dtype=object)
    allow, ratio = np.full(n, np.nan), np.full(n, np.nan)
    for i, r in enumerate(pipe.process_log(df)):  # from a fresh state, the estimator's too
        status[i] = r.status
        allow[i] = r.allowable_kg
        ratio[i] = np.fmax(
            float(r.extra.get("load_ratio", np.nan)),
            float(r.extra.get("fa_load_ratio_predicted", np.nan)),
        )
    frame["status_static"] = frame["status"]
    frame["status"] = status
    frame["allowable_operator_kg"] = allow
    frame["load_ratio_operator"] = ratio


def _text(s: dict[str, Any]) -> str:
    def f(v: Any, fmt: str) -> str:
        return "n/a" if v is None else format(v, fmt)

    sf = s["status_fraction"]
    lines = [
        f"{s['log']}: {s['samples']} samples, {s['duration_s']:.1f} s, machine "
        f"{s['machine']!r}, estimator {s['estimator']}, rule {s['rule']} (k = {s['k_sigma']:g}"
        f"{'' if s.get('compliance', True) else ', no compliance'})",
        f"  min margin        {f(s['min_margin_m'], '.3f')} m over {s['critical_edge']} "
        f"at t = {f(s['min_margin_t_s'], '.2f')} s",
        f"  min allowable     {f(s['min_allowable_kg'], '.0f')} kg "
        f"at t = {f(s['min_allowable_t_s'], '.2f')} s",
        f"  max load ratio    {f(s['max_load_ratio'], '.3f')}",
        "  status            " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in sf.items()),
    ]
    if "status_fraction_static" in s:
        lines[-1] = lines[-1] + " (the operator's: static and dynamic, as loadtwin serve shows)"
        lines[2] += " (static)"
        lines[3] += " (static)"
        lines[3:3] = [
            f"  min allowable     {f(s['min_allowable_operator_kg'], '.0f')} kg (the operator's)"
        ]
        lines[5:5] = [
            f"  max load ratio    {f(s['max_load_ratio_operator'], '.3f')} (the operator's)"
        ]
        lines.append(
            "  status, static    "
            + ", ".join(f"{k} {100 * v:.1f} %" for k, v in s["status_fraction_static"].items())
        )
    fa = s.get("force_angle")
    if fa:
        lines.append(f"  Force-Angle min θ {f(fa['min_theta_rad'], '.3f')} rad over {fa['edge']}")
    tr = s.get("truth")
    if tr:
        if tr["cog_error_mm"] is None:
            lines.append(
                f"  COG error         n/a: the machine drove {tr['travel_m']:.1f} m (the twin's "
                "COG is in its world frame)"
            )
        else:
            ce = tr["cog_error_mm"]["known_payload"]
            lines.append(
                f"  COG error (known payload) rms {f(ce['norm']['rms'], '.1f')} mm, horizontal "
                f"{f(ce['horizontal']['rms'], '.1f')} mm, max {f(ce['norm']['max'], '.1f')} mm"
            )
        wl = tr.get("wheel_lift")
        if wl:
            p, a = wl["predicted"], wl["actual"]
            lines.append(
                "  wheel lift        predicted "
                + (
                    "none"
                    if p is None
                    else f"t = {p['t_s']:.2f} s over {p['edge']} ({', '.join(p['wheels'])})"
                )
                + ", actual "
                + ("none" if a is None else f"t = {a['t_s']:.2f} s ({a['wheel']})")
            )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:

    if not (np.isfinite(args.k_sigma) and args.k_sigma >= 0.0):
        raise LoadtwinError(f"--k-sigma must be finite and >= 0, got {args.k_sigma}")
    machine = load_machine(args.machine)
    rule = make_rule(args.rule, args.preset)
    log = read_log(args.log)
    est = load_calibration(args.calibration, machine)
    e = est.estimate(log)
    stab = weighed(machine, args.weighing)
    vs = VehicleStability(stab, rule, k_sigma=args.k_sigma, compliance=not args.no_compliance)
    df = log.df
    # the payload the stability uses: the larger of the per-sample estimate and its moving
    # window (the window lags a fill by up to its length), as the service's pipeline does
    m_use = np.fmax(e["payload_mass"].to_numpy(float), e["payload_mass_mvrms"].to_numpy(float))
    frame = stability_frame(
        vs,
        df,
        m_use,
        e["payload_sigma"].to_numpy(float),
        e["valid"].to_numpy(bool),
    )
    if not args.static:
        operator_columns(frame, stab, est, df, rule, args.k_sigma, vs.compliance)
    s = summary(
        vs,
        frame,
        df if log.has_truth else None,
        extra={
            "log": str(args.log),
            "machine": machine.name,
            "machine_hash": machine.hash,
            "weighing": args.weighing,
            "stability_machine_hash": stab.hash,
            "estimator": type(est).__name__,
            "calibration": str(args.calibration),
            "compliance": vs.compliance,
        },
    )
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.suffix.lower() == ".csv":
            frame.to_csv(out, index=False)
        else:
            frame.to_parquet(out, index=False)
        s["out"] = str(out)
    if args.plot:
        plot_stability(
            frame,
            args.plot,
            true_payload=df["true_payload_mass"] if log.has_truth else None,
            title=f"{Path(args.log).name}: {rule.name} rule, {type(est).__name__}",
        )
        s["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(s, allow_nan=False))
    else:
        print(_text(s))
    return 0
