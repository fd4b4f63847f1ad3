"""``loadtwin machine show|check|weigh|weighbridge``: print, validate or weigh a machine file.

``weigh RECORD`` fits a weighing record (wheel-scale readings, level and tilted) into the
machine file's chassis mass and COG (:mod:`loadtwin.stability.weighing`) and writes the
machine as weighed; ``weighbridge`` weighs the twin's machine as built and writes a record."""

from __future__ import annotations

import argparse
import json
import math
import sys

from loadtwin.kinematics import cylinder_geometry
from loadtwin.machine import load_machine
from loadtwin.machine.machine import Machine
from loadtwin.machine.weighing import read_weighing, write_weighing
from loadtwin.stability.weighing import fit_weighing, write_machine

UNITS = {
    "mass": "kg",
    "cog": "m",
    "inertia": "kg·m²",
    "center": "m",
    "radius": "m",
    "width": "m",
    "stiffness": "N/m",
    "damping": "N·s/m",
    "pivot": "m",
    "roll_stop": "rad",
    "suspension_stiffness": "N/m",
    "suspension_travel": "m",
    "arm_pivot": "m",
    "r": "m",
    "alpha": "rad",
    "length": "m",
    "payload_point": "m",
    "barrel": "m",
    "rod": "m",
    "bore": "m",
    "rod_diameter": "m",
    "l_min": "m",
    "l_max": "m",
    "mass_barrel": "kg",
    "mass_rod": "kg",
    "zero_offset": "rad",
    "rate": "Hz",
    "latency": "s",
    "noise": "(SI of the channel)",
    "span": "Pa",
    "offset_max": "Pa",
    "resolution": "Pa",
    "position": "m",
    "angle_noise": "rad",
    "acc_noise": "m/s²",
    "gyro_noise": "rad/s",
    "supply_pressure": "Pa",
    "relief_pressure": "Pa",
    "tank_pressure": "Pa",
    "max_flow": "m³/s",
    "bulk_modulus": "Pa",
    "dead_volume": "m³",
    "line_loss": "Pa/(m³/s)²",
    "seal_friction": "N",
    "seal_friction_per_pa": "N/Pa",
    "rated_payload": "kg",
    "pitch_joint": "m",
    "gravity": "m/s²",
}


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser("machine", help="show or check a machine file")
    msub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = msub.add_parser("show", help="print a machine with units and derived values")
    show.add_argument("source", nargs="?", default="reference", metavar="reference|FILE")
    check = msub.add_parser("check", help="validate a machine file; non-zero exit if invalid")
    check.add_argument("source", metavar="FILE")
    weigh = msub.add_parser(
        "weigh",
        help="fit a weighing record (wheel-scale readings) into the chassis mass and COG",
        description="Fit the chassis mass and COG of a machine file to wheel- or axle-scale "
        "readings taken level and tilted (ISO 789-6's method; docs/stability.md) and write "
        "the machine as weighed, for --machine of stability, serve and estimate.",
    )
    weigh.add_argument("record", metavar="RECORD", help="weighing record (TOML)")
    weigh.add_argument(
        "--machine",
        default="reference",
        metavar="reference|FILE",
        help="the machine file weighed (with its ballast as on the scales)",
    )
    weigh.add_argument("--out", metavar="FILE", help="write the machine as weighed (TOML)")
    weigh.add_argument("--json", action="store_true", help="print the fit as JSON")
    weigh.add_argument(
        "--fit-pivot",
        action="store_true",
        help="fit the front-axle pivot's lateral position too (off: it cannot be told from "
        "the front axle's own lateral COG; docs/stability.md)",
    )
    wb = msub.add_parser(
        "weighbridge",
        help="weigh the twin's machine as built on wheel scales; write a weighing record",
    )
    wb.add_argument("--machine", default="reference", metavar="reference|FILE")
    wb.add_argument("--seed", type=int, default=0, metavar="N", help="sensor and scale seed")
    wb.add_argument(
        "--build-seed",
        type=int,
        default=None,
        metavar="N",
        help="machine as built (default --seed)",
    )
    wb.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario field for every weighing, e.g. rear_ballast=1000 (TOML value)",
    )
    wb.add_argument("--out", required=True, metavar="RECORD", help="weighing record (TOML)")
    p.set_defaults(run=run)


def _lines(data: object, prefix: str = "") -> list[str]:
    out: list[str] = []
    if isinstance(data, dict):
        for k, v in data.items():
            if isinstance(v, dict):
                out.append(f"[{prefix}{k}]")
                out.extend(_lines(v, f"{prefix}{k}."))
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for i, item in enumerate(v):
                    out.append(f"[{prefix}{k}[{i}]]")
                    out.extend(_lines(item, f"{prefix}{k}[{i}]."))
            else:
                unit = UNITS.get(k, "")
                if prefix == "twin.tolerances.":
                    unit = "m (1 sigma)" if k in ("cog", "pivot") else "fraction (1 sigma)"
                elif prefix == "twin.damping.":
                    unit = "N·s/m"
                val = (
                    "[" + ", ".join(f"{x:g}" for x in v) + "]"
                    if isinstance(v, list)
                    else (f"{v:g}" if isinstance(v, float) else str(v))
                )
                out.append(f"  {k:<24} {val:<28} {unit}")
    return out


