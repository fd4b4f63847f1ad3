"""Yung, Freidovich & Vázquez 2016 on the twin: Table 1 and the full-scale error figure (Fig. 4).

The experiment: the twin's ``yung2016`` scenario lifts the loaded bucket four times — condition
1: low lift speed (0.08 rad/s), maximum bucket angle (θ4 = 0.8 rad, curled: the implement
cylinder almost fully retracted, "completely tilted-in"); 2: low speed, mid bucket angle
(θ4 = 0.3 rad); 3: high speed (0.25 rad/s), maximum angle; 4: high speed, mid angle — once per
payload, 0, 292, 392 and 1016 kg, one twin run each (same seed: one machine as built). The run
is held 3 s beyond the scenario's end so that the last lift ends inside the log.

**Payload mapping.** In Yung's table the bucket is part of the payload (0 kg is the boom
without a bucket, 292 kg the empty bucket, 392 kg the bucket with 100 kg). The twin cannot take
its implement off: its bucket (272.7 kg, Tuerlinckx Table 1) is part of the machine, and the
*load in the bucket* is 0, 292, 392 and 1016 kg. Both estimators treat "payload" as whatever
differs from their calibration's reference, so the same numbers on the same full scale
(1016 kg) keep the table's structure and its error measure; what changes is the load ratio
(the 292 kg row carries 565 kg beyond the arm on the twin, 292 kg on Yung's machine).
Subtracting the bucket instead (−292, 0, 100, 724 kg) would need a negative payload for the
first row.

**Calibration (the paper's choices).** Only the condition-4 lift (high speed, mid bucket
angle) of the calibration payloads is used: the log from 2 s before that lift to the end.
Linear interpolation: 0 kg and 1016 kg; proposed (``static``): 1016 kg, the boom COG
(r3, α3) fitted to it. Each method then weighs every lift of every payload log; a lift's value
is the one its estimator emits when the lift ends.

**Twin variants.** The realistic twin, and (to find out why its numbers differ from the paper's)
the twin without the cylinder damping C_HC and without all three dissipative effects (C_HC,
seal friction, line losses): each variant is re-simulated and re-calibrated.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from loadtwin.estimation import make_estimator
from loadtwin.estimation.base import PayloadEstimator
from loadtwin.io.logs import Log
from loadtwin.machine import load_machine
from loadtwin.studies.reproduce import figures
from loadtwin.studies.reproduce.common import Result, Settings, phase_windows
from loadtwin.studies.reproduce.data import LogCache, Run
from loadtwin.studies.reproduce.tables import Table

PAYLOADS = (0.0, 292.0, 392.0, 1016.0)
FULL_SCALE = 1016.0
CAL_CONDITION = 4

CONDITIONS: dict[int, tuple[str, str]] = {
    1: ("low-speed max-angle", "1: low speed, max. bucket angle"),
    2: ("low-speed mid-angle", "2: low speed, mid bucket angle"),
    3: ("high-speed max-angle", "3: high speed, max. bucket angle"),
    4: ("high-speed mid-angle", "4: high speed, mid bucket angle"),
}
"""Condition number → (the scenario's lift phase prefix, label)."""

PAPER_T1: dict[tuple[float, int], tuple[float, float]] = {
    (0.0, 1): (-45.94, -20.56),
    (0.0, 2): (-36.12, -14.23),
    (0.0, 3): (-42.42, -5.26),
    (0.0, 4): (-34.18, 0.0),
    (292.0, 1): (249.44, 263.02),
    (292.0, 2): (266.7, 298.05),
    (292.0, 3): (250.21, 272.51),
    (292.0, 4): (271.1, 311.97),
    (392.0, 1): (362.8, 349.3),
    (392.0, 2): (369.53, 390.78),
    (392.0, 3): (357.29, 353.59),
    (392.0, 4): (371.89, 399.0),
    (1016.0, 1): (995.15, 913.5),
    (1016.0, 2): (1015.6, 1005.9),
    (1016.0, 3): (997.36, 923.8),
    (1016.0, 4): (1016.0, 1016.0),
}
"""Yung et al. Table 1: (payload, condition) → (proposed method, linear interpolation) [kg]."""

PAPER_MAX_FS = {"static": 5.0, "interpolation": 10.0}
"""The paper's text: maximum full-scale errors [%] (from Table 1: 4.5 % and 10.1 %)."""

VARIANTS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("realistic", "realistic twin", ()),
    ("no_damping", "twin without C_HC damping", ("damping",)),
    (
        "no_dissipation",
        "twin without C_HC, seal friction, line losses",
        ("damping", "friction", "line_loss"),
    ),
)
"""(key, label, effects switched off)."""

