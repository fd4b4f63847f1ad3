"""Tuerlinckx et al. 2025, §3.1-3.2 and §4.1-4.2 on the twin: Fig. 10-12 and Table 2.

The experiment (twin runs, all with the same seed: one machine as built):

* **calibration log** — scenario ``calibration``, no payload, both joints excited dynamically
  (§3.2): π of eq. (9) by least squares.
* **damping-fit log** — scenario ``calibration`` with the known 475 kg in the bucket (§3.1: the
  loader "dynamically actuated with different positions" with 475 kg): ``C_HC`` of each cylinder
  by least squares of ``τ_meas − J·C_HC·v`` against the *ideal* torque a rigid model gives along
  the measured joint states with the known payload (the dynamic estimator's
  ``damping="ideal"``: the nominal machine's π plus the payload, never the twin's truth).
* **test logs** — scenario ``tuerlinckx2025`` (standstill, loader actuated through different
  positions, 60 s) with 0, 100, 200 and 475 kg: Fig. 11, Fig. 12, Table 2.

Two estimators: ``dynamic`` with ``damping="none"`` (the paper's initial model, calibrated on
the calibration log) and with ``damping="ideal"`` (the paper's damping model, both logs).
Errors are eq. (16) and (18) over t ≥ T0 = 2 s (after the settle phase); the moving window is
the paper's 10 s.

Beyond the paper, Table A4 switches the twin's effects off one at a time (each variant gets its
own calibration and damping-fit logs) to show where the remaining error comes from.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from loadtwin.estimation import make_estimator
from loadtwin.estimation.base import PayloadEstimator
from loadtwin.machine import load_machine
from loadtwin.studies.reproduce import figures
from loadtwin.studies.reproduce.common import T0, Result, Settings, measured_torques, metrics
from loadtwin.studies.reproduce.data import LogCache, Run
from loadtwin.studies.reproduce.tables import Table

PAYLOADS = (0.0, 100.0, 200.0, 475.0)
FIT_PAYLOAD = 475.0

PAPER_CHC = {"arm": 3.9e5, "implement": 1.15e5}
"""Table 1's damping coefficients [N·s/m]."""

PAPER_FIG11 = {"E_none": 16.1, "E_comp": 5.9, "Emv_none": 12.8, "Emv_comp": 2.9}
"""§4.2 / Fig. 11: Ē and Ē_MvRMS [%] at 475 kg without and with the damping model."""

PAPER_T2: dict[float, tuple[float, float, float, float]] = {
    0.0: (2.0, math.inf, 17.0, math.inf),
    100.0: (115.0, 19.56, 109.0, 15.49),
    200.0: (207.0, 6.96, 206.0, 4.40),
    475.0: (467.0, 3.88, 471.0, 1.70),
}
"""Table 2: M̄, Ē, M̄_MvRMS, Ē_MvRMS (with the damping model)."""

PAPER_FIG12 = {"E": 3.9, "Emv": 1.7}
"""§4.2 / Fig. 12: mean error of the estimate and of its moving RMS [%] (the 475 kg set)."""

EFFECT_VARIANTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("without cylinder damping C_HC", ("damping",)),
    ("without line losses", ("line_loss",)),
    ("without seal friction", ("friction",)),
    ("without sensor rates and latencies", ("sensor_timing",)),
    ("without sensor noise, offsets, quantization", ("sensor_noise",)),
    ("without machine-as-built perturbation", ("perturbation",)),
    ("without line losses and sensor timing", ("line_loss", "sensor_timing")),
)
"""Table A4's twin variants: label, effects switched off."""

METHODS = (("compensated", "twin, damping model"), ("none", "twin, no damping model"))


def durations(s: Settings) -> tuple[float | None, float | None]:
    """(calibration logs, test logs) [s]; None = the scenario's own (60 s each). The quick
    calibration still reaches the whole θ4 range of the ``calibration`` scenario (0.8 rad at
    45 s), which Yung's maximum bucket angle needs."""
    return (46.0, 30.0) if s.quick else (None, None)


BREAKDOWN_QUICK_CAL_S = 26.0
"""``--quick``: Table A4's variants are calibrated on 26 s logs (the slow-wide excitation:
enough for the ``tuerlinckx2025`` test motion, which stays inside its range)."""


