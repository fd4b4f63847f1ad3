"""The assessment pipeline (estimator + stability per sample) and the display adapter.

The estimator here is a fake with the estimators' streaming contract, so that the numbers of
the composition can be checked exactly against the pieces called one by one
(`reference_evaluation`); the real estimators run in tests/test_e2e_browser.py.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from loadtwin.display import DisplayFrame, DisplayGeometry, readout_lines
from loadtwin.display.adapter import (
    DisplayBridge,
    frame_from,
    frame_from_update,
    geometry_from_machine,
)
from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.machine import load_machine
from loadtwin.realtime.packets import Fault, Status, encode_sensor
from loadtwin.realtime.pipeline import (
    RULE_NAMES,
    AssessmentPipeline,
    axle_stop,
    make_rule,
    payload_used,
    reference_evaluation,
    with_compliance,
)
from loadtwin.realtime.service import Pipeline, Service
from loadtwin.realtime.stream import SensorWatchdog
from loadtwin.stability import StatusThresholds

MACHINE = load_machine()


class FakeEstimator:
    """Streaming-contract fake: a fixed payload, valid from sample ``valid_from`` on."""

    def __init__(self, mass: float = 500.0, sigma: float = 15.0, valid_from: int = 0) -> None:
        self.mass, self.sigma, self.valid_from = mass, sigma, valid_from
        self.n = 0
        self.resets = 0

    def update(self, sample: Mapping[str, float]) -> dict[str, Any]:
        self.n += 1
        valid = self.n > self.valid_from
        return {
            "t": sample["t"],
            "payload_mass": self.mass + 3.0,
            "payload_mass_mvrms": self.mass if valid else math.nan,
            "payload_sigma": self.sigma,
            "valid": valid,
        }

    def reset(self) -> None:
        self.resets += 1
        self.n = 0


def sample(t: float = 0.0, **kw: float) -> dict[str, float]:
    s = dict.fromkeys(SENSOR_NAMES, 0.0)
    s.update(t=t, acc_z=9.81, arm_angle=0.2, implement_angle=-0.3, p_arm_cap=8e6, p_arm_rod=1e6)
    s.update(kw)
    return s


def random_samples(n: int, seed: int = 3) -> list[dict[str, float]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        roll, pitch = rng.uniform(-0.15, 0.15, 2)
        out.append(
            sample(
                0.001 * i,
                roll=roll,
                pitch=pitch,
                axle_roll=roll + rng.uniform(-0.2, 0.2),  # on a stop now and then
                arm_angle=rng.uniform(-0.7, 0.7),
                implement_angle=rng.uniform(-1.0, 0.9),
            )
        )
    return out


def test_is_a_pipeline() -> None:
    assert isinstance(AssessmentPipeline(MACHINE, FakeEstimator()), Pipeline)


def test_rules_by_name() -> None:
    assert [make_rule(n, MACHINE).name for n in RULE_NAMES] == list(RULE_NAMES)
    assert make_rule("rated-capacity", MACHINE).factor == 0.5  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="unknown rule"):
        make_rule("nope")


@pytest.mark.parametrize("rule", RULE_NAMES)
def test_numbers_equal_the_pieces(rule: str) -> None:
    """COG, polygon, margins, allowable and tipping mass equal calling the pieces directly
    (the rigid model: compliance off)."""
    est = FakeEstimator(mass=700.0, sigma=20.0)
    pipe = AssessmentPipeline(
        MACHINE, est, rule=rule, k_sigma=2.0, compliance=False, payload="mvrms"
    )
    stops = set()
    for s in random_samples(150):
        r = pipe.process(s)
        ref = reference_evaluation(MACHINE, s, 700.0, 20.0, rule=pipe.rule, k_sigma=2.0)
        stops.add(ref["axle_on_stop"])
        assert r.valid and r.payload_mvrms == 700.0 and r.payload_mass == 703.0
        np.testing.assert_allclose(r.cog, ref["cog"], rtol=0, atol=1e-12)
        assert r.support_polygon is not None
        np.testing.assert_allclose(r.support_polygon, ref["polygon"], rtol=0, atol=1e-12)
        assert tuple(r.margins) == ref["edge_names"]
        np.testing.assert_allclose(list(r.margins.values()), ref["margins"], atol=1e-12)
        assert r.min_margin == pytest.approx(ref["min_margin"], abs=1e-12)
        assert r.extra["critical_edge"] == ref["critical_edge"]
        # the static allowable weight; the result's is never above it (the dynamic measure's,
        # on these random jumps of the loader, is mostly below)
        assert r.allowable_kg <= r.extra["allowable_static_kg"]
        for key, got in (
            ("allowable_kg", r.extra["allowable_static_kg"]),
            ("tipping_mass", r.extra["tipping_mass"]),
            ("load_ratio", r.extra["load_ratio"]),
        ):
            want = ref[key]
            if math.isinf(want):
                assert got == want
            else:
                assert got == pytest.approx(want, rel=1e-9, abs=1e-9), key
        assert r.status in ("ok", "warning", "danger")
    assert stops >= {None, "left", "right"}  # the three polygon modes were exercised


@pytest.mark.parametrize("rule", RULE_NAMES)
def test_compliance_streaming_equals_batch(rule: str) -> None:
    """With the compliance (the default) the pipeline's tipping mass, allowable weight and load
    ratio equal ``VehicleStability.evaluate_log`` on the same samples and payload (the same
    decimation rule); the margins and COG are still the rigid pieces'."""
    import pandas as pd

    from loadtwin.stability import VehicleStability

    rng = np.random.default_rng(8)
    data, t = [], 0.0
    for _ in range(6):  # 6 poses held for 0.2 s each, sensor noise on top
        pose = sample(
            roll=rng.uniform(-0.1, 0.1),
            pitch=rng.uniform(-0.1, 0.1),
            arm_angle=rng.uniform(-0.6, 0.6),
            implement_angle=rng.uniform(-0.8, 0.8),
        )
        pose["axle_roll"] = pose["roll"]
        for _ in range(200):
            s = dict(pose, t=t)
            for c in ("pitch", "roll", "arm_angle", "implement_angle"):
                s[c] += rng.normal(0.0, 0.002)
            data.append(s)
            t += 0.001
    pipe = AssessmentPipeline(
        MACHINE, FakeEstimator(mass=900.0, sigma=25.0), rule=rule, payload="mvrms"
    )
    res = [pipe.process(s) for s in data]
    df = pd.DataFrame(data)
    used = np.array([r.extra["payload_used"] for r in res])
    out = VehicleStability(MACHINE, pipe.rule).evaluate_log(df, used, 25.0)
    for i, r in enumerate(res):
        assert r.extra["tipping_mass"] == pytest.approx(out["tipping_mass"][i], rel=1e-9)
        assert r.extra["tipping_mass"] <= r.extra["tipping_mass_rigid"]  # k <= 1
        static = r.extra["allowable_static_kg"]
        assert static == pytest.approx(out["allowable_kg"][i], rel=1e-9, abs=1e-9)
        assert r.allowable_kg <= static
        assert r.extra["load_ratio"] == pytest.approx(out["load_ratio"][i], rel=1e-9)
        ref = reference_evaluation(MACHINE, data[i], 900.0, 25.0, rule=pipe.rule)
        np.testing.assert_allclose(list(r.margins.values()), ref["margins"], atol=1e-12)
        assert r.extra["tipping_mass_rigid"] == pytest.approx(ref["tipping_mass"], rel=1e-9)
    lower = [r.extra["tipping_mass"] < r.extra["tipping_mass_rigid"] for r in res]
    assert np.mean(lower) > 0.6  # one pose tips sideways, where the model would gain: capped
    cache = pipe.stability.compliance_cache
    assert cache is not None and 6 <= cache.refreshes <= 1.2 / 0.05 + 1