METHODS = ("static", "interpolation")
METHOD_LABEL = {
    "static": "proposed (static)",
    "interpolation": "linear interpolation",
    "dynamic_comp": "dynamic, damping model",
    "dynamic_none": "dynamic, no damping model",
}

QUICK_SPAN = (-0.35, 0.35)
QUICK_PHASES: list[dict[str, Any]] = [
    {
        "name": "low-speed max-angle: settle",
        "duration": 1.5,
        "arm": "$bottom",
        "implement": "$max_bucket",
    },
    {
        "name": "low-speed max-angle: lift",
        "duration": 10.0,
        "arm": "$top",
        "arm_speed": "$low_speed",
        "implement": "$max_bucket",
    },
    {
        "name": "lower 1",
        "duration": 3.8,
        "arm": "$bottom",
        "arm_speed": 0.25,
        "implement": "$max_bucket",
    },
    {
        "name": "high-speed max-angle: lift",
        "duration": 3.8,
        "arm": "$top",
        "arm_speed": "$high_speed",
        "implement": "$max_bucket",
    },
    {
        "name": "lower 2",
        "duration": 3.8,
        "arm": "$bottom",
        "arm_speed": 0.25,
        "implement": "$mid_bucket",
    },
    {
        "name": "low-speed mid-angle: lift",
        "duration": 10.0,
        "arm": "$top",
        "arm_speed": "$low_speed",
        "implement": "$mid_bucket",
    },
    {
        "name": "lower 3",
        "duration": 3.8,
        "arm": "$bottom",
        "arm_speed": 0.25,
        "implement": "$mid_bucket",
    },
    {
        "name": "high-speed mid-angle: lift",
        "duration": 3.8,
        "arm": "$top",
        "arm_speed": "$high_speed",
        "implement": "$mid_bucket",
    },
]
"""``--quick``: the same four lifts at the same speeds and bucket angles over 0.7 rad of arm
angle instead of 1.15 rad (42.5 s instead of 66 s)."""

HOLD_S = 3.0
CAL_LEAD_S = 2.0


def yung_run(s: Settings, payload: float, off: tuple[str, ...] = ()) -> Run:
    if s.quick:
        ov: dict[str, Any] = {"phases": QUICK_PHASES, "bottom": QUICK_SPAN[0], "top": QUICK_SPAN[1]}
        dur = sum(p["duration"] for p in QUICK_PHASES) + 2.0
    else:
        ov = {}
        dur = 63.0 + HOLD_S
    return Run.make(
        "yung2016",
        payload,
        seed=s.seed,
        duration=dur,
        overrides=ov,
        effects_off=off,
        machine=s.machine,
        twin=s.twin,
        losses=s.losses,
    )


def all_runs(s: Settings) -> list[Run]:
    return [yung_run(s, m, off) for _, _, off in VARIANTS for m in PAYLOADS]


def lift_window(log: Log, cond: int) -> tuple[float, float]:
    """(start, end) [s] of the scenario phase that lifts under ``cond``."""
    prefix = CONDITIONS[cond][0]
    for p in phase_windows(log, ": lift"):
        if str(p["name"]).startswith(prefix):
            return float(p["t_start"]), float(p["t_end"])
    raise KeyError(f"no lift phase for condition {cond} in the log")


def condition_slice(log: Log, cond: int, lead: float = CAL_LEAD_S) -> Log:
    """The log from ``lead`` seconds before the lift of ``cond`` to the next lift (or the end)."""
    a, _ = lift_window(log, cond)
    later = [float(p["t_start"]) for p in phase_windows(log, ": lift") if float(p["t_start"]) > a]
    b = min(later) - lead if later else math.inf
    t = log.df["t"].to_numpy(float)
    sel = (t >= a - lead) & (t < b)
    return Log(df=log.df.loc[sel].reset_index(drop=True), metadata=dict(log.metadata))


def calibrate_yung(cache: LogCache, s: Settings, off: tuple[str, ...] = ()) -> dict[str, Any]:
    """The paper's calibrations (module docstring)."""
    lg0 = cache.get(yung_run(s, 0.0, off))
    lgf = cache.get(yung_run(s, FULL_SCALE, off))
    c0, cf = condition_slice(lg0, CAL_CONDITION), condition_slice(lgf, CAL_CONDITION)
    interp = make_estimator("interpolation", s.machine, preset="kyrtsos1990").calibrate(
        [c0, cf], [0.0, FULL_SCALE]
    )
    static = make_estimator("static", s.machine, preset="yung2016").calibrate([cf], [FULL_SCALE])
    return {"static": static, "interpolation": interp}


