"""The dynamic estimator on synthetic logs (the project's own model plus damping, friction,
line loss, noise, latency): identification, damping compensation, refusals, options."""

from __future__ import annotations

import json

import numpy as np
import pytest

from loadtwin.errors import CalibrationError
from loadtwin.estimation import DynamicEstimator, evaluate, preset_settings
from loadtwin.estimation.synthetic import synthetic_log
from loadtwin.io.schema import SENSOR_NAMES


def paper_dynamic(machine="reference", **kw):
    """``dynamic`` with the paper's settings (preset ``tuerlinckx2025``) under ``kw``: these
    tests were written against the paper's configuration, which the defaults no longer are."""
    return DynamicEstimator(machine, **{**preset_settings("dynamic", "tuerlinckx2025"), **kw})


RATE = 500.0
CLEAN = dict(
    damping=0.0,
    coulomb=0.0,
    line_loss=0.0,
    noise=False,
    offsets=False,
    latency=False,
    perturb=False,
)


@pytest.fixture(scope="module")
def real():
    """Realistic synthetic logs of one machine (machine_seed 0)."""
    kw = dict(rate=RATE)
    return {
        "cal0": synthetic_log(payload=0.0, seed=21, duration=90.0, **kw),
        "cal475": synthetic_log(payload=475.0, seed=22, duration=90.0, **kw),
        "test": synthetic_log(payload=475.0, seed=23, duration=60.0, **kw),
    }


def _metrics(est, log):
    return evaluate(est.estimate(log), log.df["true_payload_mass"].to_numpy())


def test_clean_model_is_recovered():
    cal = synthetic_log(payload=0.0, seed=1, duration=60.0, rate=RATE, **CLEAN)
    test = synthetic_log(payload=475.0, seed=2, duration=40.0, rate=RATE, **CLEAN)
    est = paper_dynamic(damping="none").calibrate(cal)
    nominal = np.array(est.report_["nominal_pi"])
    np.testing.assert_allclose(est.pi_[2:], nominal[2:], rtol=2e-3, atol=1.0)  # gravity [kg·m]
    np.testing.assert_allclose(est.pi_[:2], nominal[:2], rtol=0.05)  # inertia terms
    assert 1.0 <= est.condition_number_ < 100
    m = _metrics(est, test)
    assert m["E_mvrms_percent"] < 0.2 and m["E_percent"] < 1.0
    assert m["valid_fraction"] > 0.9


def test_damping_compensation_lowers_mvrms_error_threefold(real):
    none = paper_dynamic(damping="none").calibrate(real["cal0"])
    paper = paper_dynamic(damping="ideal").calibrate([real["cal0"], real["cal475"]], [0.0, 475.0])
    ls = paper_dynamic(damping="ls").calibrate(real["cal475"], 475.0)  # (b): loaded log alone
    e_none = _metrics(none, real["test"])["E_mvrms_percent"]
    e_paper = _metrics(paper, real["test"])["E_mvrms_percent"]
    e_ls = _metrics(ls, real["test"])["E_mvrms_percent"]
    assert e_paper * 3 <= e_none and e_ls * 3 <= e_none
    # the identified C_HC is of the machine file's order (3.9e5 N·s/m on the arm)
    assert 2e5 < paper.friction_arm_[0] < 8e5 and 2e5 < ls.friction_arm_[0] < 8e5


def test_friction_latency_options_improve_on_the_paper(real):
    paper = paper_dynamic().calibrate(real["cal0"])
    best = paper_dynamic(damping="ls", friction="full", latency="identify").calibrate(real["cal0"])
    # synthetic sensors: 60 ms camera latency + half a 30 Hz frame − 1 ms pressure latency
    assert best.latency_s_ == pytest.approx(0.0757, abs=0.01)
    e0 = _metrics(paper, real["test"])
    e1 = _metrics(best, real["test"])
    assert e1["E_mvrms_percent"] < e0["E_mvrms_percent"]
    assert e1["E_percent"] < e0["E_percent"]
    assert e1["within_2sigma"] > 0.8  # payload_sigma is a usable bound


def test_eta_identified_near_one(real):
    """With a model that has what the machine has, the identified η is near its true 1; with
    the paper's bare viscous model η drifts to absorb what the model lacks (Table 1's 0.58 and
    0.69 are such fits)."""
    est = paper_dynamic(
        damping="ls", eta="identify", friction="full", latency="machine", payload_point="nominal"
    ).calibrate([real["cal0"], real["cal475"]], [0.0, 475.0])
    ea, ei = est.report_["eta_identified"]
    assert ea == pytest.approx(1.0, abs=0.03) and ei == pytest.approx(1.0, abs=0.05)
    assert est.eta_ == pytest.approx([ea, ea, ei, ei])
    assert _metrics(est, real["test"])["E_mvrms_percent"] < 1.0
    with pytest.raises(CalibrationError, match="non-zero payload"):
        paper_dynamic(damping="ls", eta="identify").calibrate(real["cal0"])


def test_refuses_logs_that_do_not_excite():
    hold = synthetic_log(payload=0.0, motion="hold", duration=20.0, rate=RATE)
    with pytest.raises(CalibrationError, match="arm needs more motion"):
        paper_dynamic().calibrate(hold)
    lifts = synthetic_log(payload=0.0, motion="lifts", duration=40.0, rate=RATE)
    with pytest.raises(CalibrationError, match="implement needs more motion"):
        paper_dynamic().calibrate(lifts)


