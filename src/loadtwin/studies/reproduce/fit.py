"""The twin's unknown loss magnitudes fitted to the papers' measurements (``loadtwin reproduce
fit``), then frozen; everything else the papers report is a prediction (Table F1 of
``loadtwin reproduce all``).

**Why a fit.** The first twin took Table 1's C_HC as physical damping at its own scenarios'
speeds, a 5 bar line loss at full flow and the drawing's seal friction; its uncompensated
errors came out far above the papers' (the ``stress`` twin, :mod:`loadtwin.twin.variants`;
docs/results.md). The papers give neither their loaders' speeds nor their losses, so the
magnitudes are fitted, with no more parameters than targets, inside physically plausible
ranges.

**Parameters** (factors on the first twin's values, :class:`~loadtwin.twin.variants.Losses`,
applied to the harsh losses on the machine file's own tyres, ``STRESS_LOSSES``):

* ``friction``: the seal friction (both terms). Range 0.5 … 6.5: the arm function's friction at
  100 bar from 0.4 % to 4.9 % of its cap force (*assumed* plausible range: seal friction of a
  few per cent of the cylinder force; no datasheet opened).
* ``damping``: the viscous C_HC of both cylinders. Range 0 … 1 (at most Table 1's). Force = C·v
  makes it degenerate with the unknown speeds of the papers' experiments: it is one factor only,
  the twin's scenario speeds stay as they are.
* ``line_loss`` is **not** fitted: fixed at 0.1 (0.5 bar between chamber and sensor at full
  flow: a transducer at the cylinder port, *assumed*).

**Targets**: the 2025 paper's uncompensated Ē at 475 kg (16.1 %, §4.2, the damping-fit
experiment) and the 2016 paper's linear-interpolation maximum full-scale error (10.09 %, its
Table 1). The 2025 paper's uncompensated Ē_MvRMS (12.8 %) is the third target the issue names;
no loss magnitude reaches it (the twin's Ē_MvRMS/Ē stays far below the paper's ratio: its
loader moves all through the log, so its uncompensated errors swing about zero and average out
in the window; the paper's ratio needs large swings during a short part of the experiment, a
duty cycle the paper does not give). It is shown beside the fit (Table F1), not fitted.

The search (:func:`fit`): for C_HC factors 0, 0.01, … the friction factor that meets the 2025
target (secant), keeping the pair whose two squared log-ratios sum least; each evaluation
simulates the six full-length logs it needs
(the 0 kg and 475 kg ``calibration`` logs, the ``yung2016`` lifts at 0 and 1016 kg for the
calibration, 292 and 392 kg). :data:`~loadtwin.twin.variants.FITTED_FACTORS` holds the result
that the built-in machine files carry; the test (``tests/test_reproduce.py``) re-evaluates it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from loadtwin.machine import load_machine
from loadtwin.studies.reproduce import tuerlinckx2025 as tu
from loadtwin.studies.reproduce import yung2016
from loadtwin.studies.reproduce.common import Settings, metrics
from loadtwin.studies.reproduce.data import LogCache, Run
from loadtwin.studies.reproduce.tables import Table
from loadtwin.twin.variants import FITTED_FACTORS, STRESS_LOSSES, Losses, twin_machine


@dataclass(frozen=True)
class Target:
    """A measured figure of a paper the fit aims at.

    Attributes:
        key: Name in :func:`evaluate`'s result.
        label: What it is and where the paper gives it.
        paper: The paper's value [%].
        fitted: True if the fit uses it.
    """

    key: str
    label: str
    paper: float
    fitted: bool = True


def _paper_max(col: int) -> float:
    m = yung2016.summary({k: v[col] for k, v in yung2016.PAPER_T1.items()})["max"]
    assert m is not None
    return float(m)


PAPER_STATIC_MAX, PAPER_INTERP_MAX = _paper_max(0), _paper_max(1)
"""Yung et al.'s maximum full-scale errors [%] from their Table 1 (``yung2016.PAPER_T1``)."""

