"""``loadtwin simulate SCENARIO --out LOG``: run the twin, write a sensor log with ground truth."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from loadtwin.commands import add_machine_option
from loadtwin.machine import load_machine
from loadtwin.twin.scenario import BUILTIN, parse_override
from loadtwin.twin.simulate import simulate
from loadtwin.twin.variants import TWINS, twin_machine


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]

    p = sub.add_parser(
        "simulate",
        help="run the digital twin on a scenario and write a log (Parquet, or CSV)",
        description="Run the MuJoCo twin on a scenario (a built-in name or a TOML file) and write "
        "a 1 kHz log with every sensor channel and the ground truth (true_*). Built-ins: "
        + ", ".join(BUILTIN)
        + ".",
    )
    p.add_argument(
        "scenario", metavar="SCENARIO", help="built-in scenario name or scenario TOML file"
    )
    add_machine_option(p)
    p.add_argument(
        "--payload",
        type=float,
        default=None,
        metavar="KG",
        help="payload mass [kg] (overrides the scenario's)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="seed of the sensor noise and (unless --build-seed) of the machine as built",
    )
    p.add_argument(
        "--build-seed",
        type=int,
        default=None,
        metavar="N",
        help="seed of the machine as built (perturbation from the drawing); default --seed: "
        "simulate every log of one tractor with the same build seed",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="simulated time [s] (default: the scenario's)",
    )
    p.add_argument("--csv", action="store_true", help="write CSV instead of Parquet")
    p.add_argument("--realtime", action="store_true", help="pace the run at wall-clock speed")
    p.add_argument(
        "--ideal",
        action="store_true",
        help="the 3R model's assumptions: no damping, friction, line loss, perturbation, "
        "sensor errors; massless cylinders; payload at the implement COG; pitch joint",
    )
    p.add_argument(
        "--no-perturb",
        action="store_true",
        help="simulate the drawing (the nominal machine file) instead of a machine as built",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario field, a [params] value or a table's field (rut.depth=0.3); "
        "TOML value, repeatable",
    )
    p.add_argument(
        "--twin",
        choices=TWINS,
        default="fitted",
        help="fitted (the machine file as written, the default), stress (its [twin.stress] "
        "losses: the first twin's, far harsher than the papers' machines) or tyres (its "
        "progressive [twin.tyres], opt-in: docs/twin.md)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="LOG", help="output log path")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:

    overrides: dict[str, Any] = dict(parse_override(s) for s in args.set)
    res = simulate(
        args.scenario,
        twin_machine(load_machine(args.machine), args.twin),
        payload=args.payload,
        seed=args.seed,
        build_seed=args.build_seed,
        duration=args.duration,
        ideal=args.ideal,
        perturb=not args.no_perturb,
        out=args.out,
        csv=True if args.csv else None,
        realtime=args.realtime,
        progress=not args.quiet,
        overrides=overrides or None,
    )
    md = res.metadata
    print(
        f"wrote {res.path} ({len(res.df)} samples, {len(res.df) * md['dt']:.1f} s simulated, "
        f"real-time factor {md['rtf']:.1f}x wall, {md['rtf_cpu']:.1f}x CPU; "
        f"max loop error {md['max_loop_error_m'] * 1e3:.4f} mm)",
        file=sys.stderr,
    )
    if md.get("rear_liftoff_time") is not None:  # the run stopped there (``until``)
        print(
            f"stopped at a wheel lift-off: {md.get('liftoff_wheel') or 'rear'} at "
            f"t = {md['rear_liftoff_time']:.3f} s",
            file=sys.stderr,
        )
    return 0
