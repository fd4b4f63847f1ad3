"""The machine as weighed: wheel-scale readings fitted into the machine file's chassis.

No machine is its drawing: masses, COGs and pivots differ within their tolerances (the twin
draws them, :mod:`loadtwin.twin.perturb`), and the tipping payload over the front axle is
roughly proportional to the machine's moment about that axle, so an error of the chassis mass
or COG becomes an error of the tipping payload. Tractor makers' ballasting rules start from the
axle loads measured on scales, and the COG of a tractor is measured by weighing it level and
tilted (the method of ISO 789-6, tractor centre of gravity: the axle loads with the machine
level give the mass and the horizontal COG, with one axle raised or on a tilting platform the
COG height). This module does that for a machine file:

* a **weighing record** (TOML, :class:`~loadtwin.machine.weighing.WeighingRecord`): one or
  more weighings, each the machine's readings (pitch, roll, axle roll, arm and implement
  angle, payload) and the scale readings, per wheel ``[fl, fr, rl, rr]`` or per axle
  ``[front, rear]`` [kg];
* :func:`fit_weighing`: the chassis mass and COG (3D, chassis frame) (and on request the
  lateral position of the front axle's oscillation pivot) that make the machine
  file's static wheel loads (:func:`~loadtwin.stability.compliance.static_wheel_loads`, the
  floating front axle's statics) equal the readings, by weighted least squares; everything the
  file gets wrong about the chassis, front axle and ballast masses is lumped into the chassis
  body, the loader stays as drawn (at the weighing pose its error is lumped too). The COG height
  needs a weighing tilted by at least :data:`MIN_TILT`; the lateral COG needs per-wheel readings
  (the floating axle splits its load by the pivot's lateral position whatever the COG, so the
  rear wheels' split gives the COG). The scales' gain errors limit the split; weighing once
  more with the scales swapped left and right cancels them (the twin's weighbridge does).

  The pivot is the apex of the stability triangle: the two diagonal edges through it pass
  close to the COG, so a small pivot offset moves the tipping payload. The front wheels' split
  measures it, but together with the front axle's own lateral COG, which the weighing cannot
  tell from it; in the tip-test validation fitting it made the tipping payload worse
  (``docs/stability.md``, the machine as weighed). So ``pivot=False`` (default) keeps the
  file's pivot.
  Unobservable coordinates keep the file's value and are reported as not fitted;
* :meth:`WeighingFit.machine`: the machine file with the fitted chassis, to give the stability
  model (``loadtwin machine weigh RECORD --out MACHINE.toml``, then ``--machine MACHINE.toml``).

The scale readings are normal loads on the platform (what wheel-load scales read), the same as
the model's loads along the chassis z axis. The twin's weighbridge is
:func:`loadtwin.twin.weighbridge.weighbridge`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from loadtwin.errors import LoadtwinError
from loadtwin.files import write_text_atomic
from loadtwin.machine import Machine
from loadtwin.machine.weighing import Weighing, WeighingRecord
from loadtwin.stability.compliance import static_wheel_loads
from loadtwin.stability.vehicle import VehicleStability

MIN_TILT = math.radians(3.0)
"""[rad] a weighing tilted (|pitch| or |roll|) by at least this much makes the COG height
observable; below it the height keeps the machine file's value."""

MAX_SHIFT = 0.5
"""[m] a fitted COG further than this from the file's (or a mass ≤ 0) is refused: the readings
and the file describe different machines (or a reading is in the wrong unit or order)."""

MAX_PIVOT_SHIFT = 0.05
"""[m] likewise for the front-axle pivot's lateral position."""


class WeighingFitError(LoadtwinError):
    """A weighing record cannot be fitted to the machine file (names the record and why)."""


# --- the fit -------------------------------------------------------------------------------


def _with_chassis(
    machine: Machine, mass: float, cog: tuple[float, float, float], pivot_y: float
) -> Machine:
    d = machine.to_dict()
    d["chassis"]["mass"] = float(mass)
    d["chassis"]["cog"] = [float(c) for c in cog]
    d["front_axle"]["pivot"][1] = float(pivot_y)
    return Machine.from_dict(d, source=machine.source)