TARGETS: tuple[Target, ...] = (
    Target("E_none", "2025 §4.2: Ē without the damping model, 475 kg", tu.PAPER_FIG11["E_none"]),
    Target(
        "interp_max",
        "2016 Table 1: linear interpolation, maximum full-scale error",
        PAPER_INTERP_MAX,
    ),
    Target(
        "Emv_none",
        "2025 §4.2: Ē_MvRMS without the damping model, 475 kg",
        tu.PAPER_FIG11["Emv_none"],
        False,
    ),
)
"""The fit's targets (module docstring)."""

LINE_LOSS = 0.1
"""The line-loss factor, fixed (module docstring)."""

BOUNDS = {"damping": (0.0, 1.0), "friction": (0.5, 6.5)}
"""The fitted factors' ranges (module docstring)."""

START_FRICTION = 4.5
"""The friction factor each secant starts from (and from 1 below it)."""

DAMPING_LADDER = (0.0, 0.01, 0.02, 0.04)
"""The C_HC factors tried (the objective grows with it from 0 on the twin: the Yung target
forbids speed-dependent losses)."""

TOLERANCE = 0.10
"""A fitted target is met when within 10 % of the paper (the must-show)."""


def _settings(losses: Losses, seed: int, machine: str, twin: str) -> Settings:
    """The full-length reproductions' settings on ``twin`` with its losses times ``losses``."""
    return Settings(seed=seed, machine=machine, twin=twin, losses=losses)


def fit_runs(
    losses: Losses, seed: int = 0, machine: str = "reference", twin: str = STRESS_LOSSES
) -> dict[str, Run]:
    """The six full-length logs one evaluation needs (``losses``: factors on ``twin``'s): the
    reproductions' own runs (``tuerlinckx2025`` calibration logs, ``yung2016`` lifts)."""
    s = _settings(losses, seed, machine, twin)
    cal0, cal475 = tu.calibration_runs(s)
    runs = {"cal0": cal0, "cal475": cal475}
    for m in yung2016.PAYLOADS:
        runs[f"yung{m:g}"] = yung2016.yung_run(s, m)
    return runs


def evaluate(
    cache: LogCache, losses: Losses, seed: int = 0, twin: str = STRESS_LOSSES
) -> dict[str, float]:
    """The fit's quantities on ``twin`` with its losses times ``losses`` (full-length logs, the
    reference machine; ``evaluate(cache, Losses(), twin="fitted")`` is the frozen fit):
    ``E_none``, ``Emv_none`` (uncompensated, in-sample on the 475 kg damping-fit
    log, as the paper's §4.2), ``E_comp``, ``Emv_comp`` (with the damping model, same log),
    ``interp_max``, ``static_max`` (Yung's maximum full-scale errors) [%]. The estimators are
    calibrated as the reproductions calibrate them."""
    s = _settings(losses, seed, "reference", twin)
    cache.prefetch(list(fit_runs(losses, seed, twin=twin).values()))
    est = tu.calibrate_dynamic(cache, s)
    lf = cache.get(tu.calibration_runs(s)[1])
    mn, mc = (metrics(est[k].estimate(lf), lf) for k in ("none", "compensated"))
    vals = yung2016.lift_table(cache, s, yung2016.calibrate_yung(cache, s))
    return {
        "E_none": float(mn["E_percent"]),
        "Emv_none": float(mn["E_mvrms_percent"]),
        "E_comp": float(mc["E_percent"]),
        "Emv_comp": float(mc["E_mvrms_percent"]),
        "interp_max": float(yung2016.summary(vals["interpolation"])["max"] or math.nan),
        "static_max": float(yung2016.summary(vals["static"])["max"] or math.nan),
    }


def objective(values: dict[str, float]) -> float:
    """Sum of the fitted targets' squared log-ratios (twin / paper)."""
    return float(sum(math.log(values[t.key] / t.paper) ** 2 for t in TARGETS if t.fitted))


@dataclass
class FitResult:
    """The fit: the factors found, the twin's values there, the evaluations made."""

    losses: Losses
    values: dict[str, float]
    evaluations: list[tuple[Losses, dict[str, float]]]
    seconds: float


