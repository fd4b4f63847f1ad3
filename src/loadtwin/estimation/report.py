"""Tables of the estimators' accuracy, computed (never written by hand).

``python -m loadtwin.estimation.report [--source twin|synthetic] [--seed N] [--cache DIR]``
prints, as Markdown:

1. **Damping compensation** (the 2025 paper's §4.2 claim): ``dynamic`` at 475 kg without and
   with compensation (paper: Ē_MvRMS 12.8 % → 2.9 %), each calibration variant.
2. **Beyond the paper**: each option of ``dynamic`` switched on alone over the paper's
   method, then all together, and what each buys.
3. **Payloads** (the paper's Table 2): 0, 100, 200, 475 kg.
4. **Methods** (Yung et al. 2016's comparison): interpolation, static, dynamic on lifts of
   0, 292, 392, 1016 kg, full-scale error.

Logs come from the twin (``loadtwin.twin.simulate``; all runs of one machine share ``seed``,
which fixes the machine as built) or, with ``--source synthetic``, from
:mod:`~loadtwin.estimation.synthetic` (the estimator's own model: a plumbing check, not an
accuracy claim). :func:`build_report` returns the rows for ``loadtwin reproduce``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from loadtwin.estimation import make_estimator
from loadtwin.estimation.metrics import evaluate, table
from loadtwin.io.logs import Log, read_log

LogSource = Callable[[str, float], Log]
"""(scenario, payload [kg]) → log."""


def twin_source(seed: int = 0, cache: str | Path | None = None,
                machine: str = "reference") -> LogSource:
    """Logs from the twin, cached as Parquet in ``cache`` (if given). A run with a payload
    starts loaded (the scenario's ``start_loaded``), so that its known payload is in the
    implement from the first sample."""
    from loadtwin.twin.simulate import simulate

    memo: dict[tuple[str, float], Log] = {}

    def get(scenario: str, payload: float) -> Log:
        key = (scenario, payload)
        if key in memo:
            return memo[key]
        ov = {"start_loaded": True} if payload > 0 else None
        p = None if cache is None else Path(cache) / f"{scenario}_{payload:g}kg_seed{seed}.parquet"
        if p is not None and p.exists():
            lg = read_log(p)
        else:
            if p is not None:
                p.parent.mkdir(parents=True, exist_ok=True)
            res = simulate(scenario, machine, payload=payload, seed=seed, out=p, overrides=ov)
            lg = read_log(p) if p is not None else Log(df=res.df, metadata=res.metadata)
        memo[key] = lg
        return lg

    return get


def synthetic_source(seed: int = 0) -> LogSource:
    """Synthetic logs: ``calibration`` → random excitation, ``yung2016`` → lifts at two
    speeds, anything else → random excitation of another seed."""
    from loadtwin.estimation.synthetic import synthetic_log

    memo: dict[tuple[str, float], Log] = {}

    def get(scenario: str, payload: float) -> Log:
        if (scenario, payload) not in memo:
            memo[(scenario, payload)] = make(scenario, payload)
        return memo[(scenario, payload)]

    def make(scenario: str, payload: float) -> Log:
        salt = {"calibration": 1, "tuerlinckx2025": 2, "yung2016": 3}.get(scenario, 4)
        if scenario == "yung2016":
            return synthetic_log(duration=80, payload=payload, seed=100 * salt + int(payload),
                                 machine_seed=seed, motion="lifts")
        return synthetic_log(duration=60 if scenario != "calibration" else 120,
                             payload=payload, seed=100 * salt + int(payload), machine_seed=seed)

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
    return Log(df=lg.df.loc[(t >= t0) & (t <= t1)].reset_index(drop=True),
               metadata=lg.metadata, path=lg.path)


def _lift_phases(lg: Log) -> list[dict[str, Any]]:
    return [p for p in lg.metadata.get("phases") or [] if p["name"].endswith(": lift")]


PAPER = {"damping": "ideal"}
"""The 2025 paper's method: π from the no-payload log, C_HC against the ideal torque."""

ALL_OPTIONS = {"damping": "ls", "friction": "full", "latency": "identify",
               "payload_point": "nominal", "median": True}


def damping_cases() -> list[Case]:
    cal0 = ("calibration", 0.0)
    cal475 = ("calibration", 475.0)
    test = ("tuerlinckx2025", 475.0)
    return [
        Case("no compensation (paper's initial model)", "dynamic", {"damping": "none"}, [cal0],
             test),
        Case("C_HC vs ideal torque (paper §3.1)", "dynamic", dict(PAPER), [cal0, cal475], test),
        Case("π and C_HC by LS, known-payload log alone", "dynamic", {"damping": "ls"},
             [cal475], test),
        Case("π and C_HC by LS, no-payload log alone", "dynamic", {"damping": "ls"}, [cal0],
             test),
    ]


def option_cases() -> list[Case]:
    cal0 = ("calibration", 0.0)
    cal475 = ("calibration", 475.0)
    test = ("tuerlinckx2025", 475.0)
    base = dict(PAPER)
    rows = [Case("paper's method (baseline)", "dynamic", base, [cal0, cal475], test)]
    opts: list[tuple[str, dict[str, Any], list[tuple[str, float]]]] = [
        ("+ friction: π, viscous, Coulomb, line loss by one LS (no-payload log alone)",
         {"damping": "ls", "friction": "full"}, [cal0]),
        ("+ same with tanh Coulomb", {"damping": "ls", "friction": "full_tanh"}, [cal0]),
        ("+ latency alignment from the machine file", {"latency": "machine"}, [cal0, cal475]),
        ("+ latency identified from the calibration log", {"latency": "identify"},
         [cal0, cal475]),
        ("+ payload at the machine file's payload point", {"payload_point": "nominal"},
         [cal0, cal475]),
        ("+ payload COG estimated from the implement row", {"payload_point": "estimate"},
         [cal0, cal475]),
        ("+ acceleration gate 0.3 rad/s²", {"accel_gate": 0.3}, [cal0, cal475]),
        ("+ moving median beside mean and RMS", {"median": True}, [cal0, cal475]),
    ]
    for label, s, cal in opts:
        rows.append(Case(label, "dynamic", {**base, **s}, cal, test))
    rows.append(Case("all options (LS full friction, identified latency, nominal point, median)",
                     "dynamic", dict(ALL_OPTIONS), [cal0], test))
    rows.append(Case("all options, calibrated on calibration + yung2016 steady lifts (0 kg)",
                     "dynamic", dict(ALL_OPTIONS), [cal0, ("yung2016", 0.0)], test))
    return rows


def payload_cases(settings: dict[str, Any] | None = None) -> list[Case]:
    s = dict(PAPER) if settings is None else settings
    cal = [("calibration", 0.0), ("calibration", 475.0)] if s.get("damping") == "ideal" else [
        ("calibration", 0.0)]
    return [Case(f"{m:g} kg", "dynamic", dict(s), cal, ("tuerlinckx2025", m))
            for m in (0.0, 100.0, 200.0, 475.0)]


def method_cases() -> list[Case]:
    out = []
    ph = YUNG_CAL_PHASE
    for m in (0.0, 292.0, 392.0, 1016.0):
        test = ("yung2016", m)
        out += [
            Case(f"interpolation, {m:g} kg", "interpolation", {},
                 [("yung2016", 0.0, ph), ("yung2016", 1016.0, ph)], test),
            Case(f"static, {m:g} kg", "static", {}, [("yung2016", 1016.0, ph)], test),
            Case(f"dynamic (paper), {m:g} kg", "dynamic", dict(PAPER),
                 [("calibration", 0.0), ("calibration", 475.0)], test),
            Case(f"dynamic (all options), {m:g} kg", "dynamic", dict(ALL_OPTIONS),
                 [("calibration", 0.0)], test),
        ]
    return out


def run_case(case: Case, source: LogSource, machine: str = "reference",
             full_scale: float | None = None) -> dict[str, Any]:
    """Calibrate, estimate, evaluate one case (fills ``case.result``)."""
    t0 = time.perf_counter()
    est = make_estimator(case.method, machine, **case.settings)
    logs = []
    for entry in case.calibration:
        lg = source(entry[0], entry[1])
        logs.append(_phase_slice(lg, entry[2]) if len(entry) > 2 else lg)
    est.calibrate(logs, [float(e[1]) for e in case.calibration])
    test = source(*case.test)
    out = est.estimate(test)
    res = evaluate(out, test.df["true_payload_mass"].to_numpy(float), full_scale=full_scale)
    lifts = _lift_phases(test)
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
                v = float(out["payload_mass"].to_numpy()[sel].mean()) if sel.any() else float(
                    "nan")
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


COLUMNS = [("label", "configuration", ""), ("payload_mean", "M̄ [kg]", ".1f"),
           ("E_percent", "Ē [%]", ".2f"), ("payload_mvrms_mean", "M̄_MvRMS [kg]", ".1f"),
           ("E_mvrms_percent", "Ē_MvRMS [%]", ".2f"), ("E_mvmean_percent", "Ē_MvMean [%]", ".2f"),
           ("E_mvmedian_percent", "Ē_MvMedian [%]", ".2f"),
           ("abs_error_kg", "mean abs err [kg]", ".1f"), ("valid_fraction", "valid", ".3f"),
           ("within_2sigma", "|err|≤2σ", ".2f")]


def build_report(source: LogSource, sections: Sequence[str] = ("damping", "options",
                                                               "payloads", "methods"),
                 machine: str = "reference", progress: bool = False) -> dict[str, list[Case]]:
    """Run every case of the asked sections."""
    makers = {"damping": damping_cases, "options": option_cases, "payloads": payload_cases,
              "methods": method_cases}
    out: dict[str, list[Case]] = {}
    for sec in sections:
        cases = makers[sec]()
        for c in cases:
            if progress:
                print(f"  {sec}: {c.label} ...", file=sys.stderr, flush=True)
            try:
                run_case(c, source, machine, full_scale=1016.0 if sec == "methods" else None)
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
    }
    for sec, cases in rep.items():
        parts += [titles.get(sec, sec), ""]
        rows = [c.result for c in cases]
        cols = list(COLUMNS)
        if sec == "methods":
            cols = [("label", "configuration", ""),
                    ("lift_values", "per lift: low/max, high/max, low/mid, high/mid [kg]", ""),
                    ("max_lift_fs_error_percent", "max full-scale err of a lift [%]", ".2f"),
                    ("full_scale_error_percent", "per-sample full-scale err [%]", ".2f")]
        parts += [table(rows, cols), ""]
        if sec == "damping" and len(rows) >= 2:
            a, b = rows[0].get("E_mvrms_percent"), rows[1].get("E_mvrms_percent")
            if a and b:
                parts += [f"Compensation (paper's way) lowers Ē_MvRMS {a / b:.1f}-fold "
                          f"({a:.2f} % → {b:.2f} %).", ""]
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
                    lines.append(f"- {r['label']}: Ē_MvRMS {b:.2f} % → {e:.2f} % "
                                 f"({'better' if e < b else 'worse'} by {abs(b - e):.2f} "
                                 f"points{extra})")
            parts += [*lines, ""]
    return "\n".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m loadtwin.estimation.report",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--source", choices=("twin", "synthetic"), default="twin")
    p.add_argument("--seed", type=int, default=0, help="machine-as-built seed of every run")
    p.add_argument("--cache", default=None, metavar="DIR", help="cache twin logs here")
    p.add_argument("--sections", default="damping,options,payloads,methods")
    p.add_argument("--machine", default="reference")
    args = p.parse_args(argv)
    if args.source == "twin":
        src = twin_source(args.seed, args.cache, args.machine)
    else:
        src = synthetic_source(args.seed)
    rep = build_report(src, args.sections.split(","), args.machine, progress=True)
    print(format_report(rep, f"{args.source} (seed {args.seed})"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