def predicted_loads(machine: Machine, w: Weighing) -> np.ndarray:
    """The machine file's static scale readings for weighing ``w`` [kg]: (4,) per wheel or (2,)
    per axle, like ``w.measured`` (rigid statics of the floating-axle support, loads along the
    chassis z axis)."""
    vs = VehicleStability(machine, compliance=False)
    n = static_wheel_loads(vs, w.readings, w.payload) / machine.g
    if w.wheel_loads is not None:
        return np.asarray(n, float)
    return np.array([n[0] + n[1], n[2] + n[3]])


@dataclass(frozen=True)
class WeighingFit:
    """Result of :func:`fit_weighing`.

    Attributes:
        nominal: The machine file as given.
        mass: Fitted chassis mass [kg] (the lumped chassis, front axle and ballast errors).
        cog: Fitted chassis COG (x, y, z) [m], chassis frame.
        pivot_y: Fitted lateral position of the front axle's oscillation pivot [m] (the apex
            of the stability triangle; the front wheels' left/right split measures it).
        sigma_mass: 1-sigma of ``mass`` from the scales' accuracy [kg].
        sigma_cog: 1-sigma of each COG coordinate [m] (0 where not fitted).
        sigma_pivot_y: 1-sigma of ``pivot_y`` [m] (0 where not fitted).
        fitted: Which of (x, y, z) were fitted (the others keep the file's value).
        fitted_pivot: Whether ``pivot_y`` was fitted (else the file's).
        residuals: Reading minus fitted model per weighing [kg].
        chi2: Sum of squared residuals in units of the readings' sigma; ``dof`` its degrees of
            freedom (readings − fitted parameters).
    """

    nominal: Machine
    mass: float
    cog: tuple[float, float, float]
    pivot_y: float
    sigma_mass: float
    sigma_cog: tuple[float, float, float]
    sigma_pivot_y: float
    fitted: tuple[bool, bool, bool]
    fitted_pivot: bool
    residuals: tuple[tuple[float, ...], ...]
    chi2: float
    dof: int

    @property
    def machine(self) -> Machine:
        """The machine file with the fitted chassis mass and COG."""
        return _with_chassis(self.nominal, self.mass, self.cog, self.pivot_y)

    def summary(self) -> dict[str, Any]:
        """Plain-data summary (JSON-ready)."""
        c0 = self.nominal.spec.chassis
        return {
            "chassis_mass_kg": {"file": c0.mass, "fitted": self.mass, "sigma": self.sigma_mass},
            "chassis_cog_m": {
                "file": list(c0.cog),
                "fitted": list(self.cog),
                "sigma": list(self.sigma_cog),
                "fitted_axes": [a for a, f in zip("xyz", self.fitted, strict=True) if f],
            },
            "front_axle_pivot_y_m": {
                "file": self.nominal.spec.front_axle.pivot[1],
                "value": self.pivot_y,
                "sigma": self.sigma_pivot_y,
                "fitted": self.fitted_pivot,
            },
            "residuals_kg": [list(r) for r in self.residuals],
            "chi2": self.chi2,
            "dof": self.dof,
        }