def fit(cache: LogCache, log: Callable[[str], Any] | None = None) -> FitResult:
    """Search the factors (module docstring): at each C_HC factor of a short ladder from 0, the
    friction factor that gives the 2025 target (secant, within 0.5 %); the C_HC factor whose
    pair has the smallest objective. The ladder stops when the objective grows."""
    t0 = time.perf_counter()
    seen: list[tuple[Losses, dict[str, float]]] = []
    target = TARGETS[0]

    def ev(d: float, fr: float) -> dict[str, float]:
        los = Losses(damping=round(d, 4), friction=round(fr, 3), line_loss=LINE_LOSS)
        v = evaluate(cache, los)
        seen.append((los, v))
        if log is not None:
            log(
                f"  damping ×{los.damping:g}, friction ×{los.friction:g}: "
                + ", ".join(f"{t.key} {v[t.key]:.2f} %" for t in TARGETS)
                + f", objective {objective(v):.5f}"
            )
        return v

    def solve_friction(d: float) -> tuple[Losses, dict[str, float]]:
        lo, hi = BOUNDS["friction"]
        x0, x1 = START_FRICTION - 1.0, START_FRICTION
        y0, y1 = ev(d, x0)[target.key] - target.paper, ev(d, x1)[target.key] - target.paper
        for _ in range(6):
            if abs(y1) <= 0.005 * target.paper or y1 == y0:
                break
            x2 = float(np.clip(x1 - y1 * (x1 - x0) / (y1 - y0), lo, hi))
            x0, y0 = x1, y1
            x1, y1 = x2, ev(d, x2)[target.key] - target.paper
        return seen[-1]

    best: tuple[Losses, dict[str, float]] | None = None
    for d in DAMPING_LADDER:
        cand = solve_friction(d)
        if best is not None and objective(cand[1]) >= objective(best[1]):
            break
        best = cand
    assert best is not None
    return FitResult(best[0], best[1], seen, time.perf_counter() - t0)


_F11, _T2 = tu.PAPER_FIG11, tu.PAPER_T2
PREDICTIONS: tuple[tuple[str, str, float], ...] = (
    (
        "Emv_none",
        "2025 §4.2: Ē_MvRMS without the damping model, 475 kg (damping-fit log)",
        _F11["Emv_none"],
    ),
    ("E_comp", "2025 §4.2: Ē with the damping model, 475 kg (damping-fit log)", _F11["E_comp"]),
    (
        "Emv_comp",
        "2025 §4.2: Ē_MvRMS with the damping model, 475 kg (damping-fit log)",
        _F11["Emv_comp"],
    ),
    *(
        row
        for m in (100.0, 200.0, 475.0)
        for row in (
            (
                f"t2_E_{m:g}",
                f"2025 Table 2: Ē with the damping model, {m:g} kg (test log)",
                _T2[m][1],
            ),
            (
                f"t2_Emv_{m:g}",
                f"2025 Table 2: Ē_MvRMS with the damping model, {m:g} kg (test log)",
                _T2[m][3],
            ),
        )
    ),
    (
        "static_max",
        "2016 Table 1: proposed (static) method, maximum full-scale error",
        PAPER_STATIC_MAX,
    ),
    ("chc_arm", "2025 Table 1: C_HC of the arm, identified [N·s/m]", tu.PAPER_CHC["arm"]),
    (
        "chc_imp",
        "2025 Table 1: C_HC of the implement, identified [N·s/m]",
        tu.PAPER_CHC["implement"],
    ),
)
"""What the papers report beyond the fit targets: predicted by the frozen twin."""

GOAL_FACTOR = 1.5
"""The issue's goal for a prediction: within a factor 1.5 of the paper."""


