"""Streaming cost of the whole per-sample pipeline against the per-sample NumPy baseline.

:meth:`AssessmentPipeline.process <loadtwin.realtime.pipeline.AssessmentPipeline.process>` with
the ``dynamic`` calibration file (kinematics, torques, estimator, moving RMS, stability, status)
replays the twin test log, sample dicts as the UDP service hands them over; best of the
repeats on this process's CPU time (on a shared machine the wall clock also counts the time
other processes held the core; wall-clock figures are kept as ``*_wall``).

The breakdown replays the pipeline by substitution: with the estimator
answering rows recorded beforehand (the difference is the estimator's cost *inside* the
pipeline), then also with the stability helper answering a fixed result (the difference is the
stability's cost), then also with the dynamic stability measure (``DynamicStream``: its
filters every sample, its Force-Angle every ``dynamic_every``) answering a fixed result (the
difference is its cost; what remains is the pipeline's own work: result object, dicts, hold
logic, bucket weighing, status monitor). ``*_alone`` are the estimator's ``update`` and the
helper's ``evaluate_one`` each in a loop of its own, cache-warm: lower than inside the
pipeline, where the two alternate sample by sample.

:class:`~loadtwin.studies.bench.baseline.BaselinePipeline` runs the first ``baseline_samples``
of the same samples; its numbers are compared with the pipeline's (``max_rel_diff`` per quantity).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from loadtwin.io.logs import Log
from loadtwin.io.schema import REQUIRED_COLUMNS
from loadtwin.machine import load_machine
from loadtwin.realtime.pipeline import AssessmentPipeline, make_rule
from loadtwin.stability import FastVehicleStability
from loadtwin.studies.bench.baseline import BaselinePipeline
from loadtwin.studies.bench.config import Size

COMPARED = ("payload_mass", "payload_mvrms", "payload_sigma", "min_margin", "allowable_static_kg")
"""Quantities the pipeline and the baseline must agree on (the static allowable weight: the
pipeline's ``allowable_kg`` is the smaller of it and the dynamic measure's, which the
baseline leaves out)."""


def _value(r: Any, name: str) -> float:
    """Result ``r``'s quantity ``name``: an attribute, else its ``extra`` entry (NaN if none)."""
    v = getattr(r, name, None)
    if v is None:
        v = getattr(r, "extra", {}).get(name)
    return math.nan if v is None else float(v)


def sample_rows(log: Log | pd.DataFrame, n: int | None = None) -> list[dict[str, float]]:
    """The log's samples as ``{'t': s, channel: value}`` dicts (what the service passes on)."""
    df = (log.df if isinstance(log, Log) else log).loc[:, list(REQUIRED_COLUMNS)]
    if n is not None:
        df = df.iloc[:n]
    cols = [df[c].to_numpy(float).tolist() for c in REQUIRED_COLUMNS]
    return [dict(zip(REQUIRED_COLUMNS, vals, strict=True)) for vals in zip(*cols, strict=True)]


def compare(a: Sequence[Any], b: Sequence[Any], fields: Sequence[str] = COMPARED) -> dict[str, Any]:
    """Largest differences between two result sequences (attributes ``fields``, ``valid``,
    ``status``). NaN must sit at the same samples in both.

    Returns ``{field: {"max_abs_diff", "max_rel_diff", "nan_mismatch", "compared"}}`` and
    ``valid_mismatch``, ``status_mismatch`` (counts of samples), ``samples``.
    """
    n = min(len(a), len(b))
    out: dict[str, Any] = {"samples": n}
    for f in fields:
        x = np.array([_value(r, f) for r in a[:n]])
        y = np.array([_value(r, f) for r in b[:n]])
        nx, ny = np.isnan(x), np.isnan(y)
        both = ~nx & ~ny
        d = np.abs(x[both] - y[both])
        scale = np.maximum(np.maximum(np.abs(x[both]), np.abs(y[both])), 1e-300)
        out[f] = {
            "max_abs_diff": float(d.max()) if d.size else 0.0,
            "max_rel_diff": float((d / scale).max()) if d.size else 0.0,
            "nan_mismatch": int(np.count_nonzero(nx != ny)),
            "compared": int(both.sum()),
        }
    out["valid_mismatch"] = sum(bool(r.valid) != bool(s.valid) for r, s in zip(a, b, strict=False))
    out["status_mismatch"] = sum(str(r.status) != str(s.status) for r, s in zip(a, b, strict=False))
    return out


class _Replay:
    """An estimator that answers recorded rows (the breakdown's substitute)."""

    def __init__(self, rows: list[Any]) -> None:
        self.rows = rows
        self.i = 0

    def update(self, sample: Any) -> Any:
        r = self.rows[self.i]
        self.i += 1
        return r

    def reset(self) -> None:
        self.i = 0


class _FixedDynamic:
    """A dynamic stability stream that answers a fixed result (the breakdown's substitute)."""

    def __init__(self, out: dict[str, Any]) -> None:
        self.out = out

    def stream(self, *a: Any, **k: Any) -> _FixedDynamic:
        return self

    def update(self, sample: Any) -> None:
        pass

    def evaluate(self, sample: Any, payload_mass: float) -> dict[str, Any]:
        return dict(self.out)