def calibration_runs(s: Settings, off: tuple[str, ...] = ()) -> tuple[Run, Run]:
    """(no-payload calibration log, 475 kg damping-fit log)."""
    cal, _ = durations(s)
    if s.quick and off:
        cal = BREAKDOWN_QUICK_CAL_S
    kw: dict[str, Any] = {
        "seed": s.seed,
        "duration": cal,
        "effects_off": off,
        "machine": s.machine,
        "twin": s.twin,
        "losses": s.losses,
    }
    return Run.make("calibration", 0.0, **kw), Run.make("calibration", FIT_PAYLOAD, **kw)


def test_run(s: Settings, payload: float, off: tuple[str, ...] = ()) -> Run:
    _, test = durations(s)
    return Run.make(
        "tuerlinckx2025",
        payload,
        seed=s.seed,
        duration=test,
        effects_off=off,
        machine=s.machine,
        twin=s.twin,
        losses=s.losses,
    )


def all_runs(s: Settings) -> list[Run]:
    runs = [*calibration_runs(s), *(test_run(s, m) for m in PAYLOADS)]
    for _, off in EFFECT_VARIANTS:
        runs += [*calibration_runs(s, off), test_run(s, FIT_PAYLOAD, off)]
    return runs


def calibrate_dynamic(
    cache: LogCache, s: Settings, off: tuple[str, ...] = (), **extra: Any
) -> dict[str, Any]:
    """The paper's two estimators, calibrated as the paper does (module docstring)."""
    cal0, cal_fit = (cache.get(r) for r in calibration_runs(s, off))
    comp = make_estimator("dynamic", s.machine, preset="tuerlinckx2025", **extra)
    comp.calibrate([cal0, cal_fit], known_payloads=[0.0, FIT_PAYLOAD])
    none = make_estimator("dynamic", s.machine, preset="tuerlinckx2025-none", **extra)
    none.calibrate([cal0], known_payloads=[0.0])
    return {"compensated": comp, "none": none}


def _m(r: dict[str, Any], k: str) -> Any:
    return r.get(k)


