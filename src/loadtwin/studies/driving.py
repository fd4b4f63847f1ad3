"""Driving with a raised load: does the status warn before the twin's first wheel lifts off?

``python -m loadtwin.studies.driving --write docs/driving.md`` regenerates the tables of
``docs/driving.md`` (minutes on one core; ``--quick``: one build of the turn, for the tests).

For each driving scenario (:data:`SCENARIOS`) and machine as built (:data:`BUILDS`):

1. **The tipping load.** The payload at which the twin's first tyre lifts off in that
   scenario (``until = "wheel_liftoff"``: a tyre's load averaged over 0.1 s below 200 N,
   :data:`loadtwin.twin.stepper.LIFTOFF_MEAN_FORCE`), by bisection between a payload that
   does not tip it and one that does (:func:`tipping_load`, to :data:`BISECT_TOL`).
2. **The runs.** The scenario at :data:`FRACTIONS` of that load (above it: the twin tips;
   between 90 and 100 %: it comes within 10 % of tipping; below 80 %: far from it).
3. **The operator's status** on each run's sensor channels: the real-time pipeline
   (:class:`loadtwin.realtime.pipeline.AssessmentPipeline`, its defaults: the dynamic measure
   on) with the payload estimator calibrated on that build's empty-bucket log and the machine
   file as weighed on that build (:mod:`loadtwin.studies.stability_validation`). Reported:
   when the status first reached ``danger`` and its lead on the lift-off (must be ≥
   :data:`LEAD_GOAL_S` in every tipping run), and whether a run below 80 % of its tipping load
   ever showed ``danger`` (must not).

The rut (``rut-side-slope``: no sensor sees it coming) is run at :data:`RUT_PAYLOADS` and
reported with its lead, whatever it is. The payload estimate's error while driving at 10 km/h
on a flat field (``drive-flat``) is reported separately (:func:`driving_accuracy`).

Only the sensor channels and the weighed machine file reach the pipeline; the twin's
``true_*`` channels give the lift-off and the payload's truth.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from loadtwin.files import write_text_atomic
from loadtwin.realtime.pipeline import AssessmentPipeline
from loadtwin.studies.stability_validation import (
    calibrated_estimator,
    replace_block,
    weighed_machine,
)
from loadtwin.twin.scenario import load_scenario, parse_scenario_dict
from loadtwin.twin.simulate import Twin

SCENARIOS = ("turn-side-slope", "brake-downhill")
"""The tipping scenarios of the must-show (a turn on a 10° side slope, braking downhill)."""
RUT = "rut-side-slope"
RUT_PAYLOADS = (0.0, 400.0, 800.0)
"""[kg] the rut's runs (the drop lifts a tyre of the empty machine already at 10 km/h, so it
has no tipping load to scale by)."""
FLAT = "drive-flat"
FLAT_PAYLOADS = (400.0, 800.0)
"""[kg] the loads carried across the flat field."""
BUILDS = (1, 2, 3)
FRACTIONS = (1.1, 1.02, 0.95, 0.85, 0.75, 0.6, 0.5)
"""Payloads of the runs as fractions of the tipping load."""
BISECT_TOL = 0.02
"""Relative width of the bracket the bisection stops at."""
LEAD_GOAL_S = 0.5
"""[s] the status must reach danger at least this long before the first lift-off."""
REACH_FRACTIONS = (1.02, 0.75, 0.6)
"""Payload fractions of the braking continued beyond the scenario's peak (:func:`brake_reach`)."""
REACH_SPEED = 6.0
"""[m/s] the speed the continued braking starts from (the deceleration keeps building at the
scenario's jerk up to ``sqrt(speed·jerk)``: 3 m/s² at 1.5 m/s³)."""
REACH_DRIVE_ACCELERATION = 2.0
"""[m/s²] the drive phase's acceleration, so that :data:`REACH_SPEED` is reached in it."""
HI_START = 1500.0
"""[kg] the bisection's first guess of a payload that tips."""
HI_MAX = 6000.0


