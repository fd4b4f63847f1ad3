"""Accuracy of every benchmarked configuration on the reproduction data, so that a speed change
cannot quietly cost accuracy.

Each configuration of :data:`loadtwin.studies.bench.estimators.CONFIGS` (the ones the batch section
times) is calibrated and tested on twin logs (:mod:`loadtwin.studies.bench.fixtures`: the cases, the
cache) and scored by :func:`loadtwin.estimation.evaluate` against the log's true payload from
``T0`` = 2 s: ``E_percent`` (Ē, eq. 16) and ``E_mvrms_percent`` (Ē_MvRMS, eq. 18).

``reference`` is the published figure where the paper has one for the same experiment:
Tuerlinckx et al. 2025, Table 2, 475 kg with the damping model (Ē 3.88 %, Ē_MvRMS 1.70 %), for
``dynamic`` (the paper's method). Yung et al. 2016 publish full-scale errors of single lifts, not
Ē; ``full_scale_error_percent`` (full scale 1016 kg) is given for the lift methods.
"""

from __future__ import annotations

import time
from typing import Any

from loadtwin.estimation import evaluate
from loadtwin.studies.bench.fixtures import LIFT_HIGH, T0, cases

REFERENCE: dict[str, dict[str, Any]] = {
    "dynamic": {
        "E_percent": 3.88,
        "E_mvrms_percent": 1.70,
        "source": "Tuerlinckx et al. 2025, Table 2, 475 kg, damping model",
    },
}


def bench_accuracy(fx: Any) -> dict[str, Any]:
    """The accuracy section: one entry per configuration (module docstring)."""
    out: dict[str, Any] = {}
    for c in cases(fx.size):
        t0 = time.perf_counter()
        est = fx.estimator(c.name)
        test = fx.test_log(c.name)
        res = est.estimate(test)
        truth = test.df["true_payload_mass"].to_numpy(float)
        lift = c.method != "dynamic"
        ev = evaluate(res, truth, t0=T0, full_scale=LIFT_HIGH if lift else None)
        out[c.name] = {
            **c.describe(),
            "E_percent": ev["E_percent"],
            "E_mvrms_percent": ev["E_mvrms_percent"],
            "payload_mean_kg": ev["payload_mean"],
            "true_payload_kg": ev["true_payload"],
            "abs_error_kg": ev["abs_error_kg"],
            "full_scale_error_percent": ev["full_scale_error_percent"] if lift else None,
            "valid_fraction": ev["valid_fraction"],
            "reference": REFERENCE.get(c.name),
            "seconds": time.perf_counter() - t0,
        }
    return out