def lift_values(est: PayloadEstimator, log: Log) -> dict[int, float | None]:
    """Per condition, the value the estimator emits at the end of that lift (None: the lift
    did not count)."""
    o = est.estimate(log)
    end = o["lift_end"].to_numpy(bool)
    te = o["t"].to_numpy(float)[end]
    ve = o["payload_mass"].to_numpy(float)[end]
    out: dict[int, float | None] = {}
    for c in CONDITIONS:
        a, b = lift_window(log, c)
        hits = [float(v) for t, v in zip(te, ve, strict=True) if a <= t <= b + 2.0]
        out[c] = hits[0] if hits else None
    return out


def lift_table(
    cache: LogCache, s: Settings, ests: dict[str, Any], off: tuple[str, ...] = ()
) -> dict[str, dict[tuple[float, int], float | None]]:
    """Per method, the value each lift emits: (payload, condition) → kg (None: the lift did
    not count), over every payload's ``yung2016`` run."""
    vals: dict[str, dict[tuple[float, int], float | None]] = {meth: {} for meth in METHODS}
    for m in PAYLOADS:
        lg = cache.get(yung_run(s, m, off))
        for meth in METHODS:
            for c, v in lift_values(ests[meth], lg).items():
                vals[meth][(m, c)] = v
    return vals


def fs_error(value: float | None, payload: float) -> float | None:
    """Signed full-scale error 100·(M̂ − M)/M_fs [%]."""
    return None if value is None else 100.0 * (value - payload) / FULL_SCALE


def summary(vals: dict[tuple[float, int], float | None]) -> dict[str, float | None]:
    """Max and mean |full-scale error| overall and per speed / bucket angle group."""

    def agg(conds: tuple[int, ...], f: Any) -> float | None:
        e = [
            abs(x)
            for (m, c), v in vals.items()
            if c in conds
            for x in [fs_error(v, m)]
            if x is not None
        ]
        return f(e) if e else None

    mean = lambda e: float(np.mean(e))  # noqa: E731
    missing = sum(1 for v in vals.values() if v is None)
    return {
        "max": agg((1, 2, 3, 4), max),
        "mean": agg((1, 2, 3, 4), mean),
        "low_speed": agg((1, 2), max),
        "high_speed": agg((3, 4), max),
        "max_angle": agg((1, 3), max),
        "mid_angle": agg((2, 4), max),
        "missing": float(missing),
    }