def test_axle_stop_convention() -> None:
    """Chassis rolled left-side-down relative to the axle rests on the front-left wheel."""
    stop = MACHINE.spec.front_axle.roll_stop
    assert axle_stop(MACHINE, -stop - 0.01, 0.0) == "left"
    assert axle_stop(MACHINE, stop + 0.01, 0.0) == "right"
    assert axle_stop(MACHINE, 0.05, 0.0) is None


def test_conservative_payload_drives_allowable() -> None:
    """allowable = capacity − (m + k·σ): a larger sigma lowers it by k·Δσ exactly."""
    s = sample(1.0, arm_angle=0.4)
    a = AssessmentPipeline(
        MACHINE, FakeEstimator(600.0, 10.0), k_sigma=2.0, payload="mvrms"
    ).process(s)
    b = AssessmentPipeline(
        MACHINE, FakeEstimator(600.0, 60.0), k_sigma=2.0, payload="mvrms"
    ).process(s)
    cap = a.extra["tipping_mass"]
    assert a.allowable_kg == pytest.approx(cap - 620.0)
    assert b.allowable_kg == pytest.approx(cap - 720.0)
    assert a.extra["load_ratio"] == pytest.approx(620.0 / cap)


def test_unknown_before_valid_payload() -> None:
    pipe = AssessmentPipeline(MACHINE, FakeEstimator(valid_from=5), hold_s=0.0)
    out = [pipe.process(sample(0.01 * i)) for i in range(10)]
    for r in out[:5]:
        assert r.status == "unknown" and not r.valid
        assert math.isnan(r.min_margin) and math.isnan(r.allowable_kg)
        assert np.isnan(r.cog).all() and r.support_polygon is None and r.margins == {}
    for r in out[5:]:
        assert r.status != "unknown" and r.valid and np.isfinite(r.cog).all()