@dataclass
class DriveRun:
    """One driving run: its payload, the twin's lift-off and the operator's status."""

    scenario: str
    build: int
    payload: float
    fraction: float
    liftoff_t: float | None
    liftoff_wheel: str | None
    danger_t: float | None
    """[s] the first danger of the run (None: none)."""
    maneuver_t: float
    max_ratio: float
    max_ratio_true: float = math.nan
    """The largest dynamic load ratio with the twin's true payload (the measure alone, without
    the estimate's conservative end): at a lift-off 1 would be exact, below 1 the measure
    misses it."""
    danger_static: bool = False
    """Whether the status showed danger before the maneuver (the static assessment)."""
    predicted_true: float = math.nan
    """The largest predicted dynamic ratio (what the status compares with its thresholds)
    with the twin's true payload, over the maneuver up to :data:`LEAD_GOAL_S` before a
    lift-off: what a perfect payload estimate would show where the goal asks for danger
    (a tipping run) or for none (a run below 80 %)."""
    payload_rms: float = math.nan
    """[kg] the per-sample payload estimate's RMS error over the maneuver (up to a lift-off)."""
    payload_rms_attitude: float = math.nan
    """[kg] the same with the estimator's gravity from the pitch alone (``chassis_accel=False``:
    the IMU's roll and translational acceleration left out, the papers' model)."""
    onset_t: float | None = None
    """[s] when the danger the status shows at the lift-off began (:func:`danger_onset`: an
    earlier danger that cleared before it does not count), None without a lift-off or a
    danger at or after it."""

    @property
    def lead(self) -> float | None:
        """[s] lift-off time minus the onset of the danger that holds at it (to the
        millisecond: both are sample times; negative: the danger came after), None without
        either."""
        if self.liftoff_t is None or self.onset_t is None:
            return None
        return round(self.liftoff_t - self.onset_t, 3)


def danger_onset(t: np.ndarray, danger: np.ndarray, liftoff: float | None) -> float | None:
    """[s] the start of the unbroken run of ``danger`` samples that holds at the last sample
    at or before ``liftoff`` [s]; without danger there, the first danger after it (a late
    warning: the lead is negative); None without a lift-off or any such danger.

    A danger that cleared before the lift-off (e.g. while the loader raised the load) is not
    the warning of the lift-off: the operator saw the status go back."""
    if liftoff is None:
        return None
    i = int(np.searchsorted(t, liftoff, side="right")) - 1
    if i >= 0 and danger[i]:
        off = np.flatnonzero(~danger[: i + 1])
        return float(t[off[-1] + 1 if off.size else 0])
    after = np.flatnonzero(danger[i + 1 :])
    return float(t[i + 1 + after[0]]) if after.size else None


def _twin(scenario: str, machine: str, build: int, payload: float) -> Twin:
    return Twin(machine, scenario, seed=build, payload=payload)


def tips(scenario: str, machine: str, build: int, payload: float) -> bool:
    """Whether the twin lifts a tyre in ``scenario`` with ``payload`` [kg]."""
    tw = _twin(scenario, machine, build, payload)
    tw.run()
    return tw.liftoff_time is not None


def tipping_load(
    scenario: str, machine: str, build: int, tol: float = BISECT_TOL
) -> tuple[float, float]:
    """``(safe, tipping)`` payloads [kg] bracketing the tipping load to ``tol`` (relative).

    Raises:
        ValueError: The empty machine tips, or no payload up to :data:`HI_MAX` does.
    """
    if tips(scenario, machine, build, 0.0):
        raise ValueError(f"{scenario}: the empty machine (build {build}) tips already")
    lo, hi = 0.0, HI_START
    while not tips(scenario, machine, build, hi):
        lo, hi = hi, 2.0 * hi
        if hi > HI_MAX:
            raise ValueError(f"{scenario}: no payload up to {HI_MAX:.0f} kg tips build {build}")
    while hi - lo > tol * hi:
        mid = 0.5 * (lo + hi)
        if tips(scenario, machine, build, mid):
            hi = mid
        else:
            lo = mid
    return lo, hi


def operator_status(
    df: pd.DataFrame, machine: Any, estimator: Any, **kw: Any
) -> dict[str, np.ndarray]:
    """The pipeline's status and dynamic load ratio per sample of a log's sensor channels."""
    pipe = AssessmentPipeline(machine, estimator, **kw)
    n = len(df)
    status = np.empty(n, dtype=object)
    ratio = np.full(n, np.nan)
    predicted = np.full(n, np.nan)
    for i, res in enumerate(pipe.process_log(df)):  # from a fresh state, the estimator's too
        status[i] = res.status
        ratio[i] = res.extra.get("fa_load_ratio", np.nan)
        predicted[i] = res.extra.get("fa_load_ratio_predicted", np.nan)
    return {"status": status, "ratio": ratio, "predicted": predicted}


