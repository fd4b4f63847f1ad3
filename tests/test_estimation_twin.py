"""The dynamic estimator on the MuJoCo twin's logs (realistic defaults): damping compensation
lowers Ē_MvRMS at 475 kg at least threefold (paper: 12.8 % → 2.9 %), and the options beyond the
paper improve on it. The estimators see only the sensor channels; the metrics read the truth."""

from __future__ import annotations

import pytest

from loadtwin.estimation import DynamicEstimator, evaluate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def twin_logs():
    sim = pytest.importorskip("loadtwin.twin.simulate")
    cal0 = sim.simulate("calibration", "reference", seed=0)
    cal475 = sim.simulate("calibration", "reference", seed=0, payload=475.0,
                          overrides={"start_loaded": True})
    test = sim.simulate("tuerlinckx2025", "reference", seed=0, payload=475.0)
    return cal0.df, cal475.df, test.df


def _e(est, df):
    return evaluate(est.estimate(df), df["true_payload_mass"].to_numpy())


def test_damping_compensation_threefold_on_twin(twin_logs):
    cal0, cal475, test = twin_logs
    assert (test["true_payload_mass"] == 475.0).all()
    none = _e(DynamicEstimator(damping="none").calibrate(cal0), test)
    paper = _e(DynamicEstimator(damping="ideal").calibrate([cal0, cal475], [0.0, 475.0]), test)
    assert none["E_mvrms_percent"] >= 3 * paper["E_mvrms_percent"]
    assert paper["E_mvrms_percent"] < 8.0
    best = _e(DynamicEstimator(damping="ls", friction="full", latency="identify").calibrate(cal0),
              test)
    assert best["E_mvrms_percent"] < paper["E_mvrms_percent"]
    assert best["valid_fraction"] > 0.9