@pytest.mark.parametrize("channel", ["pitch", "roll", "axle_roll", "arm_angle", "implement_angle"])
def test_unknown_on_nan(channel: str) -> None:
    """A NaN attitude or angle is a sensor fault: unknown, then back once the data is good."""
    pipe = AssessmentPipeline(MACHINE, FakeEstimator())
    before = pipe.process(sample(0.0)).status
    assert before != "unknown"
    r = pipe.process(sample(0.001, **{channel: math.nan}))
    assert r.status == "unknown" and r.extra["sensor_fault"]
    assert math.isnan(r.min_margin) and np.isnan(r.cog).all()
    assert pipe.process(sample(0.002)).status == before


@pytest.mark.parametrize("channel", ["acc_x", "acc_y", "acc_z"])
def test_unknown_on_nan_specific_force_with_the_dynamic_measure(channel: str) -> None:
    """With the dynamic measure (the default) a NaN specific force, or a sample without it, is
    a sensor fault too: the measure would otherwise go on with the last good value held (a
    braking it no longer sees). Without the measure the IMU's acceleration is not used."""
    pipe = AssessmentPipeline(MACHINE, FakeEstimator())
    before = pipe.process(sample(0.0)).status
    r = pipe.process(sample(0.001, **{channel: math.nan}))
    assert r.status == "unknown" and r.extra["sensor_fault"] and math.isnan(r.allowable_kg)
    missing = sample(0.002)
    del missing[channel]
    assert pipe.process(missing).status == "unknown"
    assert pipe.process(sample(0.003)).status == before
    static = AssessmentPipeline(MACHINE, FakeEstimator(), dynamic=False)
    static.process(sample(0.0))
    r = static.process(sample(0.001, **{channel: math.nan}))
    assert r.status != "unknown" and not r.extra.get("sensor_fault", False)


def test_unknown_on_nan_payload() -> None:
    class NanEstimator(FakeEstimator):
        def update(self, s: Mapping[str, float]) -> dict[str, Any]:
            return {**super().update(s), "payload_mass_mvrms": math.nan}

    r = AssessmentPipeline(MACHINE, NanEstimator(), hold_s=0.0, payload="mvrms").process(sample())
    assert r.status == "unknown" and math.isnan(r.allowable_kg)
    # the conservative default falls back on the per-sample estimate; NaN in both: unknown
    r = AssessmentPipeline(MACHINE, NanEstimator(), hold_s=0.0).process(sample())
    assert r.status != "unknown" and r.extra["payload_used"] == 503.0

    class BothNan(NanEstimator):
        def update(self, s: Mapping[str, float]) -> dict[str, Any]:
            return {**super().update(s), "payload_mass": math.nan}

    r = AssessmentPipeline(MACHINE, BothNan(), hold_s=0.0).process(sample())
    assert r.status == "unknown" and math.isnan(r.allowable_kg)