class TruePayload:
    """A stand-in estimator that gives the twin's true payload (``true_payload_mass``) per
    sample, with no uncertainty: the pipeline then shows the dynamic measure alone."""

    def __init__(self, df: pd.DataFrame) -> None:
        self.mass = df["true_payload_mass"].to_numpy(float)
        self.i = 0

    def reset(self) -> None:
        self.i = 0

    def update(self, sample: Any) -> dict[str, Any]:
        m = float(self.mass[min(self.i, len(self.mass) - 1)])
        self.i += 1
        return {"payload_mass": m, "payload_mass_mvrms": m, "payload_sigma": 0.0, "valid": True}


def measure_ratio(df: pd.DataFrame, machine: Any) -> dict[str, np.ndarray]:
    """The pipeline's dynamic load ratio (``ratio``) and its prediction (``predicted``) per
    sample with the twin's true payload."""
    return operator_status(df, machine, TruePayload(df))


def payload_errors(estimator: Any, df: pd.DataFrame, sel: np.ndarray) -> tuple[float, float]:
    """[kg] the per-sample estimate's RMS error over ``sel`` with the estimator as it is and
    with ``chassis_accel=False`` (NaN for both if the estimator has no such setting)."""
    plain = pitch_alone(estimator, df)
    if plain is None:
        return math.nan, math.nan
    true = df["true_payload_mass"].to_numpy(float)

    def err(e: pd.DataFrame) -> float:
        ok = sel & e["valid"].to_numpy(bool)
        return _rms(e["payload_mass"].to_numpy(float)[ok] - true[ok])

    return err(estimator.estimate(df)), err(plain)


def pitch_alone(estimator: Any, df: pd.DataFrame) -> pd.DataFrame | None:
    """``estimator.estimate(df)`` with ``chassis_accel=False`` (the model's gravity from the
    pitch alone; the setting restored after), None if the estimator has no such setting."""
    if not hasattr(estimator, "chassis_accel"):
        return None
    keep, estimator.chassis_accel = estimator.chassis_accel, False
    try:
        out: pd.DataFrame = estimator.estimate(df)
    finally:
        estimator.chassis_accel = keep
    return out


def _rms(d: np.ndarray) -> float:
    """[same unit] the RMS of the finite values of ``d``; NaN without any."""
    d = d[np.isfinite(d)]
    return float(np.sqrt(np.mean(d * d))) if d.size else math.nan


def maneuver_start(meta: dict[str, Any]) -> float:
    """[s] the start of the first phase after the loader's raise (the driving)."""
    for p in meta["phases"]:
        if p["name"] != "raise":
            return float(p["t_start"])
    return 0.0


def run_case(
    scenario: str,
    machine: str,
    build: int,
    payload: float,
    fraction: float,
    estimator: Any,
    operator_machine: Any,
) -> DriveRun:
    """Simulate one run and assess it as the operator's display would."""
    tw = _twin(scenario, machine, build, payload)
    res = tw.run()
    df = res.df
    st = operator_status(df, operator_machine, estimator)
    t = df["t"].to_numpy(float)
    t0 = maneuver_start(res.metadata)
    status = st["status"]
    is_danger = status == "danger"
    danger = np.flatnonzero(is_danger)
    during = (t >= t0) & (t <= (tw.liftoff_time if tw.liftoff_time is not None else np.inf))
    ratio = st["ratio"][t >= t0]
    true = measure_ratio(df, operator_machine)
    goal = (t >= t0) & (
        t <= (tw.liftoff_time - LEAD_GOAL_S if tw.liftoff_time is not None else np.inf)
    )
    rms, rms_att = payload_errors(estimator, df, during)
    d0 = float(t[danger[0]]) if danger.size else None
    return DriveRun(
        scenario=scenario,
        build=build,
        payload=payload,
        fraction=fraction,
        liftoff_t=tw.liftoff_time,
        liftoff_wheel=tw.stepper.liftoff_wheel or None,
        danger_t=d0,
        onset_t=danger_onset(t, is_danger, tw.liftoff_time),
        maneuver_t=t0,
        max_ratio=_nanmax(ratio),
        max_ratio_true=_nanmax(true["ratio"][during]),
        danger_static=d0 is not None and d0 < t0,
        predicted_true=_nanmax(true["predicted"][goal]),
        payload_rms=rms,
        payload_rms_attitude=rms_att,
    )


