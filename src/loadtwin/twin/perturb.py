"""The machine as built is never the drawing: a seeded, bounded perturbation of a machine file.

:func:`perturb` moves masses, centres of gravity, inertias and pivot positions of a `Machine`
within its ``[twin.tolerances]`` (Gaussian, 1 sigma as given, clipped at 3 sigma) and returns a new,
validated `Machine` (through :meth:`Machine.from_dict`). The twin simulates the perturbed machine;
the estimators only ever get the nominal file. The deltas go into the log metadata.

What moves (independent Gaussian draws; **each field has its own random stream**, a NumPy
generator from ``SeedSequence([seed, 0x7E57])`` spawned by a stable hash of the field's dotted
path, e.g. ``"chassis.mass"``: the same seed gives the same perturbation of a field whatever
other fields exist, so adding a ballast to a scenario does not change the as-built loader):

* masses (fraction): chassis, front axle, ballast, arm, implement, cylinder barrels and rods;
* COGs (m): chassis, front axle and ballast COGs in 3D; the arm and implement COGs in their body
  plane (x, z), converted back to the polar ``r, alpha``;
* inertias (fraction): chassis and front axle (each principal moment), arm and implement;
* pivots (m): the arm pivot, the implement pivot (the chord length ``a3``), the four cylinder
  pins, the front-axle oscillation pivot.

Not moved: wheels, sensors (their errors are the sensor model's), the estimators' model settings
(``[model]``), hydraulics and the payload point (the load's, not the machine's).
"""

from __future__ import annotations

import copy
import hashlib
import math
from typing import Any

import numpy as np

from loadtwin.machine import Machine
from loadtwin.machine.model import Tolerances

CLIP_SIGMA = 3.0
"""Draws are clipped at this many standard deviations."""


def field_rng(seed: int, path: str) -> np.random.Generator:
    """The random stream of one field (dotted ``path``) for ``seed``: a child of
    ``SeedSequence([seed, 0x7E57])`` whose spawn key is a stable hash (SHA-256) of the path."""
    h = hashlib.sha256(path.encode("utf-8")).digest()
    key = tuple(int.from_bytes(h[i : i + 4], "little") for i in range(0, 16, 4))
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x7E57], spawn_key=key)
    return np.random.default_rng(ss)


class _Drawer:
    """Standard-normal draws clipped at CLIP_SIGMA, one stream per field path."""

    def __init__(self, seed: int) -> None:
        self.seed = int(seed)

    def n(self, path: str, size: int | None = None) -> Any:
        v = np.clip(field_rng(self.seed, path).standard_normal(size), -CLIP_SIGMA, CLIP_SIGMA)
        return v.tolist() if size is not None else float(v)


def _physical(inertia: list[float]) -> list[float]:
    """Principal moments that satisfy the triangle inequality (each ≤ sum of the others)."""
    out = list(inertia)
    for _ in range(3):
        for i in range(3):
            others = sum(out) - out[i]
            if out[i] > others:
                out[i] = others
    return out