def run(cache: LogCache, s: Settings, out: Path | None = None) -> Result:
    """Run the reproduction; figures go to ``out`` (if given)."""
    res = Result("tuerlinckx2025", s)
    cache.prefetch(all_runs(s))
    machine = load_machine(s.machine)
    est = calibrate_dynamic(cache, s)
    comp = est["compensated"]

    # --- Table A1: C_HC identification (Fig. 10) ---------------------------------------------
    fit = comp.report_.get("ideal_fit", {})
    twin_c = {
        "arm": machine.twin.damping.arm_cylinder,
        "implement": machine.twin.damping.implement_cylinder,
    }
    ident = {"arm": comp.friction_arm_[0], "implement": comp.friction_imp_[0]}
    a1 = Table(
        "A1",
        "Damping coefficient C_HC identified against the ideal torque (2025 paper "
        "§3.1, §4.1, Fig. 10)",
        [
            ("cylinder", ""),
            ("paper, Table 1 [N·s/m]", ".3g"),
            ("twin's true C_HC (machine file) [N·s/m]", ".3g"),
            ("identified on the twin [N·s/m]", ".3g"),
            ("torque mismatch before [kN·m RMS]", ".2f"),
            ("torque mismatch after [kN·m RMS]", ".2f"),
        ],
    )
    for cyl, key in (("arm", "arm"), ("implement", "imp")):
        before = fit.get(f"ideal_mismatch_{key}_before")
        after = fit.get(f"ideal_mismatch_{key}_after")
        a1.add(
            cyl,
            PAPER_CHC[cyl],
            twin_c[cyl],
            ident[cyl],
            None if before is None else before / 1e3,
            None if after is None else after / 1e3,
        )
    a1.notes.append(
        "Fit on the 475 kg damping-fit log (scenario `calibration` with 475 kg); "
        "mismatch = RMS of (torque from pressures − ideal rigid-body torque of the "
        "nominal model with the known payload) over the fit samples. The paper "
        "gives no mismatch figure."
    )
    res.tables.append(a1)

    # --- estimates on the test logs -----------------------------------------------------------
    per: dict[str, dict[float, dict[str, Any]]] = {k: {} for k, _ in METHODS}
    outs: dict[tuple[str, float], Any] = {}
    for m in PAYLOADS:
        lg = cache.get(test_run(s, m))
        for k, _ in METHODS:
            o = est[k].estimate(lg)
            outs[(k, m)] = o
            per[k][m] = metrics(o, lg)
    fit_log = cache.get(calibration_runs(s)[1])
    insample = {k: metrics(est[k].estimate(fit_log), fit_log) for k, _ in METHODS}

    # --- Table A2: Fig. 11 numbers ------------------------------------------------------------
    a2 = Table(
        "A2",
        "Damping compensation at 475 kg: Ē (eq. 16) and Ē_MvRMS (eq. 18) without "
        "and with the damping model (2025 paper §4.2, Fig. 11)",
        [
            ("data", ""),
            ("Ē, no damping model [%]", ".2f"),
            ("Ē, damping model [%]", ".2f"),
            ("Ē_MvRMS, no damping model [%]", ".2f"),
            ("Ē_MvRMS, damping model [%]", ".2f"),
        ],
    )
    a2.add(
        "paper, Fig. 11 (the 475 kg experiment of §3.1)",
        PAPER_FIG11["E_none"],
        PAPER_FIG11["E_comp"],
        PAPER_FIG11["Emv_none"],
        PAPER_FIG11["Emv_comp"],
    )
    a2.add(
        "twin, damping-fit log (in-sample, as the paper's Fig. 11)",
        insample["none"]["E_percent"],
        insample["compensated"]["E_percent"],
        insample["none"]["E_mvrms_percent"],
        insample["compensated"]["E_mvrms_percent"],
    )
    r475 = {k: per[k][FIT_PAYLOAD] for k, _ in METHODS}
    a2.add(
        "twin, test log `tuerlinckx2025` (out-of-sample)",
        r475["none"]["E_percent"],
        r475["compensated"]["E_percent"],
        r475["none"]["E_mvrms_percent"],
        r475["compensated"]["E_mvrms_percent"],
    )
    res.tables.append(a2)

    # --- Table A3: Table 2 --------------------------------------------------------------------
    a3 = Table(
        "A3",
        "Payload estimation for several payloads (2025 paper Table 2 and Fig. 12), "
        "with and without the damping model",
        [
            ("M_pl [kg]", ".0f"),
            ("source", ""),
            ("M̄ [kg]", ".1f"),
            ("Ē [%]", ".2f"),
            ("M̄_MvRMS [kg]", ".1f"),
            ("Ē_MvRMS [%]", ".2f"),
            ("mean abs. error [kg]", ".1f"),
            ("mean abs. error MvRMS [kg]", ".1f"),
            ("valid samples [%]", ".1f"),
        ],
        labels=2,
    )
    for m in PAYLOADS:
        pm, pe, pmv, pemv = PAPER_T2[m]
        a3.add(
            m,
            "paper, damping model",
            pm,
            pe,
            pmv,
            pemv,
            abs(pm - m) if m == 0 else None,
            abs(pmv - m) if m == 0 else None,
            None,
        )
        for k, label in METHODS:
            r = per[k][m]
            vf = r["valid_fraction"]
            a3.add(
                m,
                label,
                r["payload_mean"],
                r["E_percent"],
                r["payload_mvrms_mean"],
                r["E_mvrms_percent"],
                r["abs_error_kg"],
                r["abs_error_mvrms_kg"],
                None if vf is None else 100.0 * vf,
            )
    a3.notes.append(
        "Ē and Ē_MvRMS are undefined at 0 kg (∞ in the paper): compare the "
        "absolute errors. For the paper at 0 kg the absolute errors are |M̄| and "
        "|M̄_MvRMS| (the paper gives no other figure). Fig. 12's 3.9 % / 1.7 % are "
        "the 475 kg row."
    )
    res.tables.append(a3)

    # --- Table A4: effect breakdown ----------------------------------------------------------
    a4 = Table(
        "A4",
        "Where the twin's error at 475 kg comes from: each effect switched off on "
        "its own (twin re-simulated, estimators re-calibrated)",
        [
            ("twin", ""),
            ("Ē, damping model [%]", ".2f"),
            ("Ē_MvRMS, damping model [%]", ".2f"),
            ("Ē, no damping model [%]", ".2f"),
            ("Ē_MvRMS, no damping model [%]", ".2f"),
            ("identified C_HC arm [N·s/m]", ".3g"),
        ],
    )
    a4.add(
        "all effects (the realistic twin, rows above)",
        r475["compensated"]["E_percent"],
        r475["compensated"]["E_mvrms_percent"],
        r475["none"]["E_percent"],
        r475["none"]["E_mvrms_percent"],
        ident["arm"],
    )
    breakdown: dict[str, dict[str, Any]] = {}
    for label, off in EFFECT_VARIANTS:
        ev = calibrate_dynamic(cache, s, off)
        lg = cache.get(test_run(s, FIT_PAYLOAD, off))
        rc = metrics(ev["compensated"].estimate(lg), lg)
        rn = metrics(ev["none"].estimate(lg), lg)
        a4.add(
            label,
            rc["E_percent"],
            rc["E_mvrms_percent"],
            rn["E_percent"],
            rn["E_mvrms_percent"],
            ev["compensated"].friction_arm_[0],
        )
        breakdown[label] = {
            "off": list(off),
            "compensated": rc,
            "none": rn,
            "chc_arm": ev["compensated"].friction_arm_[0],
        }
    lat = calibrate_dynamic(cache, s, (), latency="machine")
    lg475 = cache.get(test_run(s, FIT_PAYLOAD))
    rc = metrics(lat["compensated"].estimate(lg475), lg475)
    rn = metrics(lat["none"].estimate(lg475), lg475)
    a4.add(
        "all effects; estimator aligns the channels (latency='machine', beyond the paper)",
        rc["E_percent"],
        rc["E_mvrms_percent"],
        rn["E_percent"],
        rn["E_mvrms_percent"],
        lat["compensated"].friction_arm_[0],
    )
    breakdown["latency_machine"] = {
        "compensated": rc,
        "none": rn,
        "chc_arm": lat["compensated"].friction_arm_[0],
    }
    res.tables.append(a4)

    res.data = {
        "T0": T0,
        "chc": {"paper": PAPER_CHC, "twin_true": twin_c, "identified": ident, "fit": fit},
        "metrics": {k: {f"{m:g}": per[k][m] for m in PAYLOADS} for k, _ in METHODS},
        "insample": insample,
        "breakdown": breakdown,
        "durations": durations(s),
        "filter_delay_s": comp.filter_delay,
        "cylinder_speed": _speeds(comp, cache.get(test_run(s, FIT_PAYLOAD))),
    }

    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        res.figures["fig10"] = figures.fig10(
            machine, fit_log, comp, out / "tuerlinckx2025_fig10.png"
        )
        test475 = cache.get(test_run(s, FIT_PAYLOAD))
        res.figures["fig11"] = figures.fig11(
            machine,
            test475,
            outs[("none", FIT_PAYLOAD)],
            outs[("compensated", FIT_PAYLOAD)],
            per["none"][FIT_PAYLOAD],
            per["compensated"][FIT_PAYLOAD],
            out / "tuerlinckx2025_fig11.png",
        )
        res.figures["fig12"] = figures.fig12(
            machine,
            test475,
            outs[("compensated", FIT_PAYLOAD)],
            outs[("none", FIT_PAYLOAD)],
            per["compensated"][FIT_PAYLOAD],
            per["none"][FIT_PAYLOAD],
            out / "tuerlinckx2025_fig12.png",
        )
    return res.finish()


def _speeds(est: PayloadEstimator, log: Any) -> dict[str, float]:
    """RMS and 95th percentile of the cylinder rod speeds and the payload equivalent of Table
    1's damping force ``C_HC·J3·|v| / (g·a3·cos θ23)`` on a log (for the docs' discussion)."""
    o = est.estimate(log)
    v = o["v_arm"].to_numpy(float)
    den = o["denominator"].to_numpy(float)
    ok = o["valid"].to_numpy(bool) & np.isfinite(v)
    vi = o["v_imp"].to_numpy(float)
    c = float(PAPER_CHC["arm"])

    mt = measured_torques(est.machine, log)
    damp_kg = np.abs(c * mt.v_arm * mt.j3) / np.maximum(np.abs(den), 1e-9)
    return {
        "v_arm_rms": float(np.sqrt(np.mean(v[ok] ** 2))),
        "v_arm_p95": float(np.percentile(np.abs(v[ok]), 95)),
        "v_imp_rms": float(np.sqrt(np.mean(vi[ok] ** 2))),
        "damping_payload_equiv_mean_kg": float(np.mean(damp_kg[ok])),
    }