def run(cache: LogCache, s: Settings, out: Path | None = None) -> Result:
    res = Result("yung2016", s)
    cache.prefetch(all_runs(s))
    machine = load_machine(s.machine)
    vals: dict[str, dict[str, dict[tuple[float, int], float | None]]] = {}
    cog: dict[str, dict[str, float]] = {}
    for key, _, off in VARIANTS:
        ests = calibrate_yung(cache, s, off)
        vals[key] = lift_table(cache, s, ests, off)
        st = ests["static"]
        cog[key] = {
            "r3": st.r3_,
            "alpha3": st.alpha3_,
            "dx": st.cog_shift_[0],
            "dz": st.cog_shift_[1],
            "fit_rms": st.fit_rms_,
        }
    paper = {
        "static": {k: v[0] for k, v in PAPER_T1.items()},
        "interpolation": {k: v[1] for k, v in PAPER_T1.items()},
    }

    # --- Table B1: Table 1 --------------------------------------------------------------------
    cols: list[tuple[str, str]] = [
        ("payload [kg]", ".0f"),
        ("condition", ""),
        ("paper: proposed [kg]", ".1f"),
        ("paper: lin. interp. [kg]", ".1f"),
    ]
    short = {
        "realistic": "twin",
        "no_damping": "twin w/o C_HC",
        "no_dissipation": "twin w/o dissipation",
    }
    for key, _, _ in VARIANTS:
        cols += [(f"{short[key]}: static [kg]", ".1f"), (f"{short[key]}: interp. [kg]", ".1f")]
    b1 = Table(
        "B1",
        "Estimated payloads under the four conditions (Yung et al. 2016 Table 1): "
        "the proposed (static) method against linear interpolation",
        cols,
        labels=2,
    )
    for m in PAYLOADS:
        for c in CONDITIONS:
            row: list[Any] = [m, CONDITIONS[c][1], *PAPER_T1[(m, c)]]
            for key, _, _ in VARIANTS:
                row += [vals[key]["static"][(m, c)], vals[key]["interpolation"][(m, c)]]
            b1.add(*row)
    b1.notes.append(
        "Calibration as the paper: condition 4 only; interpolation on 0 and "
        "1016 kg, the proposed method on 1016 kg. Twin payloads are the load in the "
        "bucket (the bucket is part of the machine); the paper's include the bucket "
        "(292 kg = the empty bucket). '—': the lift did not count."
    )
    res.tables.append(b1)

    # --- Table B2: Fig. 4 summary -------------------------------------------------------------
    b2 = Table(
        "B2",
        "Full-scale error |M̂ − M_pl| / 1016 kg (Yung et al. 2016 Fig. 4): maximum "
        "over all payloads and conditions, and where it arises",
        [
            ("source", ""),
            ("method", ""),
            ("max [%]", ".2f"),
            ("mean [%]", ".2f"),
            ("max, low speed (1, 2) [%]", ".2f"),
            ("max, high speed (3, 4) [%]", ".2f"),
            ("max, max. bucket angle (1, 3) [%]", ".2f"),
            ("max, mid bucket angle (2, 4) [%]", ".2f"),
        ],
        labels=2,
    )
    sums: dict[str, dict[str, dict[str, float | None]]] = {"paper": {}}
    for meth in METHODS:
        sm = summary(dict(paper[meth]))
        sums["paper"][meth] = sm
        b2.add(
            "paper (Table 1)",
            METHOD_LABEL[meth],
            sm["max"],
            sm["mean"],
            sm["low_speed"],
            sm["high_speed"],
            sm["max_angle"],
            sm["mid_angle"],
        )
    for key, label, _ in VARIANTS:
        sums[key] = {}
        for meth in METHODS:
            sm = summary(vals[key][meth])
            sums[key][meth] = sm
            b2.add(
                label,
                METHOD_LABEL[meth],
                sm["max"],
                sm["mean"],
                sm["low_speed"],
                sm["high_speed"],
                sm["max_angle"],
                sm["mid_angle"],
            )
    b2.notes.append(
        "The paper's text rounds its maxima to 5 % (proposed) and 10 % (linear interpolation)."
    )
    res.tables.append(b2)

    # --- Table B3: the boom COG calibration ---------------------------------------------------
    arm = machine.spec.loader.arm
    b3 = Table(
        "B3",
        "Boom (arm) COG calibrated by the proposed method from the 1016 kg "
        "condition-4 lift (Yung et al. 2016 Fig. 3)",
        [
            ("twin", ""),
            ("r3 [m]", ".3f"),
            ("α3 [rad]", ".3f"),
            ("shift along the arm chord [cm]", ".1f"),
            ("shift normal to the chord [cm]", ".1f"),
            ("fit residual [kN·m RMS]", ".2f"),
        ],
    )
    b3.add("machine file (nominal)", arm.r, arm.alpha, 0.0, 0.0, None)
    for key, label, _ in VARIANTS:
        g = cog[key]
        b3.add(label, g["r3"], g["alpha3"], 100 * g["dx"], 100 * g["dz"], g["fit_rms"] / 1e3)
    b3.notes.append(
        "Yung et al. report discrepancies from the CAD COG of −35…+20 cm "
        "horizontally and −16…+2 cm vertically (world frame) over all their "
        "calibration conditions."
    )
    res.tables.append(b3)

    res.data = {
        "values": {
            key: {meth: {f"{m:g}/{c}": v for (m, c), v in d.items()} for meth, d in vm.items()}
            for key, vm in vals.items()
        },
        "summary": sums,
        "cog": cog,
        "full_scale": FULL_SCALE,
        "variants": {key: {"label": label, "off": list(off)} for key, label, off in VARIANTS},
    }
    res.data["_vals"] = vals  # for the crossover and the docs (not written to JSON)
    if out is not None:
        panels = [
            (
                f"{label}",
                {
                    meth: {k: v for k, v in vals[key][meth].items() if v is not None}
                    for meth in METHODS
                },
            )
            for key, label, _ in VARIANTS
        ]
        res.figures["fig4"] = figures.fig4(
            panels, paper, PAYLOADS, FULL_SCALE, out / "yung2016_fig4.png"
        )
    return res.finish()