def _nanmax(x: np.ndarray) -> float:
    return float(np.nanmax(x)) if np.isfinite(x).any() else math.nan


@dataclass
class Reach:
    """The braking continued beyond the scenario's peak deceleration with one payload."""

    build: int
    fraction: float
    payload: float
    peak: float
    """[m/s²] the scenario's own peak deceleration (``min(deceleration, sqrt(speed·jerk))``)."""
    jerk: float
    """[m/s³] how fast the deceleration builds (the scenario's)."""
    lift_deceleration: float | None
    """[m/s²] the commanded deceleration at the lift-off (``jerk·(t − braking start)``), None
    if no tyre lifted."""
    speed_at_peak: float = math.nan
    """[m/s] the scenario's commanded speed when its deceleration peaks
    (``v0 − peak²/(2·jerk)``: what is left to brake away)."""

    @property
    def gap_s(self) -> float | None:
        """[s] how much longer than the scenario's braking builds before this payload lifts a
        tyre (negative: it lifts within the scenario's braking)."""
        if self.lift_deceleration is None:
            return None
        return (self.lift_deceleration - self.peak) / self.jerk

    @property
    def speed_to_lift(self) -> float | None:
        """[m/s] the speed the braking built on from the scenario's peak takes until this
        payload lifts a tyre (``peak·gap + jerk·gap²/2``; None if no tyre lifted or it lifts
        within the scenario's braking)."""
        gap = self.gap_s
        if gap is None or gap <= 0.0:
            return None
        return self.peak * gap + 0.5 * self.jerk * gap * gap


def brake_reach(build: int, fraction: float, tipping: float, machine: str = "reference") -> Reach:
    """``brake-downhill`` with ``fraction·tipping`` [kg], the braking built at the scenario's
    jerk from :data:`REACH_SPEED` (so it does not stop building at the scenario's peak): at
    what deceleration does this payload lift a tyre? A warning ``LEAD_GOAL_S`` ahead that
    assumes the braking keeps building must fire at the scenario's peak for every payload
    whose gap is shorter than that."""
    raw = load_scenario("brake-downhill").to_dict()  # the phases with their values
    drive = next(ph for ph in raw["phases"] if ph["name"] == "drive")
    brake = next(ph for ph in raw["phases"] if ph["name"] == "brake")
    v0, jerk, decel = float(drive["speed"]), float(brake["jerk"]), float(brake["acceleration"])
    peak = min(decel, math.sqrt(v0 * jerk))
    drive["speed"] = REACH_SPEED
    drive["acceleration"] = REACH_DRIVE_ACCELERATION
    brake["acceleration"] = math.sqrt(REACH_SPEED * jerk)
    raw["payload"] = fraction * tipping
    sc = parse_scenario_dict(raw, source="brake-downhill+reach")
    tw = Twin(machine, sc, seed=build)
    res = tw.run()
    lift = tw.liftoff_time
    a_lift = None
    if lift is not None:
        t_b = next(float(p["t_start"]) for p in res.metadata["phases"] if p["name"] == "brake")
        a_lift = jerk * (lift - t_b) if lift >= t_b else 0.0
    return Reach(
        build, fraction, fraction * tipping, peak, jerk, a_lift, v0 - peak * peak / (2.0 * jerk)
    )


@dataclass
class Build:
    """A machine as built: the operator's estimator and machine file for it."""

    seed: int
    estimator: Any
    machine: Any


def operator_build(machine: str, seed: int) -> Build:
    """The estimator calibrated on build ``seed``'s empty-bucket log and the machine file as
    weighed on it (what the operator of that machine has)."""
    return Build(
        seed,
        calibrated_estimator(machine, seed=seed),
        weighed_machine(machine, seed=seed).machine,
    )


