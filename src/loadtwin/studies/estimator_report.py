"""Tables of the estimators' accuracy, computed (never written by hand).

``python -m loadtwin.studies.estimator_report [--source twin|synthetic] [--seed N] [--cache DIR]``
prints, as Markdown:

1. **Damping compensation** (the 2025 paper's §4.2 claim): ``dynamic`` at 475 kg without and
   with compensation (paper: Ē_MvRMS 12.8 % → 2.9 %), each calibration variant.
2. **Beyond the paper**: each option of ``dynamic`` switched on alone over the paper's
   method, then all together, and what each buys.
3. **Payloads** (the paper's Table 2): 0, 100, 200, 475 kg.
4. **Methods** (Yung et al. 2016's comparison): interpolation, static, dynamic on lifts of
   0, 292, 392, 1016 kg, full-scale error.
5. **Work cycles** (section ``work-cycles``): ``dynamic`` (paper's method; all options) on
   ``work-cycle`` runs of 0, 500, 1000, 1500 kg, never calibrated on them, judged against the
   per-sample truth while the payload is in the bucket (:func:`loaded_figures`), full scale
   1500 kg, against the goal "full-scale error within 1 % of 1500 kg" (0 kg judged in kg:
   mean |error| ≤ 15 kg).

Logs come from the twin (``loadtwin.twin.simulate``; all runs of one machine share ``seed``,
which fixes the machine as built) or, with ``--source synthetic``, from
:mod:`~loadtwin.estimation.synthetic` (the estimator's own model: a plumbing check, not an
accuracy claim). :func:`build_report` returns the rows for ``loadtwin reproduce``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from loadtwin.estimation import make_estimator
from loadtwin.estimation.check import rated_payload
from loadtwin.estimation.metrics import evaluate, table
from loadtwin.estimation.presets import ALL_OPTIONS, CARRY, PAPER
from loadtwin.estimation.synthetic import synthetic_log
from loadtwin.io.logs import Log, read_log
from loadtwin.machine import load_machine
from loadtwin.studies.reproduce.data import Run
from loadtwin.twin.simulate import simulate
from loadtwin.twin.variants import TWINS, twin_machine

LogSource = Callable[[str, float], Log]
"""(scenario, payload [kg]) → log."""

FILLS_ITSELF = frozenset({"work-cycle", "work-cycle-slope-pitch", "work-cycle-slope-roll"})
"""Scenarios that :func:`twin_source` runs as written (fill at the start, dump at the end)."""


def twin_source(
    seed: int = 0, cache: str | Path | None = None, machine: str = "reference", twin: str = "fitted"
) -> LogSource:
    """Logs from the named ``twin`` (:mod:`loadtwin.twin.variants`), cached as Parquet in
    ``cache`` (if given). A run with a payload
    starts loaded (the scenario's ``start_loaded``), so that its known payload is in the
    implement from the first sample; except the scenarios in ``FILLS_ITSELF`` (work cycles),
    which fill and dump as written (the truth then varies per sample)."""

    memo: dict[tuple[str, float], Log] = {}
    sim_machine = twin_machine(load_machine(machine), twin)

    def get(scenario: str, payload: float) -> Log:
        key = (scenario, payload)
        if key in memo:
            return memo[key]
        ov = {"start_loaded": True} if payload > 0 and scenario not in FILLS_ITSELF else None
        p = (
            None
            if cache is None
            else Path(cache) / _cache_name(scenario, payload, seed, machine, ov, twin)
        )
        if p is not None and p.exists():
            lg = read_log(p)
        else:
            if p is not None:
                p.parent.mkdir(parents=True, exist_ok=True)
            res = simulate(scenario, sim_machine, payload=payload, seed=seed, out=p, overrides=ov)
            lg = read_log(p) if p is not None else Log(df=res.df, metadata=res.metadata)
        memo[key] = lg
        return lg

    return get


def _cache_name(
    scenario: str,
    payload: float,
    seed: int,
    machine: str,
    overrides: dict[str, Any] | None,
    twin: str = "fitted",
) -> str:
    """File name of a cached twin log: the key of :class:`loadtwin.studies.reproduce.data.Run` (the
    machine file's content, the resolved scenario, payload, seed, the twin's code and the
    package version), so that a changed twin or machine never reuses a log."""

    if overrides is None and payload > 0:  # a work cycle fills itself: Run would start loaded
        overrides = {"start_loaded": False}
    return Run.make(
        scenario, payload, seed=seed, overrides=overrides, machine=machine, twin=twin
    ).filename()


def same_machine(logs: Sequence[Log], names: Sequence[str]) -> None:
    """Refuse logs of different machines as built (their ``machine_as_built_hash`` metadata):
    calibrating on one tractor and testing on another measures the difference between them.

    Raises:
        ValueError: naming the logs and their hashes.
    """
    seen = {n: lg.metadata.get("machine_as_built_hash") for n, lg in zip(names, logs, strict=True)}
    known = {h for h in seen.values() if h}
    if len(known) > 1:
        raise ValueError(
            "logs of different machines as built: "
            + ", ".join(f"{n} ({h})" for n, h in seen.items())
        )


def synthetic_source(seed: int = 0) -> LogSource:
    """Synthetic logs: ``calibration`` → random excitation, ``yung2016`` → lifts at two
    speeds, anything else → random excitation of another seed."""

    memo: dict[tuple[str, float], Log] = {}

    def get(scenario: str, payload: float) -> Log:
        if (scenario, payload) not in memo:
            memo[(scenario, payload)] = make(scenario, payload)
        return memo[(scenario, payload)]

    def make(scenario: str, payload: float) -> Log:
        salt = {"calibration": 1, "tuerlinckx2025": 2, "yung2016": 3}.get(scenario, 4)
        if scenario == "yung2016":
            return synthetic_log(
                duration=80,
                payload=payload,
                seed=100 * salt + int(payload),
                machine_seed=seed,
                motion="lifts",
            )
        return synthetic_log(
            duration=60 if scenario != "calibration" else 120,
            payload=payload,
            seed=100 * salt + int(payload),
            machine_seed=seed,
        )

    return get


@dataclass
class Case:
    """One row: an estimator configuration, its calibration logs and its test log.

    ``calibration`` entries are ``(scenario, payload)`` or ``(scenario, payload, phase)``: the
    latter calibrates on that phase of the run only (from the start of the phase before it,
    so that the filters have settled), e.g. Yung et al.'s single calibration lift.
    """

    label: str
    method: str
    settings: dict[str, Any]
    calibration: Sequence[tuple[Any, ...]]
    test: tuple[str, float]
    note: str = ""
    judge: str = "all"
    """``"all"``: every sample of the test log; ``"loaded"``: only while the payload is in the
    bucket (:func:`loaded_figures`)."""
    result: dict[str, Any] = field(default_factory=dict)


YUNG_CAL_PHASE = "high-speed mid-angle: lift"
"""Yung et al. calibrate at high speed and mid bucket angle."""


def _phase_slice(lg: Log, phase: str) -> Log:
    phases = lg.metadata.get("phases") or []
    names = [p["name"] for p in phases]
    if phase not in names:
        return lg
    k = names.index(phase)
    t0 = phases[max(k - 1, 0)]["t_start"]
    t1 = phases[k]["t_end"]
    t = lg.df["t"]
    return Log(
        df=lg.df.loc[(t >= t0) & (t <= t1)].reset_index(drop=True),
        metadata=lg.metadata,
        path=lg.path,
    )


def _lift_phases(lg: Log) -> list[dict[str, Any]]:
    return [p for p in lg.metadata.get("phases") or [] if p["name"].endswith(": lift")]


PAPER_PRESET = {"dynamic": "tuerlinckx2025", "static": "yung2016", "interpolation": "kyrtsos1990"}
"""Each case's settings apply over its method's paper preset (the sections compare options
with the papers' methods)."""


def damping_cases() -> list[Case]:
    cal0 = ("calibration", 0.0)
    cal475 = ("calibration", 475.0)
    test = ("tuerlinckx2025", 475.0)
    return [
        Case(
            "no compensation (paper's initial model)", "dynamic", {"damping": "none"}, [cal0], test
        ),
        Case("C_HC vs ideal torque (paper §3.1)", "dynamic", dict(PAPER), [cal0, cal475], test),
        Case(
            "π and C_HC by LS, known-payload log alone",
            "dynamic",
            {"damping": "ls"},
            [cal475],
            test,
        ),
        Case("π and C_HC by LS, no-payload log alone", "dynamic", {"damping": "ls"}, [cal0], test),
    ]


def option_cases() -> list[Case]:
    cal0 = ("calibration", 0.0)
    cal475 = ("calibration", 475.0)
    test = ("tuerlinckx2025", 475.0)
    base = dict(PAPER)
    rows = [Case("paper's method (baseline)", "dynamic", base, [cal0, cal475], test)]
    opts: list[tuple[str, dict[str, Any], list[tuple[str, float]]]] = [
        (
            "+ friction: π, viscous, Coulomb, line loss by one LS (no-payload log alone)",
            {"damping": "ls", "friction": "full"},
            [cal0],
        ),
        ("+ same with tanh Coulomb", {"damping": "ls", "friction": "full_tanh"}, [cal0]),
        ("+ latency alignment from the machine file", {"latency": "machine"}, [cal0, cal475]),
        ("+ latency identified from the calibration log", {"latency": "identify"}, [cal0, cal475]),
        (
            "+ payload at the machine file's payload point",
            {"payload_point": "nominal"},
            [cal0, cal475],
        ),
        (
            "+ payload COG estimated from the implement row",
            {"payload_point": "estimate"},
            [cal0, cal475],
        ),
        ("+ acceleration gate 0.3 rad/s²", {"accel_gate": 0.3}, [cal0, cal475]),
        ("+ moving median beside mean and RMS", {"median": True}, [cal0, cal475]),
    ]
    for label, s, cal in opts:
        rows.append(Case(label, "dynamic", {**base, **s}, cal, test))
    rows.append(
        Case(
            "all options (LS full friction, identified latency, nominal point, median)",
            "dynamic",
            dict(ALL_OPTIONS),
            [cal0],
            test,
        )
    )
    rows.append(
        Case(
            "all options, calibrated on calibration + yung2016 steady lifts (0 kg)",
            "dynamic",
            dict(ALL_OPTIONS),
            [cal0, ("yung2016", 0.0)],
            test,
        )
    )
    carry0, carry1000 = ("calibration-carry", 0.0), ("calibration-carry", 1000.0)
    rows.append(
        Case(
            "all options, calibrated on calibration-carry (0 kg)",
            "dynamic",
            dict(ALL_OPTIONS),
            [carry0],
            test,
        )
    )
    rows.append(
        Case(
            "all options + seal friction + η identified, calibration-carry 0 + 1000 kg",
            "dynamic",
            dict(CARRY),
            [carry0, carry1000],
            test,
        )
    )
    return rows


def payload_cases(settings: dict[str, Any] | None = None) -> list[Case]:
    s = dict(PAPER) if settings is None else settings
    cal = (
        [("calibration", 0.0), ("calibration", 475.0)]
        if s.get("damping") == "ideal"
        else [("calibration", 0.0)]
    )
    return [
        Case(f"{m:g} kg", "dynamic", dict(s), cal, ("tuerlinckx2025", m))
        for m in (0.0, 100.0, 200.0, 475.0)
    ]


def method_cases() -> list[Case]:
    out = []
    ph = YUNG_CAL_PHASE
    for m in (0.0, 292.0, 392.0, 1016.0):
        test = ("yung2016", m)
        out += [
            Case(
                f"interpolation, {m:g} kg",
                "interpolation",
                {},
                [("yung2016", 0.0, ph), ("yung2016", 1016.0, ph)],
                test,
            ),
            Case(f"static, {m:g} kg", "static", {}, [("yung2016", 1016.0, ph)], test),
            Case(
                f"dynamic (paper), {m:g} kg",
                "dynamic",
                dict(PAPER),
                [("calibration", 0.0), ("calibration", 475.0)],
                test,
            ),
            Case(
                f"dynamic (all options), {m:g} kg",
                "dynamic",
                dict(ALL_OPTIONS),
                [("calibration", 0.0)],
                test,
            ),
        ]
    return out


WORK_CYCLE_FULL_SCALE = 1500.0
"""M_fs of the work-cycle section [kg]: the goal's "1 % of 1500 kg"."""

GOAL_FS_PERCENT = 1.0
"""The goal: full-scale error within 1 % (at 0 kg: mean |error| ≤ 1 % of M_fs, in kg)."""


def work_cycle_cases() -> list[Case]:
    """``dynamic`` on ``work-cycle`` runs, the paper's method (calibrated on ``calibration``
    0 + 475 kg), all options (``calibration`` 0 kg alone, as in the other sections) and
    :data:`CARRY` (``calibration-carry`` 0 + 1000 kg: steady lifts at the carry pose, the
    pressure-dependent seal friction, η_P identified); the work-cycle logs are never used for
    calibration."""
    cal_paper = [("calibration", 0.0), ("calibration", 475.0)]
    cal_all = [("calibration", 0.0)]
    cal_carry = [("calibration-carry", 0.0), ("calibration-carry", 1000.0)]
    out = []
    for label, s, cal in (
        ("paper", PAPER, cal_paper),
        ("all options", ALL_OPTIONS, cal_all),
        ("all options, carry calibration 0 kg", ALL_OPTIONS, cal_carry[:1]),
        ("carry calibration, seal friction, η identified", CARRY, cal_carry),
    ):
        for m in (0.0, 500.0, 1000.0, 1500.0):
            out.append(
                Case(
                    f"{label}, {m:g} kg", "dynamic", dict(s), cal, ("work-cycle", m), judge="loaded"
                )
            )
    return out


def _phase_times(lg: Log) -> dict[str, tuple[float, float]]:
    return {
        p["name"]: (float(p["t_start"]), float(p["t_end"])) for p in lg.metadata.get("phases") or []
    }


def loaded_figures(
    out: Any, test: Log, window_s: float, full_scale: float, delay: float = 0.0
) -> dict[str, Any]:
    """Figures of a work cycle, judged only while the payload is in the bucket.

    ``evaluate`` compares sample by sample with a per-sample truth, and would count the moving
    window's lag across the fill and the dump (and the empty approach and return) as error; so:

    * the loaded part L runs from the end of the ``fill`` phase plus the estimator's filter
      delay ``delay`` [s] (its output until then still describes the filling) to the start of
      the ``dump`` phase (from the phase metadata; without phases: the samples of positive
      truth, or the whole log);
    * the point estimate M̂ is judged over L (``evaluate`` on L's samples);
    * a window statistic (M̂_MvRMS, M̂_MvMean, M̂_MvMedian; causal, ``window_s`` long) is
      judged over the samples of L whose whole window lies after the payload entered (the
      start of ``fill`` + ``window_s`` + ``delay``), i.e. windows holding only estimates made
      after the payload was in the bucket.

    The estimate itself is run on the whole log (causal, as online). Returns ``evaluate``'s
    figures over L (M̂) and, from the window part, ``payload_{mvrms,mvmean}_mean``,
    ``abs_error_{..}_kg``, ``fs_error_{..}_percent`` (100·mean|M̂_Mv − M|/M_fs),
    ``max_fs_error_{..}_percent`` and ``goal_{..}`` / ``max_goal_{..}`` ("yes"/"no": the mean,
    resp. every sample, within ``GOAL_FS_PERCENT``; at 0 kg the mean in kg), plus the judged
    spans ``loaded_s`` / ``window_part_s`` [s].
    """
    t = out["t"].to_numpy(dtype=float)
    tr = test.df["true_payload_mass"].to_numpy(dtype=float)
    ph = _phase_times(test)
    if "fill" in ph and "dump" in ph:
        a, b = ph["fill"][1] + delay, ph["dump"][0]
        w0 = max(a, ph["fill"][0] + window_s + delay)
        loaded = (t >= a) & (t <= b)
        win = (t >= w0) & (t <= b)
    else:
        pos = tr > 0
        loaded = pos if pos.any() else np.ones(t.size, dtype=bool)
        win = loaded & (t >= t[loaded][0] + window_s)
    res = evaluate(out.loc[loaded].reset_index(drop=True), tr[loaded], full_scale=full_scale)
    res["loaded_s"] = float(t[loaded][-1] - t[loaded][0]) if loaded.any() else 0.0
    res["window_part_s"] = float(t[win][-1] - t[win][0]) if win.any() else 0.0
    truth = float(np.mean(tr[loaded])) if loaded.any() else float("nan")
    for key in ("mvrms", "mvmean", "mvmedian"):
        col = f"payload_mass_{key}"
        for k in (f"payload_{key}_mean", f"abs_error_{key}_kg", f"E_{key}_percent"):
            res[k] = None
        if col not in out.columns:
            continue
        v = out[col].to_numpy(dtype=float)
        ok = win & np.isfinite(v)
        if not ok.any():
            continue
        e = np.abs(v[ok] - tr[ok])
        res[f"payload_{key}_mean"] = float(np.mean(v[ok]))
        res[f"abs_error_{key}_kg"] = float(np.mean(e))
        res[f"E_{key}_percent"] = float(np.mean(100.0 * e / tr[ok])) if (tr[ok] > 0).all() else None
        fs = 100.0 * e / full_scale
        res[f"fs_error_{key}_percent"] = float(np.mean(fs))
        res[f"max_fs_error_{key}_percent"] = float(np.max(fs))
        if truth > 0:  # full-scale error in percent
            met = res[f"fs_error_{key}_percent"] <= GOAL_FS_PERCENT
        else:  # 0 kg judged in kg
            met = res[f"abs_error_{key}_kg"] <= GOAL_FS_PERCENT / 100.0 * full_scale
        res[f"goal_{key}"] = "yes" if met else "no"
        res[f"max_goal_{key}"] = (
            "yes" if res[f"max_fs_error_{key}_percent"] <= (GOAL_FS_PERCENT) else "no"
        )
    return res


def run_case(
    case: Case, source: LogSource, machine: str = "reference", full_scale: float | None = None
) -> dict[str, Any]:
    """Calibrate, estimate, evaluate one case (fills ``case.result``)."""
    t0 = time.perf_counter()
    est = make_estimator(
        case.method, machine, preset=PAPER_PRESET.get(case.method), **case.settings
    )
    logs = []
    for entry in case.calibration:
        lg = source(entry[0], entry[1])
        logs.append(_phase_slice(lg, entry[2]) if len(entry) > 2 else lg)
    test = source(*case.test)
    same_machine(
        [*logs, test],
        [f"{e[0]} {e[1]:g} kg" for e in case.calibration]
        + [f"{case.test[0]} {case.test[1]:g} kg (test)"],
    )
    est.calibrate(logs, [float(e[1]) for e in case.calibration])
    out = est.estimate(test)
    if case.judge == "loaded":
        res = loaded_figures(
            out,
            test,
            float(est.window_s),
            full_scale if full_scale is not None else WORK_CYCLE_FULL_SCALE,
            delay=float(getattr(est, "filter_delay", 0.0) or 0.0),
        )
    else:
        res = evaluate(out, test.df["true_payload_mass"].to_numpy(float), full_scale=full_scale)
    lifts = _lift_phases(test) if case.judge == "all" else []
    if lifts:  # one value per lift phase: the lift's emitted value, or the dynamic mean
        vals = []
        t = out["t"].to_numpy()
        for p in lifts:
            inside = (t >= p["t_start"]) & (t <= p["t_end"] + 2.0)
            if "lift_end" in out.columns:
                e = out["lift_end"].to_numpy() & inside
                v = float(out["payload_mass"].to_numpy()[e][0]) if e.any() else float("nan")
            else:
                sel = inside & (t <= p["t_end"]) & out["valid"].to_numpy()
                v = float(out["payload_mass"].to_numpy()[sel].mean()) if sel.any() else float("nan")
            vals.append(v)
        truth = float(test.df["true_payload_mass"].iloc[-1])
        res["lift_values"] = ", ".join("—" if v != v else f"{v:.0f}" for v in vals)
        fs = full_scale or max(truth, 1.0)
        errs = [abs(v - truth) / fs * 100 for v in vals if v == v]
        res["max_lift_fs_error_percent"] = max(errs) if errs else None
    res["label"] = case.label
    res["seconds"] = time.perf_counter() - t0
    case.result = res
    return res


COLUMNS = [
    ("label", "configuration", ""),
    ("payload_mean", "M̄ [kg]", ".1f"),
    ("E_percent", "Ē [%]", ".2f"),
    ("payload_mvrms_mean", "M̄_MvRMS [kg]", ".1f"),
    ("E_mvrms_percent", "Ē_MvRMS [%]", ".2f"),
    ("E_mvmean_percent", "Ē_MvMean [%]", ".2f"),
    ("E_mvmedian_percent", "Ē_MvMedian [%]", ".2f"),
    ("abs_error_kg", "mean abs err [kg]", ".1f"),
    ("valid_fraction", "valid", ".3f"),
    ("within_2sigma", "|err|≤2σ", ".2f"),
]

WORK_CYCLE_COLUMNS = [
    ("label", "estimator, payload", ""),
    ("payload_mvrms_mean", "M̄_MvRMS [kg]", ".1f"),
    ("payload_mvmean_mean", "M̄_MvMean [kg]", ".1f"),
    ("abs_error_mvrms_kg", "mean abs err MvRMS [kg]", ".1f"),
    ("abs_error_mvmean_kg", "mean abs err MvMean [kg]", ".1f"),
    ("fs_error_mvrms_percent", "FS err MvRMS [%]", ".2f"),
    ("fs_error_mvmean_percent", "FS err MvMean [%]", ".2f"),
    ("max_fs_error_mvrms_percent", "max FS err MvRMS [%]", ".2f"),
    ("max_fs_error_mvmean_percent", "max FS err MvMean [%]", ".2f"),
    ("full_scale_error_percent", "FS err of M̂ [%]", ".2f"),
    ("goal_mvmean", "1 % goal, MvMean mean", ""),
    ("max_goal_mvmean", "1 % goal, MvMean max", ""),
]


def build_report(
    source: LogSource,
    sections: Sequence[str] = ("damping", "options", "payloads", "methods", "work-cycles"),
    machine: str = "reference",
    progress: bool = False,
) -> dict[str, list[Case]]:
    """Run every case of the asked sections."""
    makers = {
        "damping": damping_cases,
        "options": option_cases,
        "payloads": payload_cases,
        "methods": method_cases,
        "work-cycles": work_cycle_cases,
    }
    out: dict[str, list[Case]] = {}
    for sec in sections:
        cases = makers[sec]()
        for c in cases:
            if progress:
                print(f"  {sec}: {c.label} ...", file=sys.stderr, flush=True)
            try:
                fs = {"methods": 1016.0, "work-cycles": WORK_CYCLE_FULL_SCALE}.get(sec)
                run_case(c, source, machine, full_scale=fs)
            except Exception as exc:  # a failing row is reported, not fatal
                c.result = {"label": c.label + f" — FAILED: {type(exc).__name__}: {exc}"}
        out[sec] = cases
    return out


def format_report(rep: dict[str, list[Case]], source_name: str) -> str:
    """The report as Markdown."""
    parts = [f"# Payload estimators: accuracy on {source_name} logs", ""]
    titles = {
        "damping": "## 1. Damping compensation, dynamic at 475 kg (tuerlinckx2025 scenario)\n\n"
        "Paper: Ē 16.1 % → 5.9 %, Ē_MvRMS 12.8 % → 2.9 %.",
        "options": "## 2. Beyond the paper: options of dynamic, 475 kg",
        "payloads": "## 3. Payloads (paper's Table 2), paper's method",
        "methods": "## 4. Methods on Yung et al.'s lifts (yung2016 scenario), full scale "
        "1016 kg\n\nLift methods calibrated on the high-speed mid-angle lift (as Yung "
        "et al.); dynamic on the calibration scenario. Yung et al.: proposed ≤ 5 %, "
        "interpolation ≤ 10 % (real machine).",
        "work-cycles": "## 5. Work cycles (work-cycle scenario), full scale 1500 kg\n\n"
        "dynamic, never calibrated on work cycles (paper: calibration 0 + 475 kg;"
        " all options: calibration 0 kg; carry: calibration-carry 0 + 1000 kg). "
        "Judged while the payload is in the "
        "bucket (end of fill + the filter delay → start of dump): M̂ over that "
        "part, the 10 s window statistics where the whole window is loaded "
        "(start of fill + 10 s + the filter delay → start of dump). "
        "FS err = 100·mean|M̂ − M|/1500. Goal: FS err "
        "within 1 % (0 kg judged in kg: mean abs err ≤ 15 kg); 'max' asks it of "
        "every judged sample.",
    }
    for sec, cases in rep.items():
        parts += [titles.get(sec, sec), ""]
        rows = [c.result for c in cases]
        cols = list(COLUMNS)
        if sec == "work-cycles":
            cols = list(WORK_CYCLE_COLUMNS)
        if sec == "methods":
            cols = [
                ("label", "configuration", ""),
                ("lift_values", "per lift: low/max, high/max, low/mid, high/mid [kg]", ""),
                ("max_lift_fs_error_percent", "max full-scale err of a lift [%]", ".2f"),
                ("full_scale_error_percent", "per-sample full-scale err [%]", ".2f"),
            ]
        parts += [table(rows, cols), ""]
        if sec == "damping" and len(rows) >= 2:
            a, b = rows[0].get("E_mvrms_percent"), rows[1].get("E_mvrms_percent")
            if a and b:
                parts += [
                    f"Compensation (paper's way) lowers Ē_MvRMS {a / b:.1f}-fold "
                    f"({a:.2f} % → {b:.2f} %).",
                    "",
                ]
        if sec == "options" and rows:
            b = rows[0].get("E_mvrms_percent")
            lines = []
            for r in rows[1:]:
                e = r.get("E_mvrms_percent")
                if b is not None and e is not None:
                    extra = ""
                    med = r.get("E_mvmedian_percent")
                    if med is not None:
                        extra = f"; its moving median: {med:.2f} %"
                    lines.append(
                        f"- {r['label']}: Ē_MvRMS {b:.2f} % → {e:.2f} % "
                        f"({'better' if e < b else 'worse'} by {abs(b - e):.2f} "
                        f"points{extra})"
                    )
            parts += [*lines, ""]
    return "\n".join(parts)


ACCURACY_TWO_SIGMA = 0.90
"""A sample counts as validly estimated only while at least this fraction of the judged valid
samples' truths lie inside the estimate's own ±2σ (σ honest, not widened until all pass)."""


def accuracy_rows(
    machine: str = "reference",
    builds: Sequence[int] = (1, 2, 3),
    payloads: Sequence[float] | None = None,
    cache: str | Path | None = None,
    settings: dict[str, Any] | None = None,
    preset: str | None = None,
    known_fraction: float = 2.0 / 3.0,
    twin: str = "fitted",
) -> list[dict[str, Any]]:
    """The must-show accuracy table (on the named ``twin``, :mod:`loadtwin.twin.variants`;
    the estimators see only the nominal machine): per build (machine as built, its own
    sensors), the default ``dynamic`` calibrated on ``calibration-carry`` empty and with a
    known load of 2/3 of the rated payload, then ``estimate`` on ``work-cycle`` runs at each
    payload (default 0, 1/3, 2/3 and 1 × rated), never calibrated on.

    Judged samples: the whole work cycle except while the payload changes (the ``fill`` and
    ``dump``…``emptied`` phases, each plus the filter delay) and the estimator's start-up at the
    log's start (the state filter's settling time plus its delay: once per stream on a
    machine). Per row: ``valid`` (fraction of the judged samples with a valid estimate),
    ``in_2sigma`` (fraction of those whose truth lies within ±2σ), ``coverage`` (``valid`` if
    ``in_2sigma`` ≥ :data:`ACCURACY_TWO_SIGMA`, else 0), ``extrapolated`` (fraction of valid
    samples flagged so), ``abs_error_kg`` / ``abs_error_mvmean_kg`` (mean |M̂ − M| of the point
    estimate / the moving mean over the valid judged samples; the moving mean only where its
    whole window is judged), ``fs_percent`` (the same over the rated payload).
    """
    m = load_machine(machine)
    sim_machine = twin_machine(m, twin)
    twin_key = hashlib.sha256(
        json.dumps(sim_machine.twin.model_dump(mode="json"), sort_keys=True).encode()
    ).hexdigest()[:8]
    rated = rated_payload(m)
    known = round(known_fraction * rated, -1)
    pls = list(payloads) if payloads is not None else [0.0, rated / 3, 2 * rated / 3, rated]
    memo: dict[Any, Log] = {}

    def log(scenario: str, payload: float, seed: int, build: int, ov: Any = None) -> Log:
        key = (scenario, payload, seed, build)
        if key not in memo:
            p = None
            if cache is not None:
                p = Path(cache) / (
                    f"acc-{m.name}-{m.hash}-t{twin_key}-{scenario}-{payload:g}-s{seed}-b{build}"
                    ".parquet"
                )
            if p is not None and p.exists():
                memo[key] = read_log(p)
            else:
                if p is not None:
                    p.parent.mkdir(parents=True, exist_ok=True)
                res = simulate(
                    scenario,
                    sim_machine,
                    payload=payload,
                    seed=seed,
                    build_seed=build,
                    out=p,
                    overrides=ov,
                    progress=False,
                )
                memo[key] = read_log(p) if p is not None else Log(df=res.df, metadata=res.metadata)
        return memo[key]

    rows = []
    for b in builds:
        est = calibrate_build(m, b, known, log, preset=preset, settings=settings)
        for pl in pls:
            lg = log("work-cycle", float(pl), work_cycle_seed(b, float(pl), rated), b)
            rows.append(judge_work_cycle(est, lg, build=b, payload=float(pl), rated=rated))
    return rows


def work_cycle_seed(build: int, payload: float, rated: float) -> int:
    """The run seed of the accuracy table's work cycle at ``payload`` [kg] for ``build``: it
    follows the payload's place on the default grid (0, 1/3, 2/3, 1 × ``rated``), so that a
    subset of payloads reproduces those rows of the full table exactly."""
    return 100 * build + 10 + round(3.0 * payload / rated)


def calibrate_build(
    m: Any,
    build: int,
    known: float,
    log: Callable[..., Log],
    *,
    preset: str | None = None,
    settings: dict[str, Any] | None = None,
) -> Any:
    """The default ``dynamic`` calibrated on ``calibration-carry`` empty and with ``known`` [kg]
    for the machine as built ``build``; ``log(scenario, payload, seed, build, overrides)``
    gives the runs."""
    cal = [
        log("calibration-carry", 0.0, 100 * build + 1, build),
        log("calibration-carry", known, 100 * build + 3, build, {"start_loaded": True}),
    ]
    est = make_estimator("dynamic", m, preset=preset, **(settings or {}))
    est.calibrate(cal, [0.0, known])
    return est


def judge_work_cycle(
    est: Any, lg: Log, *, build: int, payload: float, rated: float
) -> dict[str, Any]:
    """One row of the accuracy table (:func:`accuracy_rows`): ``est`` over the work cycle
    ``lg`` with the payload ``payload`` [kg], judged as described there."""
    verdict = est.check().verdict
    out = est.estimate(lg)
    t = out["t"].to_numpy(float)
    tr = lg.df["true_payload_mass"].to_numpy(float)
    mm = out["payload_mass"].to_numpy(float)
    sg = out["payload_sigma"].to_numpy(float)
    mv = out["payload_mass_mvmean"].to_numpy(float)
    ph = _phase_times(lg)
    d = float(est.filter_delay)
    judged = np.ones(t.size, dtype=bool)
    spans = []
    if "fill" in ph:
        spans.append((ph["fill"][0], ph["fill"][1] + d))
    if "dump" in ph:
        end = ph["emptied"][1] if "emptied" in ph else ph["dump"][1]
        spans.append((ph["dump"][0], end + d))
    for a0, a1 in spans:
        judged &= ~((t >= a0) & (t <= a1))
    # the estimator's start-up (the state filter settling on the log's first samples;
    # once per stream on a machine, not once per cycle) is not part of the work cycle
    cfg = est._frontend().cfg
    startup = (cfg.settle + max(est.delays_.values())) * est.dt_ + d
    judged &= t >= t[0] + startup
    win_ok = judged.copy()  # the moving mean's whole window judged
    w = float(est.window_s)
    for a0, a1 in spans:
        win_ok &= ~((t >= a0) & (t <= a1 + w))
    v = out["valid"].to_numpy(bool) & judged & np.isfinite(mm)
    n = max(int(judged.sum()), 1)
    err = np.abs(mm - tr)
    inside = float(np.mean(err[v] <= 2.0 * sg[v])) if v.any() else 0.0
    vm = v & win_ok & np.isfinite(mv)
    r: dict[str, Any] = {
        "machine": est.machine.name,
        "build": build,
        "payload_kg": float(payload),
        "verdict": verdict,
        "valid": float(v.sum() / n),
        "in_2sigma": inside,
        "coverage": float(v.sum() / n) if inside >= ACCURACY_TWO_SIGMA else 0.0,
        "extrapolated": float(np.mean(out["extrapolated"].to_numpy(bool)[v]))
        if v.any() and "extrapolated" in out
        else 0.0,
        "abs_error_kg": float(np.mean(err[v])) if v.any() else None,
        "abs_error_mvmean_kg": float(np.mean(np.abs(mv - tr)[vm])) if vm.any() else None,
        "rated_kg": rated,
    }
    for k in ("abs_error_kg", "abs_error_mvmean_kg"):
        r[k.replace("abs_error", "fs").replace("_kg", "_percent")] = (
            None if r[k] is None else 100.0 * r[k] / rated
        )
    return r


def format_accuracy(rows: Sequence[dict[str, Any]]) -> str:
    """The accuracy table (Markdown) with its summary line per machine."""
    cols = [
        ("machine", "machine", "s"),
        ("build", "build", "d"),
        ("payload_kg", "payload [kg]", ".0f"),
        ("verdict", "calibration check", "s"),
        ("abs_error_kg", "mean abs err M̂ [kg]", ".1f"),
        ("fs_percent", "% of rated", ".2f"),
        ("abs_error_mvmean_kg", "mean abs err M̂_MvMean [kg]", ".1f"),
        ("fs_mvmean_percent", "% of rated", ".2f"),
        ("valid", "valid", ".3f"),
        ("in_2sigma", "truth in ±2σ", ".3f"),
        ("coverage", "coverage", ".3f"),
        ("extrapolated", "extrapolated", ".3f"),
    ]
    out = [table(list(rows), cols), ""]
    for name in sorted({r["machine"] for r in rows}):
        rs = [r for r in rows if r["machine"] == name]
        e = np.mean([r["fs_percent"] for r in rs if r["fs_percent"] is not None])
        emv = np.mean([r["fs_mvmean_percent"] for r in rs if r["fs_mvmean_percent"] is not None])
        cov = np.mean([r["coverage"] for r in rs])
        worst = max(
            (r for r in rs if r["fs_mvmean_percent"] is not None),
            key=lambda r: r["fs_mvmean_percent"],
        )
        low = min(rs, key=lambda r: r["coverage"])
        out.append(
            f"{name}: mean over builds and payloads: M̂ {e:.2f} % of rated, M̂_MvMean "
            f"{emv:.2f} % of rated (goal ≤ 1 %); coverage {100 * cov:.1f} % (goal ≥ 95 %). "
            f"Worst row of M̂_MvMean: {worst['fs_mvmean_percent']:.2f} % (build "
            f"{worst['build']}, {worst['payload_kg']:.0f} kg); lowest coverage: "
            f"{100 * low['coverage']:.1f} % (build {low['build']}, {low['payload_kg']:.0f} kg)."
        )
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m loadtwin.studies.estimator_report", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--source", choices=("twin", "synthetic"), default="twin")
    p.add_argument("--seed", type=int, default=0, help="machine-as-built seed of every run")
    p.add_argument("--cache", default=None, metavar="DIR", help="cache twin logs here")
    p.add_argument("--sections", default="damping,options,payloads,methods,work-cycles")
    p.add_argument(
        "--machine",
        default=None,
        help="machine (built-in name or file); --accuracy: a comma-separated list "
        "(default: both built-in machines, reference,compact)",
    )
    p.add_argument(
        "--accuracy",
        action="store_true",
        help="only the accuracy table of the default calibration on work cycles "
        "(issue 14's must-show)",
    )
    p.add_argument("--builds", default="1,2,3", help="build seeds of the accuracy table")
    p.add_argument(
        "--payloads", default=None, help="payloads [kg] of the accuracy table (default 0..rated)"
    )
    p.add_argument("--preset", default=None, help="accuracy table: a preset instead of defaults")
    p.add_argument("--twin", default="fitted", choices=TWINS, help="which twin simulates the logs")
    args = p.parse_args(argv)
    if args.accuracy:
        args.machine = args.machine or "reference,compact"
        rows = [
            r
            for name in args.machine.split(",")
            for r in accuracy_rows(
                name,
                [int(b) for b in args.builds.split(",")],
                None if args.payloads is None else [float(x) for x in args.payloads.split(",")],
                args.cache,
                preset=args.preset,
                twin=args.twin,
            )
        ]
        print(format_accuracy(rows))
        return 0
    args.machine = args.machine or "reference"
    if args.source == "twin":
        src = twin_source(args.seed, args.cache, args.machine, args.twin)
    else:
        src = synthetic_source(args.seed)
    rep = build_report(src, args.sections.split(","), args.machine, progress=True)
    print(format_report(rep, f"{args.source} (seed {args.seed})"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