def describe(m: Machine) -> str:
    """Human-readable listing of a machine with units and derived quantities."""
    lines = [f"machine {m.name!r}  hash {m.hash}  ({m.source}; [twin] is outside the hash)"]
    if m.spec.description:
        lines.append(f"  {m.spec.description}")
    lines.extend(_lines(m.to_dict()))
    arm = cylinder_geometry(m, "arm").angle_range()
    imp = cylinder_geometry(m, "implement").angle_range()
    lines += [
        "[derived]",
        f"  {'rated_payload':<24} {m.rated_payload:<28.1f} kg",
        f"  {'total_mass':<24} {m.total_mass:<28.1f} kg",
        f"  {'tractor_mass':<24} {m.tractor_mass:<28.1f} kg",
        f"  {'loader_mass':<24} {m.loader_mass:<28.1f} kg",
        f"  {'a2':<24} {m.a2:<28.4f} m",
        f"  {'a3':<24} {m.a3:<28.4f} m",
        f"  {'beta':<24} {m.beta:<28.4f} rad",
        f"  {'arm chord range':<24} {f'{arm[0] + m.beta:.3f} .. {arm[1] + m.beta:.3f}':<28} rad "
        f"({math.degrees(arm[0] + m.beta):.1f}° .. {math.degrees(arm[1] + m.beta):.1f}°)",
        f"  {'theta4 range':<24} {f'{imp[0]:.3f} .. {imp[1]:.3f}':<28} rad "
        f"({math.degrees(imp[0]):.1f}° .. {math.degrees(imp[1]):.1f}°)",
    ]
    return "\n".join(lines)


def _weigh(args: argparse.Namespace) -> int:

    m = load_machine(args.machine)
    rec = read_weighing(args.record)
    fit = fit_weighing(m, rec, source=args.record, pivot=args.fit_pivot)
    summ = fit.summary()
    if args.json:
        print(json.dumps(summ, indent=2))
    else:
        c0 = m.spec.chassis
        print(f"weighing {args.record}: {len(rec.weighings)} weighings of {m.name!r}")
        print(
            f"  chassis mass  {c0.mass:9.1f} -> {fit.mass:9.1f} kg  (± {fit.sigma_mass:.1f}; "
            f"machine {m.total_mass:.1f} -> {fit.machine.total_mass:.1f} kg)"
        )
        for k, ax in enumerate("xyz"):
            if fit.fitted[k]:
                print(
                    f"  chassis COG {ax} {c0.cog[k]:9.4f} -> {fit.cog[k]:9.4f} m  "
                    f"(± {1e3 * fit.sigma_cog[k]:.1f} mm)"
                )
            else:
                why = "per-wheel readings" if k == 1 else "a weighing tilted by ≥ 3°"
                print(f"  chassis COG {ax} {c0.cog[k]:9.4f} m  not fitted (needs {why})")
        if fit.fitted_pivot:
            print(
                f"  axle pivot y  {m.spec.front_axle.pivot[1]:9.4f} -> {fit.pivot_y:9.4f} m  "
                f"(± {1e3 * fit.sigma_pivot_y:.1f} mm)"
            )
        rms = math.sqrt(sum(v * v for r in fit.residuals for v in r) / sum(map(len, fit.residuals)))
        print(f"  residuals rms {rms:.1f} kg; chi2 {fit.chi2:.1f} for {fit.dof} dof")
    if args.out:
        header = (
            f"{m.name} as weighed: {args.record} fitted by `loadtwin machine weigh`\n"
            f"chassis mass {m.spec.chassis.mass:g} -> {fit.mass:.1f} kg, "
            f"COG {list(m.spec.chassis.cog)} -> {[round(c, 4) for c in fit.cog]} m"
        )
        write_machine(fit.machine, args.out, header)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _weighbridge(args: argparse.Namespace) -> int:
    # Imported here for start-up: the twin loads mujoco and pandas, which ``machine show``,
    # ``check`` and ``weigh`` do not need.
    from loadtwin.twin.scenario import parse_override
    from loadtwin.twin.weighbridge import weighbridge

    ov = dict(parse_override(s) for s in args.set)
    rec = weighbridge(args.machine, seed=args.seed, build_seed=args.build_seed, overrides=ov)
    write_weighing(rec, args.out)
    for w in rec.weighings:
        loads = ", ".join(f"{v:.0f}" for v in w.wheel_loads or ())
        print(f"  {w.name:<16} pitch {w.pitch:+.4f} rad  [fl, fr, rl, rr] = [{loads}] kg")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.action == "weigh":
        return _weigh(args)
    if args.action == "weighbridge":
        return _weighbridge(args)
    m = load_machine(args.source)
    if args.action == "show":
        print(describe(m))
    else:
        print(f"{args.source}: ok (machine {m.name!r}, hash {m.hash})")
    return 0