def test_payload_used_is_the_larger_estimate() -> None:
    """The default ``payload="conservative"``: the larger of the per-sample estimate and the
    moving window, so that neither a fill (the window lags) nor a dump (the per-sample
    estimate drops first) makes the stability optimistic."""
    assert payload_used("conservative", 2000.0, 0.0) == 2000.0  # just filled
    assert payload_used("conservative", 0.0, 2000.0) == 2000.0  # just dumped
    assert payload_used("conservative", math.nan, 700.0) == 700.0
    assert payload_used("conservative", 700.0, math.nan) == 700.0
    assert math.isnan(payload_used("conservative", math.nan, math.nan))
    assert payload_used("mvrms", 2000.0, 0.0) == 0.0
    assert payload_used("instant", 0.0, 2000.0) == 0.0

    class Filling(FakeEstimator):  # the window still reads the empty bucket
        def update(self, s: Mapping[str, float]) -> dict[str, Any]:
            return {**super().update(s), "payload_mass": 2000.0, "payload_mass_mvrms": 100.0}

    s = sample(0.0, arm_angle=0.3)
    cons = AssessmentPipeline(MACHINE, Filling(sigma=20.0)).process(s)
    lag = AssessmentPipeline(MACHINE, Filling(sigma=20.0), payload="mvrms").process(s)
    assert cons.extra["payload_used"] == 2000.0 and lag.extra["payload_used"] == 100.0
    assert cons.allowable_kg == pytest.approx(cons.extra["tipping_mass"] - 2040.0)
    # 1900 kg more payload; the compliance correction (from the payload used) moves the
    # tipping mass by a few % between the two
    assert cons.allowable_kg < lag.allowable_kg - 1500.0
    assert cons.extra["load_ratio"] > 10.0 * lag.extra["load_ratio"]
    with pytest.raises(ValueError, match="conservative"):
        AssessmentPipeline(MACHINE, Filling(), payload="median")  # type: ignore[arg-type]


def test_a_growing_load_is_led_by_the_estimates_lag() -> None:
    """While the load grows the per-sample estimate, lagging by its ``estimate_lag`` τ, reads
    low by τ·ṁ; the payload used puts that back (the rise lead), and only while it rises."""
    tau, rate, dt = 0.5, 150.0, 1e-3

    class Lagging(FakeEstimator):  # exactly τ behind a load that grows from t = 1 s to 4 s
        estimate_lag, dt_ = tau, dt

        def update(self, s: Mapping[str, float]) -> dict[str, Any]:
            m = 500.0 + rate * min(max(s["t"] - tau - 1.0, 0.0), 3.0)
            return {**super().update(s), "payload_mass": m, "payload_mass_mvrms": 500.0}

    def true(t: float) -> float:
        return 500.0 + rate * min(max(t - 1.0, 0.0), 3.0)

    led = AssessmentPipeline(MACHINE, Lagging())
    bare = AssessmentPipeline(MACHINE, Lagging(), lead=False)
    for i in range(7000):
        t = i * dt
        s = sample(t, arm_angle=0.3)
        a, b = led.process(s), bare.process(s)
        used, lead = a.extra["payload_used"], a.extra["payload_lead"]
        assert b.extra["payload_used"] == pytest.approx(true(t - tau), abs=1e-9)
        if 1.0 + 3 * tau + dt < t < 4.0 + tau:  # the estimate rose for 2τ: the lead is exact
            assert lead == pytest.approx(tau * rate, rel=1e-6)
            # = the load while it grows; above it for τ once it stops (the safe side)
            assert used == pytest.approx(max(true(t), true(t - tau) + tau * rate), rel=1e-9)
        elif t < 1.0 + tau or t > 4.0 + 3 * tau:  # before the estimate rises, 2τ after it stops
            assert lead == 0.0 and used == pytest.approx(true(t - tau), abs=1e-9)
        assert used >= b.extra["payload_used"] and lead <= tau * rate * (1.0 + 1e-9)