def scenario_runs(
    scenario: str,
    build: Build,
    fractions: tuple[float, ...] = FRACTIONS,
    machine: str = "reference",
    progress: Any = None,
) -> tuple[tuple[float, float], list[DriveRun]]:
    """The tipping load of ``scenario`` on ``build`` and the runs at ``fractions`` of it (of
    the bracket's tipping end)."""
    lo, hi = tipping_load(scenario, machine, build.seed)
    runs = []
    for f in fractions:
        r = run_case(scenario, machine, build.seed, f * hi, f, build.estimator, build.machine)
        runs.append(r)
        if progress is not None:
            progress(r)
    return (lo, hi), runs


def driving_accuracy(
    build: Build, payload: float, machine: str = "reference"
) -> dict[str, dict[str, float]]:
    """The payload estimate's error [kg] per phase of ``drive-flat`` (10 km/h on a flat field)
    with ``payload`` [kg]: mean, RMS and the largest, of the per-sample estimate and of the
    operator's figure (the 10 s moving RMS), and the fraction of samples flagged not valid."""
    tw = _twin(FLAT, machine, build.seed, payload)
    res = tw.run()
    df = res.df
    est = build.estimator
    reset = getattr(est, "reset", None)
    if callable(reset):
        reset()
    e = est.estimate(df)
    t = df["t"].to_numpy(float)
    true = df["true_payload_mass"].to_numpy(float)
    plain = pitch_alone(est, df)
    out: dict[str, dict[str, float]] = {}
    for ph in res.metadata["phases"]:
        if ph["name"] == "raise":
            continue
        sel = (t >= ph["t_start"]) & (t < ph["t_end"])
        row: dict[str, float] = {"valid": float(np.mean(e["valid"].to_numpy(bool)[sel]))}
        for col, key in (("payload_mass", "instant"), ("payload_mass_mvrms", "mvrms")):
            d = e[col].to_numpy(float)[sel] - true[sel]
            d = d[np.isfinite(d)]
            row[f"{key}_mean"] = float(d.mean()) if d.size else math.nan
            row[f"{key}_rms"] = _rms(d)
            row[f"{key}_max"] = float(np.abs(d).max()) if d.size else math.nan
        row["attitude_rms"] = (
            math.nan
            if plain is None
            else _rms(plain["payload_mass"].to_numpy(float)[sel] - true[sel])
        )
        out[ph["name"]] = row
    return out


# --- tables ------------------------------------------------------------------------------


MS = "{:.3f}"
"""Times and leads to the millisecond (the sample period)."""


def _s(v: float | None, fmt: str = "{:.2f}") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def runs_table(results: dict[str, dict[int, tuple[tuple[float, float], list[DriveRun]]]]) -> str:
    """The validation table: per scenario, build and fraction of the tipping load."""
    head = (
        "| scenario | build | tipping load [kg] | run: % of it | payload [kg] | lift-off [s] "
        "| first danger [s] | lead [s] | danger before the maneuver | largest dynamic ratio "
        "| the same, true payload | predicted, true payload |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|\n"
    )
    lines = []
    for sc, by_build in results.items():
        for b, ((lo, hi), runs) in by_build.items():
            for r in runs:
                lines.append(
                    f"| {sc} | {b} | {lo:.0f}–{hi:.0f} | {100 * r.fraction:.0f} | "
                    f"{r.payload:.0f} | {_s(r.liftoff_t, MS)} | {_s(r.danger_t, MS)} | "
                    f"{_s(r.lead, MS)} | "
                    f"{'yes' if r.danger_static else 'no'} | {_s(r.max_ratio)} | "
                    f"{_s(r.max_ratio_true)} | {_s(r.predicted_true)} |"
                )
    return head + "\n".join(lines) + "\n"


