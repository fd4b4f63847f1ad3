"""Shared pieces of the reproductions: settings, the result record, metrics, signal helpers."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from loadtwin.estimation import evaluate
from loadtwin.hydraulics import piston_force
from loadtwin.io.logs import Log
from loadtwin.kinematics import cylinder_geometry
from loadtwin.machine import Machine
from loadtwin.signals import StateFilter
from loadtwin.studies.reproduce.tables import Table, render
from loadtwin.twin.variants import AS_WRITTEN, Losses

F64 = NDArray[np.float64]

T0 = 2.0
"""Start of the error averages, eq. (16)/(18)'s T0 [s]: after the scenarios' settle phase."""

DYNAMIC_FILTER = {"cutoff_hz": 1.5, "zeta": 1.0, "filter_order": 4}
"""The dynamic estimator's default state filter (for the figures' torques)."""


@dataclass(frozen=True)
class Settings:
    """What every reproduction takes.

    Attributes:
        quick: Shorter runs (the tests' variant); the same tables and figures.
        seed: Seed of every twin run (one machine as built, one noise realization).
        machine: Machine name or file.
        twin: Named twin (:data:`loadtwin.twin.variants.TWINS`): ``fitted`` (the machine file
            as written) or ``stress`` (the first twin's losses).
        losses: Factors on that twin's losses (:class:`loadtwin.twin.variants.Losses`: what
            the fit of :mod:`~loadtwin.studies.reproduce.fit` searches over).
    """

    quick: bool = False
    seed: int = 0
    machine: str = "reference"
    twin: str = "fitted"
    losses: Losses = AS_WRITTEN


@dataclass
class Result:
    """One reproduction: its tables (printed, embedded in the docs), figures and numbers."""

    name: str
    settings: Settings
    tables: list[Table] = field(default_factory=list)
    figures: dict[str, Path] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    started: float = field(default_factory=time.perf_counter)

    def table(self, tid: str) -> Table:
        for t in self.tables:
            if t.id == tid:
                return t
        raise KeyError(tid)

    def markdown(self) -> str:
        return render(self.tables)

    def finish(self) -> Result:
        self.seconds = time.perf_counter() - self.started
        return self

    def write(self, out: Path) -> None:
        """``tables.md`` (what is printed) and ``results.json`` (the numbers) in ``out``."""
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{self.name}_tables.md").write_text(self.markdown(), encoding="utf-8")
        doc = {
            "name": self.name,
            "quick": self.settings.quick,
            "seed": self.settings.seed,
            "machine": self.settings.machine,
            "twin": self.settings.twin,
            "data": {k: v for k, v in self.data.items() if not str(k).startswith("_")},
            "figures": {k: str(v) for k, v in self.figures.items()},
            "tables": {
                t.id: {"title": t.title, "headers": t.headers, "rows": t.cells()}
                for t in self.tables
            },
        }
        (out / f"{self.name}_results.json").write_text(
            json.dumps(_jsonable(doc), indent=1, allow_nan=False), encoding="utf-8"
        )


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def metrics(
    est: pd.DataFrame, log: Log, t0: float = T0, full_scale: float | None = None
) -> dict[str, Any]:
    """:func:`loadtwin.estimation.evaluate` against the log's true payload, from ``t0``."""
    truth = log.df["true_payload_mass"].to_numpy(float)
    return evaluate(est, truth, t0=t0, full_scale=full_scale)


def lowpass(x: F64, dt: float, cutoff_hz: float = 1.5, zeta: float = 1.0, order: int = 4) -> F64:
    """The estimators' state filter, position output only (same delay as their states)."""
    pre, (bp, _, _) = StateFilter(cutoff_hz, zeta, dt, order).sections()
    v = np.asarray(x, dtype=float)
    v0 = float(v[0])
    for s in pre:
        v = s.batch(v, v0)
    return np.asarray(bp.batch(v, v0), dtype=float)


def states(
    x: F64, dt: float, cutoff_hz: float = 1.5, zeta: float = 1.0, order: int = 4
) -> tuple[F64, F64, F64]:
    """(position, velocity, acceleration) of ``x`` through the estimators' state filter."""
    pre, (bp, bv, ba) = StateFilter(cutoff_hz, zeta, dt, order).sections()
    v = np.asarray(x, dtype=float)
    v0 = float(v[0])
    for s in pre:
        v = s.batch(v, v0)
    return (np.asarray(bp.batch(v, v0)), np.asarray(bv.batch(v, v0)), np.asarray(ba.batch(v, v0)))


@dataclass
class MeasuredTorques:
    """Joint states and the arm torque from the sensors, filtered as the estimator does."""

    t: F64
    phi: F64  # arm chord angle vs chassis [rad] (sensor, raw)
    theta4: F64  # implement angle [rad] (sensor, raw)
    pitch: F64  # chassis pitch, ISO (nose-down positive) [rad] (sensor, raw)
    q: F64  # (n, 3) filtered θ2, θ3, θ4
    qd: F64
    qdd: F64
    tau3: F64  # J3·F_arm from pressures [N·m] (filtered)
    tau4: F64
    v_arm: F64  # arm cylinder rod velocity J3·θ̇3 [m/s]
    v_imp: F64
    j3: F64
    j4: F64


def measured_torques(machine: Machine, log: Log) -> MeasuredTorques:
    """Angles (sensor readings → model angles), rod forces from pressures (eq. 1-5 with the
    machine file's η), all through the dynamic estimator's state filter; torques by virtual work
    (``τ = J·F``)."""
    df = log.df
    t = df["t"].to_numpy(float)
    dt = float(np.median(np.diff(t)))
    sen = machine.spec.sensors
    sa, si = sen.arm_angle, sen.implement_angle
    phi = sa.sign * (df["arm_angle"].to_numpy(float) - sa.zero_offset)
    th4 = si.sign * (df["implement_angle"].to_numpy(float) - si.zero_offset)
    pitch = df["pitch"].to_numpy(float)
    th2 = machine.beta - pitch
    th3 = phi - machine.beta
    fa = piston_force(df["p_arm_cap"], df["p_arm_rod"], machine.arm_cylinder, sen.eta_arm)
    fi = piston_force(
        df["p_imp_cap"], df["p_imp_rod"], machine.implement_cylinder, sen.eta_implement
    )
    f = DYNAMIC_FILTER
    c, z, o = f["cutoff_hz"], f["zeta"], int(f["filter_order"])
    s2, s3, s4 = (states(x, dt, c, z, o) for x in (th2, th3, th4))
    q = np.stack([s2[0], s3[0], s4[0]], -1)
    qd = np.stack([s2[1], s3[1], s4[1]], -1)
    qdd = np.stack([s2[2], s3[2], s4[2]], -1)
    j3 = cylinder_geometry(machine, "arm").jacobian(q[:, 1])
    j4 = cylinder_geometry(machine, "implement").jacobian(q[:, 2])
    fa_f = lowpass(fa, dt, c, z, o)
    fi_f = lowpass(fi, dt, c, z, o)
    return MeasuredTorques(
        t, phi, th4, pitch, q, qd, qdd, j3 * fa_f, j4 * fi_f, j3 * qd[:, 1], j4 * qd[:, 2], j3, j4
    )


def phase_windows(log: Log, suffix: str = "") -> list[dict[str, Any]]:
    """The scenario phases of a log (name, t_start, t_end), optionally those ending in
    ``suffix``."""
    ph = list(log.metadata.get("phases", []))
    return [p for p in ph if str(p["name"]).endswith(suffix)]


def pct(a: float | None, b: float | None) -> float | None:
    """100·a/b, None if either is missing."""
    if a is None or b is None or b == 0:
        return None
    return 100.0 * a / b


def finite(xs: Sequence[float | None]) -> list[float]:
    return [float(x) for x in xs if x is not None and math.isfinite(float(x))]