def test_the_dynamic_measure_is_the_streams_every_n_samples() -> None:
    """The pipeline's dynamic outputs (``fa_min_theta``, ``time_to_tip_s``, the dynamic load
    ratios) are the dynamic stream's (:meth:`DynamicStability.stream`) evaluated every
    ``dynamic_every`` samples with the conservative payload ``m + lead + k·σ`` (``m + lead``
    the estimate's moving mean and its lead, ``payload_dynamic``; of a constant estimate, the
    estimate), held in between; ``dynamic=False``: no such keys."""
    from loadtwin.stability import VehicleStability
    from loadtwin.stability.dynamic import DynamicStability

    rng = np.random.default_rng(5)
    rows = []
    for i in range(600):  # the arm swinging, the chassis braking a little
        t = 1e-3 * i
        rows.append(
            sample(
                t,
                arm_angle=0.2 + 0.3 * math.sin(2.0 * t),
                implement_angle=-0.3,
                acc_x=-0.5 * t + rng.normal(0.0, 0.01),
            )
        )
    pipe = AssessmentPipeline(MACHINE, FakeEstimator(600.0, 10.0), dynamic=True, dynamic_every=5)
    st = DynamicStability(VehicleStability(MACHINE, compliance=False)).stream(
        1e-3, every=5, horizon_s=pipe.horizon_s
    )
    last = None
    for i, s in enumerate(rows, start=1):
        r = pipe.process(s)
        st.update(s)
        if i % 5 == 0:  # with the static assessment's compliance factor of that sample
            last = with_compliance(
                st.evaluate(s, r.extra["payload_dynamic"] + 2.0 * r.payload_sigma),
                r.extra["tipping_mass"],
                r.extra["tipping_mass_rigid"],
            )
            assert 0.0 < last["fa_compliance"] <= 1.0
            assert r.extra["payload_dynamic"] == pytest.approx(r.extra["payload_used"], rel=1e-12)
        if last is not None:
            for k in (
                "fa_min_theta",
                "fa_edge",
                "time_to_tip_s",
                "fa_tipping_mass",
                "fa_load_ratio",
                "fa_load_ratio_predicted",
                "fa_compliance",
            ):
                assert r.extra[k] == last[k], k
    assert math.isfinite(r.extra["fa_min_theta"]) and r.extra["fa_edge"]
    off = AssessmentPipeline(MACHINE, FakeEstimator(), dynamic=False).process(rows[0]).extra
    assert "fa_min_theta" not in off


def test_hold_last_valid_payload() -> None:
    """An invalid estimate keeps the last valid payload for hold_s, then unknown."""

    class Flaky(FakeEstimator):
        def update(self, s: Mapping[str, float]) -> dict[str, Any]:
            row = super().update(s)
            if s["t"] >= 1.0:
                row.update(valid=False, payload_mass_mvrms=9999.0)
            return row

    pipe = AssessmentPipeline(MACHINE, Flaky(mass=400.0), hold_s=0.5, payload="mvrms")
    pipe.process(sample(0.9))
    r = pipe.process(sample(1.2))
    assert r.status != "unknown" and r.extra["payload_held"] and r.extra["payload_used"] == 400.0
    assert not r.valid and r.payload_mvrms == 9999.0  # the estimator's own numbers pass through
    r = pipe.process(sample(1.5))
    assert r.status == "unknown" and not r.extra["payload_held"]


def test_status_hysteresis_and_danger() -> None:
    """A heavy load raised high is danger at once; lowering it clears only after the hold."""
    # Load-ratio thresholds only (the margin to the stability triangle's side edges is small
    # on this machine even unloaded).
    th = StatusThresholds(margin_warning=None, margin_danger=None, hold_time=0.5)
    pipe = AssessmentPipeline(MACHINE, FakeEstimator(mass=2900.0, sigma=20.0), thresholds=th)
    assert pipe.process(sample(0.0, arm_angle=0.6)).status == "warning"  # arm high: ratio 0.68
    assert pipe.process(sample(0.1, arm_angle=-0.2)).status == "danger"  # load forward and low
    pipe.estimator.mass = 100.0  # type: ignore[attr-defined]
    assert pipe.process(sample(0.2, arm_angle=-0.2)).status == "danger"  # hold
    assert pipe.process(sample(0.8, arm_angle=-0.2)).status == "ok"


def test_time_going_back_resets() -> None:
    est = FakeEstimator()
    pipe = AssessmentPipeline(MACHINE, est)
    for i in range(5):
        assert pipe.process(sample(10.0 + i)).status != "unknown"
    assert pipe.process(sample(0.0)).status != "unknown"  # not stuck at unknown
    assert est.resets == 1