def perturb_with_deltas(
    machine: Machine, seed: int, tolerances: Tolerances | None = None
) -> tuple[Machine, dict[str, Any]]:
    """The perturbed machine and what changed.

    Args:
        machine: The nominal machine.
        seed: Any integer; the same seed gives the same machine.
        tolerances: 1-sigma tolerances; default the machine's ``[twin.tolerances]``.

    Returns:
        ``(perturbed, deltas)``: ``deltas`` maps dotted field paths to the change (perturbed −
        nominal) in SI (a list for vectors), JSON-serializable.
    """
    tol = machine.twin.tolerances if tolerances is None else tolerances
    d = copy.deepcopy(machine.to_dict())
    dr = _Drawer(seed)
    deltas: dict[str, Any] = {}

    def scale(path: str, obj: dict[str, Any], key: str, frac: float) -> None:
        old = obj[key]
        if isinstance(old, list):
            z = dr.n(path, len(old))
            new = [v * (1.0 + frac * e) for v, e in zip(old, z, strict=True)]
            deltas[path] = [n - o for n, o in zip(new, old, strict=True)]
        else:
            if old == 0.0:
                return
            new = old * (1.0 + frac * dr.n(path))
            deltas[path] = new - old
        obj[key] = new

    def shift(path: str, obj: dict[str, Any], key: str, sigma: float) -> None:
        old = list(obj[key])
        step = [sigma * v for v in dr.n(path, len(old))]
        obj[key] = [o + s for o, s in zip(old, step, strict=True)]
        deltas[path] = step

    def polar_shift(path: str, body: dict[str, Any], sigma: float) -> None:
        x, z = body["r"] * math.cos(body["alpha"]), body["r"] * math.sin(body["alpha"])
        dx, dz = (sigma * v for v in dr.n(path + ".cog_xz", 2))
        r, a = math.hypot(x + dx, z + dz), math.atan2(z + dz, x + dx)
        deltas[path + ".r"] = r - body["r"]
        deltas[path + ".alpha"] = a - body["alpha"]
        deltas[path + ".cog_xz"] = [dx, dz]
        body["r"], body["alpha"] = r, a

    # masses
    scale("chassis.mass", d["chassis"], "mass", tol.mass)
    scale("front_axle.mass", d["front_axle"], "mass", tol.mass)
    for i, b in enumerate(d.get("ballast", [])):
        scale(f"ballast[{i}].mass", b, "mass", tol.mass)
    ld = d["loader"]
    scale("loader.arm.mass", ld["arm"], "mass", tol.mass)
    scale("loader.implement.mass", ld["implement"], "mass", tol.mass)
    for c in ("arm_cylinder", "implement_cylinder"):
        scale(f"loader.{c}.mass_barrel", ld[c], "mass_barrel", tol.mass)
        scale(f"loader.{c}.mass_rod", ld[c], "mass_rod", tol.mass)
    # COGs
    shift("chassis.cog", d["chassis"], "cog", tol.cog)
    shift("front_axle.cog", d["front_axle"], "cog", tol.cog)
    for i, b in enumerate(d.get("ballast", [])):
        shift(f"ballast[{i}].cog", b, "cog", tol.cog)
    polar_shift("loader.arm", ld["arm"], tol.cog)
    polar_shift("loader.implement", ld["implement"], tol.cog)
    # inertias
    for part in ("chassis", "front_axle"):
        old3 = list(d[part]["inertia"])
        scale(f"{part}.inertia", d[part], "inertia", tol.inertia)
        d[part]["inertia"] = _physical(d[part]["inertia"])
        deltas[f"{part}.inertia"] = [n - o for n, o in zip(d[part]["inertia"], old3, strict=True)]
    scale("loader.arm.inertia", ld["arm"], "inertia", tol.inertia)
    scale("loader.implement.inertia", ld["implement"], "inertia", tol.inertia)
    # pivots
    shift("loader.arm_pivot", ld, "arm_pivot", tol.pivot)
    da3 = tol.pivot * dr.n("loader.arm.length")
    ld["arm"]["length"] += da3
    deltas["loader.arm.length"] = da3
    for c in ("arm_cylinder", "implement_cylinder"):
        shift(f"loader.{c}.barrel", ld[c], "barrel", tol.pivot)
        shift(f"loader.{c}.rod", ld[c], "rod", tol.pivot)
    shift("front_axle.pivot", d["front_axle"], "pivot", tol.pivot)

    d["description"] = (d.get("description", "") + f" [as built: perturbed, seed {seed}]").strip()
    out = Machine.from_dict(d, source=f"{machine.source}+perturbed(seed={seed})")
    return out, deltas


def perturb(machine: Machine, seed: int, tolerances: Tolerances | None = None) -> Machine:
    """The machine as built: ``machine`` moved within its tolerances (see the module docstring).

    Args:
        machine: The nominal machine (the drawing).
        seed: Any integer; the same seed gives the same machine.
        tolerances: 1-sigma tolerances; default ``machine.twin.tolerances``.
    """
    return perturb_with_deltas(machine, seed, tolerances)[0]
