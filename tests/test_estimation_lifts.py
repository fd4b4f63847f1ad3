"""The lift-averaging methods: interpolation (Kyrtsos & Worrell 1990) and static (Yung et al.
2016) on synthetic lifts; one value per lift, emitted when it ends; calibration refusals."""

from __future__ import annotations

import numpy as np
import pytest

from loadtwin.errors import CalibrationError
from loadtwin.estimation import InterpolationEstimator, StaticEstimator, evaluate
from loadtwin.estimation.synthetic import synthetic_log

RATE = 500.0
FS = 1016.0  # Yung et al.'s full scale [kg]
# no damping: the lift methods neglect it (calibrated at one speed, they absorb it there)
KW = dict(motion="lifts", rate=RATE, duration=45.0, damping=0.0, coulomb=0.0, line_loss=0.0)


@pytest.fixture(scope="module")
def lifts():
    return {m: synthetic_log(payload=m, seed=40 + int(m), **KW) for m in (0.0, 392.0, FS)}


def _ends(out):
    return out.loc[out["lift_end"], "payload_mass"].to_numpy()


def test_interpolation_recovers_payloads(lifts):
    est = InterpolationEstimator().calibrate([lifts[0.0], lifts[FS]], [0.0, FS])
    assert est.coefs_.shape == (2, 3)
    lo, hi = est.window_
    assert hi - lo > 0.5
    for m, lg in lifts.items():
        out = est.estimate(lg)
        ends = _ends(out)
        assert ends.size >= 2
        np.testing.assert_allclose(ends, m, atol=0.02 * FS)
        r = evaluate(out, lg.df["true_payload_mass"].to_numpy(), full_scale=FS)
        assert r["full_scale_error_percent"] < 2.0


def test_static_recovers_payloads(lifts):
    est = StaticEstimator().calibrate(lifts[FS], FS)
    arm = est.machine.spec.loader.arm
    assert abs(est.r3_ - arm.r) < 0.3  # the COG moves a little from the drawing
    for m, lg in lifts.items():
        np.testing.assert_allclose(_ends(est.estimate(lg)), m, atol=0.03 * FS)


def test_value_is_emitted_at_lift_end_and_held(lifts):
    est = StaticEstimator().calibrate(lifts[FS], FS)
    out = est.estimate(lifts[392.0])
    ends = np.flatnonzero(out["lift_end"].to_numpy())
    assert not out["valid"].iloc[: ends[0]].any()
    assert out["valid"].iloc[ends[0] :].all()
    m = out["payload_mass"].to_numpy()
    assert np.all(m[ends[0] : ends[1]] == m[ends[0]])
    lifting = out["lifting"].to_numpy()
    assert not lifting[ends].any() and lifting[ends - 1].all()


def test_calibration_refusals(lifts):
    with pytest.raises(CalibrationError, match="two calibration logs"):
        InterpolationEstimator().calibrate(lifts[0.0], 0.0)
    with pytest.raises(CalibrationError, match="must differ"):
        InterpolationEstimator().calibrate([lifts[0.0], lifts[0.0]], [0.0, 0.0])
    hold = synthetic_log(payload=FS, motion="hold", rate=RATE, duration=10.0)
    with pytest.raises(CalibrationError, match="lifting"):
        StaticEstimator().calibrate(hold, FS)
    with pytest.raises(CalibrationError, match="known payload"):
        StaticEstimator().calibrate(lifts[FS])