def fit_weighing(
    machine: Machine, record: WeighingRecord, source: str = "<record>", *, pivot: bool = False
) -> WeighingFit:
    """Fit the chassis mass and COG of ``machine`` to a weighing record (module docstring).

    Weighted least squares over every reading (weights 1/σ², :meth:`WeighingRecord.sigma`);
    the loads are linear in the chassis mass and mass moment, so one Gauss–Newton step from the
    file's values solves it but for the pivot's small nonlinearity (iterated to 1e-9). The
    covariance of the fitted values is the scales' only (``(JᵀWJ)⁻¹``, readings taken as
    independent: a scale's gain error, the same in every weighing, is not, so the height's
    sigma is an upper bound); ``chi2``/``dof`` well above 1 says the file's geometry (wheel
    centres, pivot, loader) does not explain the readings.

    Args:
        machine: The machine file (with the ballast it was weighed with).
        record: The weighing record. source: Its name, for errors.
        pivot: Fit the front-axle pivot's lateral position too (with per-wheel readings; off
            by default, module docstring; a rigid front axle has no pivot to fit: ignored).

    Raises:
        WeighingFitError: too few readings, or a fit that moves the COG by more than
            :data:`MAX_SHIFT` or makes the chassis mass non-positive.
    """
    ch = machine.spec.chassis
    tilted = any(max(abs(w.pitch), abs(w.roll)) >= MIN_TILT for w in record.weighings)
    per_wheel = any(w.wheel_loads is not None for w in record.weighings)
    fitted = (True, per_wheel, tilted)
    pivot = pivot and per_wheel and not machine.spec.front_axle.rigid
    free = [0] + [1 + k for k in range(3) if fitted[k]] + ([4] if per_wheel and pivot else [])
    n_obs = sum(w.measured.size for w in record.weighings)
    if n_obs < len(free):
        raise WeighingFitError(
            f"{source}: {n_obs} readings cannot fit {len(free)} parameters (mass, COG "
            f"{''.join(a for a, f in zip('xyz', fitted, strict=True) if f)})"
        )
    sig = np.concatenate([record.sigma(w) for w in record.weighings])
    meas = np.concatenate([w.measured for w in record.weighings])

    def model(p: np.ndarray) -> np.ndarray:
        m = _with_chassis(machine, p[0], (p[1], p[2], p[3]), p[4])
        return np.concatenate([predicted_loads(m, w) for w in record.weighings])

    piv0 = machine.spec.front_axle.pivot[1]
    p = np.array([ch.mass, *ch.cog, piv0], float)
    steps = np.array([10.0, 1e-3, 1e-3, 1e-3, 1e-3])
    cov = np.zeros((len(free), len(free)))
    for _ in range(4):  # linear but for the pivot: converged in 2 - 3 steps
        r0 = model(p)
        J = np.empty((meas.size, len(free)))
        for j, k in enumerate(free):  # exact for a linear model (central differences)
            d = np.zeros(5)
            d[k] = steps[k]
            J[:, j] = (model(p + d) - model(p - d)) / (2 * steps[k])
        Jw, rw = J / sig[:, None], (meas - r0) / sig
        dp, *_ = np.linalg.lstsq(Jw, rw, rcond=None)
        cov = np.linalg.pinv(Jw.T @ Jw)
        p[free] += dp
        if np.all(np.abs(dp) < 1e-9 * steps[free] / 1e-3):
            break
    shift = float(np.linalg.norm(p[1:4] - np.asarray(ch.cog)))
    if not (p[0] > 0.0) or shift > MAX_SHIFT or abs(p[4] - piv0) > MAX_PIVOT_SHIFT:
        raise WeighingFitError(
            f"{source}: the readings need a chassis of {p[0]:.0f} kg with its COG moved by "
            f"{shift:.2f} m and the front-axle pivot by {abs(p[4] - piv0):.3f} m from the "
            f"file's: not this machine, or readings in the wrong unit or wheel order "
            f"([fl, fr, rl, rr], [front, rear] in kg)"
        )
    res = meas - model(p)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    sc = [0.0, 0.0, 0.0, 0.0]
    for j, k in enumerate(free[1:], start=1):
        sc[k - 1] = float(sd[j])
    out, i = [], 0
    for w in record.weighings:
        out.append(tuple(float(v) for v in res[i : i + w.measured.size]))
        i += w.measured.size
    return WeighingFit(
        nominal=machine,
        mass=float(p[0]),
        cog=(float(p[1]), float(p[2]), float(p[3])),
        pivot_y=float(p[4]),
        sigma_mass=float(sd[0]),
        sigma_cog=(sc[0], sc[1], sc[2]),
        sigma_pivot_y=sc[3],
        fitted=fitted,
        fitted_pivot=pivot,
        residuals=tuple(out),
        chi2=float(np.sum((res / sig) ** 2)),
        dof=int(meas.size - len(free)),
    )


def write_machine(machine: Machine, path: str | Path, header: str = "") -> None:
    """Write a machine as a TOML machine file (readable by ``load_machine``); ``header``: comment
    lines put on top (each prefixed with ``# ``)."""
    head = "".join(f"# {ln}\n" for ln in header.splitlines())
    write_text_atomic(path, head + tomli_w.dumps(machine.to_dict()))