def summary(results: dict[str, dict[int, tuple[tuple[float, float], list[DriveRun]]]]) -> str:
    """The must-show, counted: the tipping runs' leads and the danger in runs below 80 %."""
    lines = []
    for sc, by_build in results.items():
        runs = [r for _, rs in by_build.values() for r in rs]
        tipping = [r for r in runs if r.liftoff_t is not None]
        leads = [r.lead for r in tipping if r.lead is not None]
        ok = [r for r in tipping if r.lead is not None and r.lead >= LEAD_GOAL_S]
        below = [r for r in runs if r.liftoff_t is None and r.fraction < 0.8]
        false = [r for r in below if r.danger_t is not None]
        near = [r for r in runs if r.liftoff_t is None and 0.8 <= r.fraction <= 1.0]
        lines.append(
            f"- **{sc}**: {len(ok)} of {len(tipping)} tipping runs showed danger at least "
            f"{LEAD_GOAL_S:.1f} s before the lift-off (leads {_s(min(leads) if leads else None)}"
            f" … {_s(max(leads) if leads else None)} s; danger already before the maneuver "
            f"in {sum(r.danger_static for r in tipping)}); {len(false)} of {len(below)} runs "
            f"below 80 % of the tipping load showed danger ("
            + (", ".join(sorted({f"{100 * r.fraction:.0f} %" for r in false})) or "none")
            + f"); {sum(r.danger_t is not None for r in near)} of {len(near)} runs between 80 "
            "and 100 % that did not tip showed danger."
        )
        lo_p = [r.predicted_true for r in below if math.isfinite(r.predicted_true)]
        tip_p = [r.predicted_true for r in tipping if math.isfinite(r.predicted_true)]
        if lo_p and tip_p:
            sep = max(lo_p) < min(tip_p)
            lines.append(
                f"- **{sc}**, with the twin's true payload (no estimate, no margin): the "
                f"predicted dynamic ratio of the runs below 80 % peaks at {min(lo_p):.2f} … "
                f"{max(lo_p):.2f}, that of the tipping runs up to {LEAD_GOAL_S:.1f} s before "
                f"the lift-off at {min(tip_p):.2f} … {max(tip_p):.2f}: "
                + (
                    "a danger threshold between the two exists."
                    if sep
                    else "no danger threshold on this prediction meets both goals, whatever "
                    "the payload estimate."
                )
            )
        rms = [r.payload_rms for r in runs if math.isfinite(r.payload_rms)]
        att = [r.payload_rms_attitude for r in runs if math.isfinite(r.payload_rms_attitude)]
        if rms and att:
            lines.append(
                f"- **{sc}**, the payload estimate over the maneuver (per-sample RMS error, up "
                f"to a lift-off), median over the runs: {np.median(rms):.0f} kg (runs "
                f"{min(rms):.0f} … {max(rms):.0f}) with the IMU's roll and acceleration in the "
                f"model's gravity, {np.median(att):.0f} kg ({min(att):.0f} … {max(att):.0f}) "
                "with the pitch alone."
            )
    return "\n".join(lines) + "\n"


def reach_table(rows: list[Reach]) -> str:
    """The braking continued: at what deceleration each payload lifts a tyre."""
    head = (
        "| build | payload: % of the tipping load | payload [kg] | deceleration at the lift-off "
        "[m/s²] | the scenario's peak [m/s²] | braking built longer than the scenario's [s] |\n"
        "|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = [
        f"| {r.build} | {100 * r.fraction:.0f} | {r.payload:.0f} | {_s(r.lift_deceleration)} | "
        f"{r.peak:.2f} | {_s(r.gap_s)} |"
        for r in rows
    ]
    return head + "\n".join(lines) + "\n"


def reach_summary(rows: list[Reach]) -> str:
    """The continued braking, counted: below 80 % of the tipping load, how many payloads lift
    a tyre when the braking builds less than :data:`LEAD_GOAL_S` longer than the scenario's."""
    below = [r for r in rows if r.fraction < 0.8]
    close = [r for r in below if r.gap_s is not None and r.gap_s < LEAD_GOAL_S]
    gaps = [r.gap_s for r in below if r.gap_s is not None]
    out = (
        f"- **brake-downhill, the braking continued**: {len(close)} of {len(below)} payloads "
        f"below 80 % of the tipping load lift a tyre when the braking builds less than "
        f"{LEAD_GOAL_S:.1f} s longer than the scenario's (by "
        f"{_s(min(gaps) if gaps else None)} … {_s(max(gaps) if gaps else None)} s).\n"
    )
    dv = [v for r in close if (v := r.speed_to_lift) is not None]
    if dv:
        left = min(r.speed_at_peak for r in close)
        rules = "is" if min(dv) > left else "is not"
        out += (
            f"- **the ground speed**: at the scenario's peak deceleration the machine still "
            f"moves at {left:.2f} m/s (commanded); the braking built on until those payloads "
            f"lift a tyre takes {min(dv):.2f} … {max(dv):.2f} m/s of it, so a ground-speed "
            f"sensor {rules} enough to tell them from a run about to tip.\n"
        )
    return out