def test_in_service_status_and_faults() -> None:
    """Through the service: status code and the invalid-estimate fault bit."""
    pipe = AssessmentPipeline(MACHINE, FakeEstimator(valid_from=2))
    svc = Service(pipe, SensorWatchdog(freeze_times=dict.fromkeys(SENSOR_NAMES)))
    res = []
    for i in range(4):
        vals = [sample(0.001 * i)[n] for n in SENSOR_NAMES]
        r = svc.handle(encode_sensor(i, 0.001 * i, vals), recv_time=float(i) * 0.001)
        assert r is not None
        res.append(r)
    assert res[0].status is Status.UNKNOWN and Fault.INVALID_ESTIMATE in res[0].faults
    assert res[3].status is not Status.UNKNOWN and res[3].faults == Fault.NONE
    assert math.isfinite(res[3].allowable_kg) and res[3].cog[2] > 0.5


def test_benchmark_per_sample(capsys: pytest.CaptureFixture[str]) -> None:
    """Prints the pipeline's own cost per sample (trivial estimator); no timing assertion."""
    samples = random_samples(200)
    # The twin's IMU is 100 Hz: the attitude changes every 10th sample at 1 kHz.
    held = [
        dict(
            s,
            roll=samples[i // 10 * 10]["roll"],
            pitch=samples[i // 10 * 10]["pitch"],
            axle_roll=samples[i // 10 * 10]["axle_roll"],
        )
        for i, s in enumerate(samples)
    ]
    figures = {}
    for name, data in (("attitude every sample", samples), ("attitude at 100 Hz", held)):
        for compliance in (False, True):
            pipe = AssessmentPipeline(MACHINE, FakeEstimator(), compliance=compliance)
            n = 0
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 0.3:
                for s in data:
                    pipe.process(s)
                n += len(data)
            key = f"{name}, compliance {'on' if compliance else 'off'}"
            figures[key] = (time.perf_counter() - t0) / n * 1e6
    with capsys.disabled():
        for name, us in figures.items():
            print(f"\n[benchmark] AssessmentPipeline.process, {name}: {us:.1f} µs/sample")


# ------------------------------------------------------------------------------ adapter
def test_geometry_from_machine() -> None:
    g = geometry_from_machine(MACHINE)
    assert isinstance(g, DisplayGeometry)
    assert g.implement_width == MACHINE.spec.loader.implement.width
    assert g.wheel_widths[2] == MACHINE.spec.wheels.rl.width


def test_frame_from_geometry() -> None:
    """World poses from the kinematics: chord length a3, wheels, zone on the ground, COG."""
    s = sample(2.0, roll=0.05, pitch=-0.04, axle_roll=0.02, arm_angle=0.3, implement_angle=-0.4)
    r = AssessmentPipeline(MACHINE, FakeEstimator()).process(s)
    f = frame_from(MACHINE, s, r)
    assert isinstance(f, DisplayFrame)
    R = f.chassis_rotation
    A, B = f.arm_pivot, f.implement_pivot
    assert np.linalg.norm(B - A) == pytest.approx(MACHINE.a3)
    # the chord's angle above the chassis x axis is phi = arm_angle (sign 1, zero 0)
    d = R.T @ (B - A)
    assert math.atan2(d[2], d[0]) == pytest.approx(0.3)
    # implement x axis in the chassis frame at phi + theta4
    ex = R.T @ f.implement_rotation[:, 0]
    assert math.atan2(ex[2], ex[0]) == pytest.approx(0.3 - 0.4)
    np.testing.assert_allclose(R.T @ f.wheel_centers[2], MACHINE.spec.wheels.rl.center, atol=1e-12)
    np.testing.assert_allclose(f.cog, r.cog)
    assert f.support_polygon.shape == (len(r.margins), 3)
    assert np.abs(f.support_polygon[:, 2]).max() < 0.2  # near the ground
    assert f.status == r.status and f.t == 2.0
    assert f.payload_mvrms == r.payload_mvrms and f.margins == dict(r.margins)


def test_frame_without_numbers() -> None:
    r = AssessmentPipeline(MACHINE, FakeEstimator(valid_from=10), hold_s=0).process(sample())
    f = frame_from(MACHINE, None, r)  # angles taken from the result
    assert f.status == "unknown" and np.isnan(f.cog).all() and f.support_polygon.shape[0] == 0


def test_frame_instant_payload_only_while_valid() -> None:
    """The per-sample estimate ("Payload (instant)") is ``n/a`` while the estimator reports
    not valid (settling, or a stretch it flags), though it still carries a figure; the same
    estimator's valid sample shows it."""
    pipe = AssessmentPipeline(MACHINE, FakeEstimator(valid_from=1), hold_s=0)
    r = pipe.process(sample(0.0))
    assert not r.valid and math.isfinite(r.payload_mass)
    f = frame_from(MACHINE, None, r)
    assert math.isnan(f.payload_mass) and "Payload (instant): n/a" in readout_lines(f)
    r = pipe.process(sample(0.001))
    assert r.valid
    f = frame_from(MACHINE, None, r)
    assert f.payload_mass == r.payload_mass and "Payload (instant): 503 kg" in readout_lines(f)


class FakeDisplay:
    def __init__(self) -> None:
        self.frames: list[DisplayFrame] = []

    def update(self, frame: DisplayFrame) -> None:
        self.frames.append(frame)


def test_display_bridge_throttles_and_follows_status() -> None:
    pipe = AssessmentPipeline(MACHINE, FakeEstimator(valid_from=3))
    svc = Service(pipe, SensorWatchdog(freeze_times=dict.fromkeys(SENSOR_NAMES)))
    now = [0.0]
    disp = FakeDisplay()
    bridge = DisplayBridge(MACHINE, disp, rate_hz=10.0, clock=lambda: now[0])
    for i in range(300):  # 1 kHz for 0.3 s
        now[0] = 0.001 * i
        vals = [sample(0.001 * i)[n] for n in SENSOR_NAMES]
        svc.handle(encode_sensor(i, 0.001 * i, vals), recv_time=now[0])
        assert svc.last_update is not None
        bridge(svc.last_update)
    assert bridge.calls == 300
    # first frame, the status change unknown -> ok at sample 3, then every 0.1 s
    assert 4 <= bridge.frames <= 6
    assert disp.frames[0].status == "unknown" and disp.frames[1].status != "unknown"
    # a stale tick turns the display to unknown with the banner, last numbers kept
    now[0] = 1.0
    assert svc.tick(now[0]) is not None and svc.last_update is not None
    bridge(svc.last_update)
    last = disp.frames[-1]
    assert last.status == "unknown" and last.sensor_fault and "stale" in last.fault_text
    assert math.isfinite(last.payload_mvrms)


def test_frame_from_update_without_pipeline() -> None:
    svc = Service(AssessmentPipeline(MACHINE, FakeEstimator()))
    svc.handle(encode_sensor(0, 0.0, [sample()[n] for n in SENSOR_NAMES]), recv_time=0.0)
    up = svc.last_update
    assert up is not None
    f = frame_from_update(MACHINE, up)
    assert f is not None and f.status == up.result.status.name.lower() != "unknown"
    assert not f.sensor_fault


def test_display_bridge_flickering_status_is_bounded() -> None:
    """A status alternating on every packet does not make the bridge build every packet."""

    class Flicker(FakeEstimator):
        def update(self, s: Mapping[str, float]) -> dict[str, Any]:
            return {**super().update(s), "valid": self.n % 2 == 0}

    svc = Service(
        AssessmentPipeline(MACHINE, Flicker(), hold_s=0.0),
        SensorWatchdog(freeze_times=dict.fromkeys(SENSOR_NAMES)),
    )
    now = [0.0]
    bridge = DisplayBridge(MACHINE, FakeDisplay(), rate_hz=10.0, clock=lambda: now[0])
    statuses = set()
    for i in range(1000):  # 1 kHz for 1 s
        now[0] = 0.001 * i
        vals = [sample(0.001 * i)[n] for n in SENSOR_NAMES]
        svc.handle(encode_sensor(i, 0.001 * i, vals), recv_time=now[0])
        assert svc.last_update is not None
        statuses.add(svc.last_update.result.status)
        bridge(svc.last_update)
    assert len(statuses) == 2
    assert bridge.frames <= 1000 * 0.001 / 0.005 + 1  # one per 5 ms at most
