"""The three methods on each other's data (realistic twin, same seed, the logs of the two
reproductions).

* **Yung's lifts** (``yung2016`` logs, 0/292/392/1016 kg × conditions 1-4): ``static`` and
  ``interpolation`` calibrated as Yung et al. (condition 4); ``dynamic`` calibrated as Tuerlinckx
  et al. (no-payload calibration log, C_HC from the 475 kg damping-fit log), with and without
  the damping model. The dynamic estimate of a lift is the mean of its valid samples during
  that lift's scenario phase (the lift methods give one value per lift).
* **The 2025 experiment** (``tuerlinckx2025`` logs, 0/100/200/475 kg): the same four
  estimators. The lift methods weigh every lift their detector finds in the motion and hold the
  value; Ē is over the samples where a value is held.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from loadtwin.studies.reproduce import tuerlinckx2025 as tu
from loadtwin.studies.reproduce import yung2016 as yu
from loadtwin.studies.reproduce.common import T0, Result, Settings, metrics
from loadtwin.studies.reproduce.data import LogCache
from loadtwin.studies.reproduce.tables import Table

METHODS = ("static", "interpolation", "dynamic_comp", "dynamic_none")


def runs(s: Settings) -> list[Any]:
    return [
        *tu.calibration_runs(s),
        *(tu.test_run(s, m) for m in tu.PAYLOADS),
        *(yu.yung_run(s, m) for m in yu.PAYLOADS),
    ]


def dynamic_lift_values(est: Any, log: Any) -> dict[int, float | None]:
    """Per condition, the mean of the dynamic estimate's valid samples during the lift."""
    o = est.estimate(log)
    t = o["t"].to_numpy(float)
    v = o["payload_mass"].to_numpy(float)
    ok = o["valid"].to_numpy(bool) & np.isfinite(v)
    out: dict[int, float | None] = {}
    for c in yu.CONDITIONS:
        a, b = yu.lift_window(log, c)
        sel = ok & (t >= a) & (t <= b)
        out[c] = float(np.mean(v[sel])) if sel.sum() > 10 else None
    return out


def run(cache: LogCache, s: Settings, out: Path | None = None) -> Result:
    res = Result("crossover", s)
    cache.prefetch(runs(s))
    dyn = tu.calibrate_dynamic(cache, s)
    lift = yu.calibrate_yung(cache, s)
    ests: dict[str, Any] = {
        "static": lift["static"],
        "interpolation": lift["interpolation"],
        "dynamic_comp": dyn["compensated"],
        "dynamic_none": dyn["none"],
    }

    # --- C1: every method on Yung's lifts -----------------------------------------------------
    vals: dict[str, dict[tuple[float, int], float | None]] = {k: {} for k in METHODS}
    for m in yu.PAYLOADS:
        lg = cache.get(yu.yung_run(s, m))
        for k in METHODS:
            fn = dynamic_lift_values if k.startswith("dynamic") else yu.lift_values
            for c, v in fn(ests[k], lg).items():
                vals[k][(m, c)] = v
    c1 = Table(
        "C1",
        "The three methods on Yung et al.'s lifts (realistic twin): estimated "
        "payload per payload and condition",
        [
            ("payload [kg]", ".0f"),
            ("condition", ""),
            *[(f"{yu.METHOD_LABEL[k]} [kg]", ".1f") for k in METHODS],
        ],
        labels=2,
    )
    for m in yu.PAYLOADS:
        for c in yu.CONDITIONS:
            c1.add(m, yu.CONDITIONS[c][1], *[vals[k][(m, c)] for k in METHODS])
    c1.notes.append(
        "static / interpolation: calibrated as Yung et al. (condition 4); dynamic: "
        "calibrated as Tuerlinckx et al. on the 2025 calibration logs, value = mean "
        "of the valid estimates during the lift."
    )
    res.tables.append(c1)

    c2 = Table(
        "C2",
        "Full-scale error on Yung et al.'s lifts (realistic twin), 1016 kg full scale",
        [
            ("method", ""),
            ("max [%]", ".2f"),
            ("mean [%]", ".2f"),
            ("max, low speed (1, 2) [%]", ".2f"),
            ("max, high speed (3, 4) [%]", ".2f"),
            ("max, max. bucket angle (1, 3) [%]", ".2f"),
            ("max, mid bucket angle (2, 4) [%]", ".2f"),
        ],
    )
    sums = {}
    for k in METHODS:
        sm = yu.summary(vals[k])
        sums[k] = sm
        c2.add(
            yu.METHOD_LABEL[k],
            sm["max"],
            sm["mean"],
            sm["low_speed"],
            sm["high_speed"],
            sm["max_angle"],
            sm["mid_angle"],
        )
    res.tables.append(c2)

    # --- C3: every method on the 2025 experiment ----------------------------------------------
    c3 = Table(
        "C3",
        "The three methods on the 2025 experiment (tuerlinckx2025 logs, realistic twin)",
        [
            ("M_pl [kg]", ".0f"),
            ("method", ""),
            ("M̄ [kg]", ".1f"),
            ("Ē [%]", ".2f"),
            ("mean abs. error [kg]", ".1f"),
            ("lifts weighed", "d"),
            ("samples with a value [%]", ".1f"),
        ],
        labels=2,
    )
    per: dict[str, dict[str, Any]] = {}
    for m in tu.PAYLOADS:
        lg = cache.get(tu.test_run(s, m))
        for k in METHODS:
            o = ests[k].estimate(lg)
            r = metrics(o, lg)
            n_lifts = int(o["lift_end"].sum()) if "lift_end" in o.columns else None
            if n_lifts is not None:
                r["lift_values"] = [
                    float(x) for x in o.loc[o["lift_end"].to_numpy(bool), "payload_mass"]
                ]
            per[f"{k}/{m:g}"] = r
            vf = r["valid_fraction"]
            c3.add(
                m,
                yu.METHOD_LABEL[k],
                r["payload_mean"],
                r["E_percent"],
                r["abs_error_kg"],
                n_lifts,
                None if vf is None else 100.0 * vf,
            )
    c3.notes.append(
        f"Errors over t ≥ {T0:g} s. Lift methods: 'lifts weighed' counts the lifts "
        "their detector accepted (arm rate above 0.03 rad/s over at least 0.15 rad); "
        "between lifts the last value is held. Dynamic: '—' (it estimates at every "
        "sample)."
    )
    res.tables.append(c3)
    res.data = {
        "yung_values": {k: {f"{m:g}/{c}": v for (m, c), v in d.items()} for k, d in vals.items()},
        "yung_summary": sums,
        "tuerlinckx_metrics": per,
    }
    return res.finish()
