"""The kinds of study cell: what one cell runs and what it measures.

Each kind (:data:`KINDS`) names its factors (:class:`FactorDef`: type, default, range, unit), its
metrics (with the direction that is better, for the summary's worst case) and a function that
runs one cell from its inputs: a worker process calls it (:mod:`loadtwin.studies.study.engine`),
so it uses the library as a user would and returns plain numbers. A kind may need a
**dependency** shared by many cells (``payload``: the calibration of one machine as built),
computed once, cached like a cell and handed to the cells that need it.

* ``twin``: one twin run (a scenario on a machine as built, a payload, a ground slope): the
  machine's response (attitude, arm pressure, wheel loads). Short runs of it measure the
  study engine's throughput.
* ``payload``: the default ``dynamic`` estimator calibrated on the machine as built (empty and
  with a known load on ``calibration-carry``), then ``estimate`` on a work cycle at a payload,
  slope and transducer zero shift, judged as the accuracy table of ``docs/estimators.md``
  (:func:`loadtwin.studies.estimator_report.judge_work_cycle`; the same seeds, so that a cell
  reproduces that table's row).
* ``tip``: one tip test of :mod:`loadtwin.studies.stability_validation` on a machine as built:
  the operator's predicted tipping payload (machine file as weighed) against the twin's, and
  where the allowable weight from the estimated payload (m̂ + lead + 2σ) reaches zero.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from loadtwin.errors import LoadtwinError
from loadtwin.estimation import load_calibration
from loadtwin.estimation.check import rated_payload
from loadtwin.io.logs import Log
from loadtwin.machine import Machine
from loadtwin.studies.estimator_report import (
    FILLS_ITSELF,
    calibrate_build,
    judge_work_cycle,
    work_cycle_seed,
)
from loadtwin.studies.stability_validation import (
    GROUNDS,
    RELIEF_MARGIN,
    TipCase,
    calibrated_estimator,
    run_tip_case,
    weighed_machine,
)
from loadtwin.twin.scenario import Scenario
from loadtwin.twin.simulate import simulate
from loadtwin.twin.variants import TWINS

INF = math.inf


@dataclass(frozen=True)
class FactorDef:
    """One input of a cell: ``type`` (int, float, str or bool), ``default``, ``bounds``
    (numbers), ``choices`` (names), ``unit`` and a line of ``doc``."""

    type: type
    default: Any
    doc: str
    bounds: tuple[float, float] = (-INF, INF)
    unit: str = ""
    choices: tuple[str, ...] | None = None


@dataclass(frozen=True)
class Resources:
    """Loaded by the client for a cell: the ``machine`` (its file read once, where the spec
    is) and, for the ``twin`` kind, the ``scenario`` (None: the kind's built-in)."""

    machine: Machine
    scenario: Scenario | None = None


@dataclass(frozen=True)
class Kind:
    """A kind of cell. ``run(inputs, need, res)`` → metrics; ``need(inputs)`` → the
    dependency's inputs (or None: no dependency); ``build_need(need_inputs, res)`` → the
    dependency (bytes). ``res`` holds what the client loaded for the cell (:class:`Resources`:
    the machine, the scenario), so that workers read no file."""

    name: str
    factors: dict[str, FactorDef]
    metrics: dict[str, str]
    """metric → "lower" or "higher" (the better direction) or "info"."""
    run: Callable[[dict[str, Any], bytes | None, Resources], dict[str, Any]]
    need: Callable[[dict[str, Any]], dict[str, Any] | None] = field(default=lambda _: None)
    build_need: Callable[[dict[str, Any], Resources], bytes] | None = None
    plots: tuple[str, ...] = ()


MACHINE = FactorDef(str, "reference", "machine: a built-in name or a machine file")
BUILD = FactorDef(
    int, 1, "build seed: the machine as built (perturbation, its own sensors)", (0, 2**31 - 1)
)
TWIN_FACTOR = FactorDef(
    str,
    "fitted",
    "the twin: fitted (the machine file as written), stress or tyres (loadtwin simulate --twin)",
    choices=TWINS,
)
SLOPE_PITCH = FactorDef(float, 0.0, "ground slope, nose down positive", (-20.0, 20.0), "deg")
SLOPE_ROLL = FactorDef(float, 0.0, "ground slope, left side up positive", (-20.0, 20.0), "deg")


def _slopes(inputs: dict[str, Any]) -> dict[str, Any]:
    return {
        "slope_pitch": math.radians(inputs["slope_pitch_deg"]),
        "slope_roll": math.radians(inputs["slope_roll_deg"]),
    }


# --- twin ----------------------------------------------------------------------------------


def run_twin(inputs: dict[str, Any], need: bytes | None, res: Resources) -> dict[str, Any]:
    """One twin run → its response (the ``twin`` kind's metrics)."""
    ov = _slopes(inputs)
    if inputs["payload_kg"] > 0 and inputs["scenario"] not in FILLS_ITSELF:
        ov["start_loaded"] = True
    run = simulate(
        res.scenario or inputs["scenario"],
        res.machine,
        payload=inputs["payload_kg"],
        seed=inputs["seed"],
        build_seed=inputs["build"],
        duration=inputs["duration_s"] or None,
        overrides=ov,
    )
    df = run.df
    fz = df[["true_fz_fl", "true_fz_fr", "true_fz_rl", "true_fz_rr"]].to_numpy(float)
    return {
        "max_abs_pitch_deg": float(np.degrees(np.abs(df["true_pitch"]).max())),
        "max_abs_roll_deg": float(np.degrees(np.abs(df["true_roll"]).max())),
        "p_arm_cap_max_bar": float(df["p_arm_cap"].max() / 1e5),
        "min_wheel_load_kn": float(fz.min() / 1e3),
        "samples": len(df),
    }


TWIN = Kind(
    "twin",
    {
        "machine": MACHINE,
        "twin": TWIN_FACTOR,
        "build": BUILD,
        "seed": FactorDef(int, 0, "run seed (sensor noise, per-run drift)", (0, 2**31 - 1)),
        "scenario": FactorDef(str, "hold", "built-in scenario or scenario file"),
        "payload_kg": FactorDef(float, 0.0, "payload", (0.0, 20000.0), "kg"),
        "slope_pitch_deg": SLOPE_PITCH,
        "slope_roll_deg": SLOPE_ROLL,
        "duration_s": FactorDef(
            float, 0.0, "simulated time (0: the scenario's)", (0.0, 3600.0), "s"
        ),
    },
    {
        "max_abs_pitch_deg": "info",
        "max_abs_roll_deg": "info",
        "p_arm_cap_max_bar": "info",
        "min_wheel_load_kn": "higher",
        "samples": "info",
    },
    run_twin,
    plots=("min_wheel_load_kn",),
)


# --- payload -------------------------------------------------------------------------------


def _log(scenario: str, payload: float, seed: int, build: int, machine: Any, ov: Any) -> Log:
    res = simulate(scenario, machine, payload=payload, seed=seed, build_seed=build, overrides=ov)
    return Log(df=res.df, metadata=res.metadata)


def payload_need(inputs: dict[str, Any]) -> dict[str, Any]:
    """The calibration a ``payload`` cell needs: one per machine as built and recipe."""
    return {k: inputs[k] for k in ("machine", "twin", "build", "preset", "known_fraction")}


def build_calibration(need: dict[str, Any], res: Resources) -> bytes:
    """The calibration file (JSON bytes) of :func:`payload_need`'s inputs."""
    m = res.machine
    known = round(need["known_fraction"] * rated_payload(m), -1)

    def log(scenario: str, payload: float, seed: int, build: int, ov: Any = None) -> Log:
        return _log(scenario, payload, seed, build, m, ov)

    preset = None if need["preset"] == "default" else need["preset"]
    est = calibrate_build(m, need["build"], known, log, preset=preset)
    with tempfile.TemporaryDirectory(prefix="loadtwin-study-") as d:
        return est.save(Path(d) / "cal.json").read_bytes()


def run_payload(inputs: dict[str, Any], need: bytes | None, res: Resources) -> dict[str, Any]:
    """One work cycle estimated with the cell's calibration → the accuracy row's metrics."""
    assert need is not None
    m = res.machine
    with tempfile.TemporaryDirectory(prefix="loadtwin-study-") as d:
        p = Path(d) / "cal.json"
        p.write_bytes(need)
        est = load_calibration(p, m)
    rated = rated_payload(m)
    pl = float(inputs["payload_fraction"]) * rated
    b = int(inputs["build"])
    seed = work_cycle_seed(b, pl, rated) + 1000 * int(inputs["repeat"])
    lg = _log(inputs["scenario"], pl, seed, b, m, _slopes(inputs))
    if inputs["zero_shift_bar"]:
        df = lg.df.copy()
        df["p_arm_cap"] = df["p_arm_cap"] + 1e5 * inputs["zero_shift_bar"]
        lg = Log(df=df, metadata=lg.metadata)
    row = judge_work_cycle(est, lg, build=b, payload=pl, rated=rated)
    return {k: row[k] for k in PAYLOAD.metrics}


PAYLOAD = Kind(
    "payload",
    {
        "machine": MACHINE,
        "twin": TWIN_FACTOR,
        "build": BUILD,
        "payload_fraction": FactorDef(float, 1.0, "payload / rated payload", (0.0, 1.5)),
        "scenario": FactorDef(
            str, "work-cycle", "work-cycle scenario", choices=tuple(sorted(FILLS_ITSELF))
        ),
        "slope_pitch_deg": SLOPE_PITCH,
        "slope_roll_deg": SLOPE_ROLL,
        "zero_shift_bar": FactorDef(
            float, 0.0, "arm cap transducer zero shift after calibration", (-50.0, 50.0), "bar"
        ),
        "preset": FactorDef(str, "default", "estimator preset ('default': the defaults)"),
        "known_fraction": FactorDef(
            float, 2.0 / 3.0, "known calibration load / rated payload", (0.05, 1.5)
        ),
        "repeat": FactorDef(int, 0, "repetition (another run seed)", (0, 10_000)),
    },
    {
        "payload_kg": "info",
        "abs_error_kg": "lower",
        "fs_percent": "lower",
        "abs_error_mvmean_kg": "lower",
        "fs_mvmean_percent": "lower",
        "valid": "higher",
        "in_2sigma": "higher",
        "coverage": "higher",
        "extrapolated": "lower",
        "verdict": "info",
    },
    run_payload,
    need=payload_need,
    build_need=build_calibration,
    plots=("fs_mvmean_percent", "fs_percent"),
)


# --- tip -----------------------------------------------------------------------------------


def _pct(x: float | None) -> float | None:
    return None if x is None else 100.0 * x


def run_tip(inputs: dict[str, Any], need: bytes | None, res: Resources) -> dict[str, Any]:
    """One tip test on the machine as built ``build`` (its seed: weighing, twin, calibration)."""
    b = int(inputs["build"])
    case = TipCase(inputs["arm_height"], inputs["ground"], inputs["rear_ballast"])
    machine = res.machine
    wf = weighed_machine(machine, seed=b, rear_ballast=case.rear_ballast)
    r, _ = run_tip_case(case, machine=machine, seed=b, lock=True, weighing=wf)
    out: dict[str, Any] = {
        "twin_tip_kg": r.twin_tip,
        "predicted_kg": r.predicted,
        "error_pct": _pct(r.error()),
        "drawing_error_pct": _pct(r.error(r.drawing)),
        "est_twin_tip_kg": None,
        "est_tip_kg": None,
        "est_error_pct": None,
        "est_skipped": False,
    }
    if inputs["estimate"]:
        est = calibrated_estimator(machine, seed=b, rear_ballast=case.rear_ballast)
        ru, _ = run_tip_case(case, machine=machine, seed=b, lock=False, estimator=est, weighing=wf)
        e = ru.estimated or {}
        if ru.p_arm_max >= RELIEF_MARGIN * ru.relief:
            out["est_skipped"] = True
        elif e.get("tip") is not None and e.get("twin_tip"):
            out["est_twin_tip_kg"] = e["twin_tip"]
            out["est_tip_kg"] = e["tip"]
            out["est_error_pct"] = 100.0 * (e["tip"] - e["twin_tip"]) / e["twin_tip"]
    return out


TIP = Kind(
    "tip",
    {
        "machine": MACHINE,
        "twin": TWIN_FACTOR,
        "build": BUILD,
        "arm_height": FactorDef(float, 0.1, "arm angle during the load ramp", (-0.7, 0.7), "rad"),
        "ground": FactorDef(str, "level", "ground", choices=tuple(GROUNDS)),
        "rear_ballast": FactorDef(float, 0.0, "rear ballast", (0.0, 5000.0), "kg"),
        "estimate": FactorDef(bool, True, "also the tip from the estimated payload"),
    },
    {
        "twin_tip_kg": "info",
        "predicted_kg": "info",
        "error_pct": "lower",
        "drawing_error_pct": "lower",
        "est_twin_tip_kg": "info",
        "est_tip_kg": "info",
        "est_error_pct": "lower",
        "est_skipped": "info",
    },
    run_tip,
    plots=("error_pct", "est_error_pct"),
)

KINDS: dict[str, Kind] = {k.name: k for k in (TWIN, PAYLOAD, TIP)}


def execute_cell(
    kind: str, inputs: dict[str, Any], need: bytes | None, res: Resources
) -> dict[str, Any]:
    """Run one cell (on a worker) → ``{"metrics": …, "wall_s": …}`` or, for an error raised
    on purpose by loadtwin (a diverged run, a refused calibration: deterministic, so cached
    like a result), ``{"error": message, …}``."""
    t0 = time.perf_counter()
    try:
        metrics = KINDS[kind].run(inputs, need, res)
    except LoadtwinError as exc:
        return {"error": f"{type(exc).__name__}: {exc}", "wall_s": time.perf_counter() - t0}
    return {"metrics": metrics, "wall_s": time.perf_counter() - t0}


def execute_need(kind: str, need_inputs: dict[str, Any], res: Resources) -> bytes:
    """Build one dependency (on a worker)."""
    build = KINDS[kind].build_need
    assert build is not None
    return build(need_inputs, res)