def test_validity_gates(real):
    est = paper_dynamic(accel_gate=0.2).calibrate(real["cal0"])
    out = est.estimate(real["test"])
    v = out["valid"].to_numpy()
    assert v.any() and not v.all()
    assert np.all(np.abs(out.loc[v, "acc_arm"]) <= 0.2)
    assert np.all(np.abs(out.loc[v, "denominator"]) >= 0.3 * 9.81 * 2.85)
    assert out.loc[v, "in_range"].all()
    # a state outside the calibrated range is not valid
    df = real["test"].df.copy()
    df.loc[10000:12000, "implement_angle"] = 1.5
    out2 = est.estimate(df)
    assert not out2["valid"].iloc[10500:12000].any()
    assert not out2["in_range"].iloc[10500:12000].any()


def test_payload_cog_along_the_implement():
    cal = synthetic_log(payload=0.0, seed=1, duration=60.0, rate=RATE, **CLEAN)
    test = synthetic_log(payload=800.0, seed=2, duration=40.0, rate=RATE, **CLEAN)
    est = paper_dynamic(damping="none", payload_point="estimate").calibrate(cal)
    out = est.estimate(test)
    x = out["payload_x"].to_numpy()
    assert np.nanmedian(x[len(x) // 2 :]) == pytest.approx(0.50, abs=0.02)  # payload_point x
    assert _metrics(est, test)["E_mvrms_percent"] < 0.5


def test_payload_cog_in_blocks_equals_whole(monkeypatch):
    """The batch payload-COG solve runs in blocks (memory); blocks of 997 samples (not a
    divisor of the log) give the same numbers as one block."""
    import loadtwin.estimation.dynamic as dyn

    cal = synthetic_log(payload=0.0, seed=1, duration=30.0, rate=RATE, **CLEAN)
    test = synthetic_log(payload=800.0, seed=2, duration=20.0, rate=RATE, **CLEAN)
    est = paper_dynamic(damping="none", payload_point="estimate").calibrate(cal)
    whole = est.estimate(test)
    monkeypatch.setattr(dyn, "COG_CHUNK", 997)
    assert len(test.df) > 10 * dyn.COG_CHUNK
    blocks = est.estimate(test)
    for c in ("payload_mass", "payload_x", "valid"):
        np.testing.assert_allclose(
            blocks[c].to_numpy(float), whole[c].to_numpy(float), rtol=1e-12, equal_nan=True
        )


def test_streaming_cost_and_filter_delay(real):
    est = paper_dynamic().calibrate(real["cal0"])
    assert est.filter_delay == pytest.approx(4 / (2 * np.pi * 1.5), rel=1e-12)


def test_sigma_grows_with_the_load_as_the_known_payload_log_shows(real, tmp_path):
    """σ² = σ²_residual + s_load·M̂²: ``s_load_`` comes from the known-payload calibration log
    alone (its squared errors beyond the residual model's variance); an empty log alone gives
    the assumed ``gain_sigma²``. With it, the truth lies inside ±2σ on the loaded test log at least as often as without,
    and no less than 90 % (the accuracy table's honesty bar); σ is unchanged at 0 kg. A file
    written before ``s_load_`` existed loads with 0."""
    empty = DynamicEstimator().calibrate(real["cal0"], 0.0)
    assert empty.s_load_ == pytest.approx(empty.gain_sigma**2)  # the assumed scale uncertainty
    assert DynamicEstimator(gain_sigma=0.0).calibrate(real["cal0"], 0.0).s_load_ == 0.0
    both = DynamicEstimator().calibrate([real["cal0"], real["cal475"]], [0.0, 475.0])
    assert both.s_load_ > 0.0
    out = both.estimate(real["test"])
    v = out["valid"].to_numpy(bool)
    m, s = out["payload_mass"].to_numpy()[v], out["payload_sigma"].to_numpy()[v]
    truth = real["test"].df["true_payload_mass"].to_numpy()[v]
    inside = float(np.mean(np.abs(m - truth) <= 2 * s))
    s_res = np.sqrt(np.maximum(s**2 - both.s_load_ * m**2, 0.0))
    inside_without = float(np.mean(np.abs(m - truth) <= 2 * s_res))
    print(f"inside ±2σ: {inside:.3f} with the load term, {inside_without:.3f} without")
    assert inside >= max(inside_without, 0.9), (inside, inside_without)
    # at 0 kg the load term vanishes: σ is the residual model's
    e0 = both.estimate(real["cal0"])
    v0 = e0["valid"].to_numpy(bool)
    m0, s0 = e0["payload_mass"].to_numpy()[v0], e0["payload_sigma"].to_numpy()[v0]
    assert float(np.median(both.s_load_ * m0**2 / s0**2)) < 0.01
    # batch = stream with the load term (the stream gets every sensor channel the batch read,
    # as the service passes them: the IMU's optional ones too)
    both.reset()
    chans = [k for k in SENSOR_NAMES if k in real["test"].df.columns]
    rows = [
        both.update({"t": t, **{k: real["test"].df[k].iloc[i] for k in chans}})
        for i, t in enumerate(real["test"].df["t"].to_numpy()[:3000])
    ]
    sg = np.array([r["payload_sigma"] for r in rows])
    ok = np.isfinite(sg)
    np.testing.assert_allclose(sg[ok], out["payload_sigma"].to_numpy()[:3000][ok], rtol=1e-9)
    # an older file (no s_load_) loads with 0
    p = both.save(tmp_path / "c.json")
    doc = json.loads(p.read_text())
    del doc["learned"]["s_load_"]
    p.write_text(json.dumps(doc))
    assert DynamicEstimator.load(p).s_load_ == 0.0