def rut_table(by_build: dict[int, list[DriveRun]]) -> str:
    """The rut: each run's payload, lift-off and lead."""
    head = (
        "| build | payload [kg] | lift-off [s] | first danger [s] | lead [s] "
        "| largest dynamic ratio |\n|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = [
        f"| {b} | {r.payload:.0f} | {_s(r.liftoff_t, MS)} | {_s(r.danger_t, MS)} | "
        f"{_s(r.lead, MS)} | "
        f"{_s(r.max_ratio)} |"
        for b, runs in by_build.items()
        for r in runs
    ]
    return head + "\n".join(lines) + "\n"


def accuracy_table(rows: dict[tuple[int, float], dict[str, dict[str, float]]]) -> str:
    """The payload error while driving at 10 km/h on a flat field, per build, load and phase."""
    head = (
        "| build | payload [kg] | phase | per-sample error: mean / RMS / largest [kg] "
        "| operator's figure (10 s RMS): mean / RMS / largest [kg] | valid "
        "| per-sample RMS, the pitch alone [kg] |\n"
        "|---:|---:|---|---|---|---:|---:|\n"
    )
    lines = []
    for (b, m), phases in rows.items():
        for name, r in phases.items():
            lines.append(
                f"| {b} | {m:.0f} | {name} | {r['instant_mean']:+.0f} / {r['instant_rms']:.0f} / "
                f"{r['instant_max']:.0f} | {r['mvrms_mean']:+.0f} / {r['mvrms_rms']:.0f} / "
                f"{r['mvrms_max']:.0f} | {100 * r['valid']:.0f} % | "
                f"{_s(r['attitude_rms'], '{:.0f}')} |"
            )
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m loadtwin.studies.driving [--write docs/driving.md] [--quick]``: the driving
    validation (tipping loads by bisection, the runs, the rut, the flat-field accuracy)."""
    p = argparse.ArgumentParser(prog="python -m loadtwin.studies.driving", description=main.__doc__)
    p.add_argument("--write", metavar="DOC", help="replace the tables in this Markdown file")
    p.add_argument("--builds", default=",".join(map(str, BUILDS)), help="machines as built (seeds)")
    p.add_argument(
        "--quick", action="store_true", help="one build, the turn, two runs (for the tests)"
    )
    a = p.parse_args(argv)
    builds = [int(x) for x in a.builds.split(",")]
    scenarios: tuple[str, ...] = SCENARIOS
    fractions: tuple[float, ...] = FRACTIONS
    if a.quick:
        builds, scenarios, fractions = builds[:1], ("turn-side-slope",), (1.1, 0.5)

    def show(r: DriveRun) -> None:
        print(
            f"{r.scenario} build {r.build} {100 * r.fraction:.0f} % ({r.payload:.0f} kg): "
            f"lift-off {_s(r.liftoff_t)} s, danger {_s(r.danger_t)} s, lead {_s(r.lead)} s",
            flush=True,
        )

    ops = {b: operator_build("reference", b) for b in builds}
    results = {
        sc: {b: scenario_runs(sc, ops[b], fractions, progress=show) for b in builds}
        for sc in scenarios
    }
    blocks = {"driving-runs": runs_table(results), "driving-summary": summary(results)}
    if not a.quick:
        rut = {
            b: [
                run_case(RUT, "reference", b, m, math.nan, ops[b].estimator, ops[b].machine)
                for m in RUT_PAYLOADS
            ]
            for b in builds
        }
        blocks["driving-rut"] = rut_table(rut)
        if "brake-downhill" in results:
            reach = [
                brake_reach(b, f, results["brake-downhill"][b][0][1])
                for b in builds
                for f in REACH_FRACTIONS
            ]
            blocks["driving-reach"] = reach_table(reach)
            blocks["driving-reach-summary"] = reach_summary(reach)
        acc = {(b, m): driving_accuracy(ops[b], m) for b in builds for m in FLAT_PAYLOADS}
        blocks["driving-accuracy"] = accuracy_table(acc)
    if a.write:
        path = Path(a.write)
        text = path.read_text("utf-8")
        for name, body in blocks.items():
            text = replace_block(text, name, body)
        write_text_atomic(path, text)
    else:
        for body in blocks.values():
            print(body)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
