"""The streaming benchmark's baseline (a per-sample NumPy implementation written from the
mathematics and the project's general functions) gives the pipeline's numbers.

On a twin log (calibration and test runs of the reference machine as built), with bad samples
injected (a NaN burst in a pressure, a pressure outside the schema's range, a NaN pitch, a time
gap), an IMU that reads a braking (the estimator's chassis acceleration) and a restart (time going backwards), the payload, its sigma, the moving RMS, the minimum
margin and the allowable weight of :class:`BaselinePipeline` and
:class:`~loadtwin.realtime.pipeline.AssessmentPipeline` agree to **1e-9 relative**; validity and
status agree exactly; NaN at the same samples.

Why 1e-9. The two sides compute the same mathematics in different operation orders:

* the state filter: the same DF2T biquads, ``lfilter`` on 7 channels against the written-out
  recurrence — SciPy's loop has the same operation order (the estimators' own batch/stream test
  finds them bit-equal); a different order would give ~1e-15 relative per section;
* the payload: ``loader_regressor · π`` and ``payload_denominator`` against the fused kernel
  (other summation order, the Jacobian by the angle-sum identity): ~1e-16 relative per term,
  amplified by the cancellation in ``τ34 − τNL,34`` (|τ34| / |τ34 − τNL,34| ≲ 10 on these logs):
  ~1e-14;
* the moving RMS: the whole window summed again (``numpy.sum``, pairwise) against a difference
  of running sums ``C[n] − C[n−W]``: at most ``n·ε·C2[n] / S2`` relative, ≲ 1e-11 for 10⁴
  samples of a payload near its window mean;
* stability: the general NumPy path against the closed form in plain floats (the stability
  package's own test: 1e-9 absolute), the compliance correction refreshed on the same samples.

So 1e-9 keeps a factor ≥ 100 over the worst of these bounds while any modelling difference (a
missing friction term, a wrong delay, one sample of offset, another refresh rule) shows up at
1e-4 or more. Measured: ≤ 1e-14.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from loadtwin.estimation import make_estimator
from loadtwin.machine import load_machine
from loadtwin.realtime.pipeline import AssessmentPipeline
from loadtwin.studies.bench.baseline import BaselinePipeline
from loadtwin.studies.bench.config import SIZES
from loadtwin.studies.bench.fixtures import Fixtures
from loadtwin.studies.bench.stream import compare, sample_rows

pytestmark = pytest.mark.slow

RTOL = 1e-9
N = 7000


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory):
    fx = Fixtures(SIZES["smoke"], cache=tmp_path_factory.mktemp("cache"), verbose=False)
    est = make_estimator("dynamic", window_s=2.0)  # W = 2000: the window wraps in the test
    est.calibrate([fx.log("calibration", 0.0), fx.log("calibration", 475.0)], [0.0, 475.0])
    df = fx.log("tuerlinckx2025", 475.0).df.iloc[:N].copy()
    i = df.index
    df.loc[(i >= 3000) & (i < 3040), "p_arm_cap"] = np.nan  # a NaN burst
    df.loc[i == 3500, "p_imp_rod"] = 9.0e8  # outside the schema's range
    df.loc[(i >= 4200) & (i < 4203), "pitch"] = np.nan  # a NaN attitude
    df.loc[(i >= 1000) & (i < 2500), "acc_x"] -= 2.5  # the IMU reads a braking
    df.loc[(i >= 2000) & (i < 2010), "acc_z"] = np.nan  # and drops out in it
    df = df.drop(index=range(5000, 5005))  # a 6 ms gap in time
    rows = sample_rows(df)
    rows += rows[:600]  # a restart (time backwards)
    return load_machine("reference"), est, rows


@pytest.mark.parametrize("rule", ["tipping", "rear-axle-share"])
def test_baseline_gives_the_pipelines_numbers(setup, rule: str) -> None:
    machine, est, rows = setup
    est.reset()  # the estimator is shared by the parametrized runs
    pipe = AssessmentPipeline(machine, est, rule=rule)
    a = [pipe.process(r) for r in rows]
    base = BaselinePipeline(machine, est, rule=rule)
    b = [base.process(r) for r in rows]
    c = compare(a, b)
    assert c["samples"] == len(rows)
    assert c["valid_mismatch"] == 0
    assert c["status_mismatch"] == 0
    for q in (
        "payload_mass",
        "payload_sigma",
        "payload_mvrms",
        "min_margin",
        "allowable_static_kg",
    ):
        assert c[q]["nan_mismatch"] == 0, q
        assert c[q]["compared"] > 1000, q
        assert c[q]["max_rel_diff"] <= RTOL, (q, c[q])
    # the injected faults did something: invalid stretches, a sensor-fault sample, a restart
    valid = np.array([r.valid for r in a])
    # the pressures enter the estimator delayed by its identified latency (1 kHz samples)
    k = round(getattr(est, "latency_s_", 0.0) * 1e3)
    assert valid[:3000].any() and not valid[3000 + k : 3100 + k].any()
    assert any(math.isnan(r.min_margin) for r in a[4200:4203])
    # the IMU's dropout is a sensor fault (the dynamic measure would hold its last value)
    assert all(math.isnan(r.min_margin) and r.status == "unknown" for r in a[2000:2010])
    assert not valid[len(rows) - 600 : len(rows) - 300].any()  # the restart re-settles
    # the chassis acceleration was used (the estimator's diagnostic), so the baseline's
    # apparent gravity was compared where it matters
    est.reset()
    used = [est.update(r)["chassis_accel"] for r in rows[:3000]]
    assert max(used[1500:2500]) > 1.0 and max(used[:900]) == 0.0


def test_baseline_refuses_what_it_does_not_implement(setup) -> None:
    machine, _, _ = setup
    with pytest.raises(ValueError):
        BaselinePipeline(machine, make_estimator("static"))
    est2 = make_estimator("dynamic", payload_point="estimate")
    with pytest.raises(ValueError, match="payload_point='estimate'"):
        BaselinePipeline(machine, est2)
