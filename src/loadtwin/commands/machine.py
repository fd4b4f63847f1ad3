"""``loadtwin machine show|check``: print or validate a machine file."""

from __future__ import annotations

import argparse
import math

from loadtwin.kinematics import cylinder_geometry
from loadtwin.machine import load_machine
from loadtwin.machine.machine import Machine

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
    "suspension_damping": "N·s/m",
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
                if prefix.startswith("tolerances."):
                    unit = "m (1 sigma)" if k in ("cog", "pivot") else "fraction (1 sigma)"
                val = (
                    "[" + ", ".join(f"{x:g}" for x in v) + "]"
                    if isinstance(v, list)
                    else (f"{v:g}" if isinstance(v, float) else str(v))
                )
                out.append(f"  {k:<24} {val:<28} {unit}")
    return out


def describe(m: Machine) -> str:
    """Human-readable listing of a machine with units and derived quantities."""
    lines = [f"machine {m.name!r}  hash {m.hash}  ({m.source})"]
    if m.spec.description:
        lines.append(f"  {m.spec.description}")
    lines.extend(_lines(m.to_dict()))
    arm = cylinder_geometry(m, "arm").angle_range()
    imp = cylinder_geometry(m, "implement").angle_range()
    lines += [
        "[derived]",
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


def run(args: argparse.Namespace) -> int:
    m = load_machine(args.source)
    if args.action == "show":
        print(describe(m))
    else:
        print(f"{args.source}: ok (machine {m.name!r}, hash {m.hash})")
    return 0