def twin_values(rt: Any, ry: Any) -> dict[str, float]:
    """The fit's quantities and the predictions from one ``reproduce all`` run (the
    ``tuerlinckx2025`` and ``yung2016`` results, on the twin they ran on)."""
    ins, met = rt.data["insample"], rt.data["metrics"]["compensated"]
    sm = ry.data["summary"]["realistic"]
    ident = rt.data["chc"]["identified"]
    out = {
        "E_none": ins["none"]["E_percent"],
        "Emv_none": ins["none"]["E_mvrms_percent"],
        "E_comp": ins["compensated"]["E_percent"],
        "Emv_comp": ins["compensated"]["E_mvrms_percent"],
        "interp_max": sm["interpolation"]["max"],
        "static_max": sm["static"]["max"],
        "chc_arm": ident["arm"],
        "chc_imp": ident["implement"],
    }
    for m in ("100", "200", "475"):
        out[f"t2_E_{m}"] = met[m]["E_percent"]
        out[f"t2_Emv_{m}"] = met[m]["E_mvrms_percent"]
    return {k: float(v) if v is not None else math.nan for k, v in out.items()}


def comparison_table(values: dict[str, float], twin: str) -> Table:
    """Table F1: every figure of the papers beside the twin's, with the factor twin / paper."""
    t = Table(
        "F1",
        f"The twin (`{twin}`) beside both papers' figures: fit targets and predictions",
        [
            ("figure", ""),
            ("role", ""),
            ("paper", ".3g"),
            ("twin", ".3g"),
            ("factor twin / paper", ".2f"),
            (f"within ×{GOAL_FACTOR:g}", ""),
        ],
    )
    rows = [(tg.key, tg.label, tg.paper, "fit target") for tg in TARGETS if tg.fitted]
    rows += [(k, label, p, "prediction") for k, label, p in PREDICTIONS]
    for key, label, paper, role in rows:
        v = values.get(key, math.nan)
        fac = v / paper if math.isfinite(v) else math.nan
        ok = math.isfinite(fac) and 1.0 / GOAL_FACTOR <= fac <= GOAL_FACTOR
        t.add(label, role, paper, v, fac, "yes" if ok else "**no**")
    return t


def fit_record_table(machine: str = "reference") -> Table:
    """Table F0: the frozen fit, parameter by parameter (the machine file's values against the
    first twin's, the factor and its range)."""
    fitted = load_machine(machine)
    first = twin_machine(fitted, STRESS_LOSSES)
    t = Table(
        "F0",
        f"The frozen fit (machine `{machine}`): the twin's losses against the first twin's",
        [
            ("loss", ""),
            ("first twin (`stress`)", ".3g"),
            ("fitted twin (machine file)", ".3g"),
            ("factor", ".3g"),
            ("range of the factor", ""),
            ("status", ""),
        ],
    )
    fh, sh = fitted.twin.hydraulics, first.twin.hydraulics
    fd, sd = fitted.twin.damping, first.twin.damping
    rows = [
        ("C_HC arm [N·s/m]", sd.arm_cylinder, fd.arm_cylinder, "damping"),
        ("C_HC implement [N·s/m]", sd.implement_cylinder, fd.implement_cylinder, "damping"),
        ("seal friction at 0 Pa [N]", sh.seal_friction, fh.seal_friction, "friction"),
        (
            "seal friction per Pa [N/Pa]",
            sh.seal_friction_per_pa,
            fh.seal_friction_per_pa,
            "friction",
        ),
        ("line loss [Pa/(m³/s)²]", sh.line_loss, fh.line_loss, "line_loss"),
    ]
    for label, a, b, k in rows:
        rng = BOUNDS.get(k)
        t.add(
            label,
            a,
            b,
            getattr(FITTED_FACTORS, k),
            f"{rng[0]:g} … {rng[1]:g}" if rng else "—",
            "fitted" if rng else "fixed (assumed)",
        )
    return t


def search_table(r: FitResult) -> Table:
    """Table F2: every evaluation of a :func:`fit` search."""
    t = Table(
        "F2",
        "The fit's search: every evaluation (factors on the first twin's losses)",
        [
            ("damping ×", ".4g"),
            ("friction ×", ".4g"),
            ("line loss ×", ".3g"),
            *((f"{tg.key} [%]", ".2f") for tg in TARGETS),
            ("objective", ".5f"),
        ],
    )
    for los, v in r.evaluations:
        t.add(
            los.damping, los.friction, los.line_loss, *(v[tg.key] for tg in TARGETS), objective(v)
        )
    return t