def _timed(fn: Any, rows: Sequence[dict[str, float]]) -> tuple[float, float]:
    """Wall and CPU seconds of ``fn`` over ``rows``, outputs dropped (as the service does: a
    list of kept results would make the cyclic GC walk them)."""
    w0, c0 = time.perf_counter(), time.process_time()
    for r in rows:
        fn(r)
    return time.perf_counter() - w0, time.process_time() - c0


def bench_stream(fx: Any, size: Size) -> dict[str, Any]:
    """The streaming section (module docstring); ``fx``: a ``bench.fixtures.Fixtures``."""
    machine = load_machine(fx.machine)
    rows = sample_rows(fx.test_log("dynamic"), size.stream_samples)
    n = len(rows)
    walls, cpus = [], []
    for _ in range(max(1, size.stream_repeat)):
        w, c = _timed(AssessmentPipeline(machine, fx.load("dynamic")).process, rows)
        walls.append(w)
        cpus.append(c)
    best = min(cpus)
    pipe = AssessmentPipeline(machine, fx.load("dynamic"))
    results = [pipe.process(r) for r in rows]  # untimed: for the breakdown and the comparison
    stab_used = sum(math.isfinite(r.min_margin) for r in results)

    # breakdown by substitution: the pipeline with the estimator replayed from recorded rows,
    # then also with the stability helper answering a fixed result; and each part alone
    est = fx.load("dynamic")
    erows = [est.update(r) for r in rows]
    _, c_est = _timed(fx.load("dynamic").update, rows)
    stab = FastVehicleStability(machine, rule=make_rule("tipping", machine), k_sigma=2.0)
    calls = [
        (
            s["pitch"],
            s["roll"],
            s["axle_roll"],
            s["arm_angle"],
            s["implement_angle"],
            float(r.extra["payload_used"]),
            float(r.payload_sigma),
            s["t"],
        )
        for s, r in zip(rows, results, strict=True)
        if math.isfinite(r.min_margin)
    ]
    c0 = time.process_time()
    for args in calls:
        stab.evaluate_one(*args)
    c_stab = time.process_time() - c0
    fixed = stab.evaluate_one(*calls[-1]) if calls else None
    dyn = pipe._dyn  # the dynamic measure's last answer, as it answers (before the compliance)
    fixed_dyn = (
        None
        if dyn is None or not results
        else dyn.evaluate(rows[-1], float(results[-1].extra.get("payload_used", 0.0)))
    )
    c_replay, c_glue, c_rest = [], [], []
    for _ in range(max(1, size.stream_repeat)):
        c_replay.append(_timed(AssessmentPipeline(machine, _Replay(erows)).process, rows)[1])
        if fixed is not None:
            p = AssessmentPipeline(machine, _Replay(erows))
            p.stability.evaluate_one = lambda *a, **k: fixed  # type: ignore[method-assign]
            c_glue.append(_timed(p.process, rows)[1])
            if fixed_dyn is not None:
                p = AssessmentPipeline(machine, _Replay(erows))
                p.stability.evaluate_one = lambda *a, **k: fixed  # type: ignore[method-assign]
                p._dynamic = _FixedDynamic(fixed_dyn)  # type: ignore[assignment]
                p._dyn_reset()
                c_rest.append(_timed(p.process, rows)[1])
    us_replay = min(c_replay) / n * 1e6
    us_glue = min(c_glue) / n * 1e6 if c_glue else 0.0
    us_rest = min(c_rest) / n * 1e6 if c_rest else us_glue

    # the baseline on the first samples, and the comparison
    nb = min(size.baseline_samples, n)
    base = BaselinePipeline(machine, fx.load("dynamic"))
    w0, c0 = time.perf_counter(), time.process_time()
    bres = [base.process(r) for r in rows[:nb]]  # kept: < 1 % of its ~0.4 ms per sample
    wb, cb = time.perf_counter() - w0, time.process_time() - c0
    us = best / n * 1e6
    us_base = cb / nb * 1e6
    return {
        "samples": n,
        "log": fx.case("dynamic").describe()["test"],
        "calibration": "dynamic (calibration file, loaded as `loadtwin serve` does)",
        "repeats": len(walls),
        "wall_s": walls,
        "cpu_s": cpus,
        "us_per_sample": us,
        "us_per_sample_wall": min(walls) / n * 1e6,
        "stability_evaluated_fraction": stab_used / n,
        "breakdown_us": {
            "estimator_update": max(us - us_replay, 0.0),
            "stability_evaluate_one": max(us_replay - us_glue, 0.0),
            "dynamic_stability": max(us_glue - us_rest, 0.0),
            "pipeline_rest": us_rest,
            "estimator_update_alone": c_est / n * 1e6,
            "stability_evaluate_one_alone": c_stab / len(calls) * 1e6 if calls else None,
        },
        "baseline_samples": nb,
        "baseline_us_per_sample": us_base,
        "baseline_us_per_sample_wall": wb / nb * 1e6,
        "speedup_vs_baseline": us_base / us if us > 0 else None,
        "baseline_agreement": compare(results[:nb], bres),
    }
