"""Stability validated on the MuJoCo twin: tip test, COG against the truth, Force-Angle with
inertial forces. A representative subset; the full 18-case table is generated into
docs/stability.md by ``python -m loadtwin.studies.stability_validation --write docs/stability.md``."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from loadtwin.dynamics.com import attitude_matrix
from loadtwin.machine import load_machine
from loadtwin.stability import VehicleStability, support_polygon
from loadtwin.stability.dynamic import DynamicStability
from loadtwin.stability.report import cog_error, first_lift, lifted_wheels
from loadtwin.studies.stability_validation import (
    K_SIGMA,
    TipCase,
    fixed_contacts,
    run_tip_case,
    tip_table,
    validate_tip,
)
from loadtwin.twin.simulate import Twin
from loadtwin.twin.variants import twin_machine

G = 9.81


@pytest.fixture(scope="module")
def machine():
    return load_machine("reference")


# --- pure helpers -------------------------------------------------------------------------
def test_lifted_wheels_per_edge(machine):
    vs = VehicleStability(machine)
    poly = vs.polygon(0.0, 0.0, 0.0)
    assert lifted_wheels(poly, "front-left") == ("rr",)
    assert lifted_wheels(poly, "front-right") == ("rl",)
    assert lifted_wheels(poly, "rear") == ("fl", "fr")
    contacts, pivot = vs.contacts_world(0.0, 0.0, 0.0)
    quad = support_polygon(contacts, pivot, "left")
    assert lifted_wheels(quad, "front") == ("rl", "rr")
    assert lifted_wheels(quad, "left") == ("fr", "rr")
    assert lifted_wheels(quad, "right") == ("fl", "rl")


def test_first_lift_skips_contact_chatter():
    """Single-sample zeros (the twin's contact chatter) are not a lift-off; 20 ms are."""
    n = 1000
    fz = np.full(n, 5000.0)
    fz[100:400:2] = 0.0  # chatter: every other sample
    fz[700:] = 0.0  # the real lift-off
    df = pd.DataFrame({"t": np.arange(n) * 1e-3, "true_fz_rl": fz, "true_fz_rr": np.full(n, 1e4)})
    assert first_lift(df, ("rl", "rr")) == (700, "rl")
    assert first_lift(df, ("rr",)) is None


def _static_log(machine, pitch, roll, arm, imp, acc=None, n=400):
    R = attitude_matrix(roll, pitch)
    f = R.T @ np.array([0.0, 0.0, G]) if acc is None else np.asarray(acc, float)
    cols = {
        "t": np.arange(n) * 1e-3,
        "pitch": pitch,
        "roll": roll,
        "axle_roll": roll,
        "arm_angle": arm,
        "implement_angle": imp,
        "acc_x": f[0],
        "acc_y": f[1],
        "acc_z": f[2],
    }
    return pd.DataFrame({k: np.broadcast_to(v, (n,)) for k, v in cols.items()})


def test_force_angle_at_rest_is_static(machine):
    """Machine at rest (specific force = gravity, no loader motion): the Force-Angle with
    inertia equals the gravity-only one, and is zero where the static margin is zero (the
    rigid tipping payload: the margin of the current attitude)."""
    vs = VehicleStability(machine, compliance=False)
    dyn = DynamicStability(vs)
    for pitch, roll in [(0.0, 0.0), (0.17, 0.0), (0.0, 0.17)]:
        df = _static_log(machine, pitch, roll, 0.3, 0.2)
        m_tip = float(vs.evaluate(pitch, roll, roll, 0.3, 0.2, 0.0).allowable.tipping_mass)
        for m in (0.0, 0.5 * m_tip, m_tip):
            o = dyn.evaluate_log(df, m)
            np.testing.assert_allclose(o["fa_min_theta"], o["fa_static_min_theta"], atol=1e-9)
        assert o["fa_min_theta"][-1] == pytest.approx(0.0, abs=1e-9)  # at the tipping payload


def test_braking_tips_forward(machine):
    """A chassis decelerating at 2 m/s² (specific force −2 m/s² in x) moves the net force
    forward: the Force-Angle of the front edges drops below the static one."""
    vs = VehicleStability(machine)
    df = _static_log(machine, 0.0, 0.0, 0.3, 0.2, acc=(-2.0, 0.0, G))
    o = DynamicStability(vs).evaluate_log(df, 1000.0)
    assert o["fa_edge"][-1] in ("front-left", "front-right")
    assert o["fa_min_theta"][-1] < o["fa_static_min_theta"][-1] - 0.05


def test_dynamic_stream_equals_the_batch(machine):
    """``DynamicStability.stream`` (one sample at a time, for the streaming pipeline) gives the
    batch's Force-Angle on a twin work cycle: the loader moving with a payload, the chassis
    rocking on its tyres."""
    tw = Twin(machine, "work-cycle", payload=800.0, seed=0)
    df = tw.run(4.0).df
    pm = df["true_payload_mass"].to_numpy(float)
    ds = DynamicStability(VehicleStability(machine))
    batch = ds.evaluate_log(df, pm)
    st = ds.stream(1e-3)
    rows = df.to_dict("records")
    got = [st.step(r, m) for r, m in zip(rows, pm, strict=True)]
    for key in ("fa_min_theta", "fa_static_min_theta"):
        np.testing.assert_allclose([g[key] for g in got], batch[key], rtol=1e-9, atol=1e-12)
    assert [g["fa_edge"] for g in got] == list(batch["fa_edge"])
    # the loader's motion moves the dynamic measure away from the static one
    assert np.abs(batch["fa_min_theta"] - batch["fa_static_min_theta"]).max() > 1e-3


def test_time_to_tip_extrapolates_the_falling_force_angle(machine):
    """Braking harder and harder (the specific force along −x growing at 2 m/s³): the
    Force-Angle of the front edges falls; the stream's time to tip, θ/(−θ̇), points at the
    instant its θ reaches 0 (within 10 % of the time left, a second ahead), is infinite while θ
    holds and 0 once it is reached."""
    n = 6000
    df = _static_log(machine, 0.0, 0.0, 0.3, 0.2, n=n)
    t = df["t"].to_numpy(float)
    df["acc_x"] = -2.0 * np.clip(t - 1.0, 0.0, None)  # braking from t = 1 s
    st = DynamicStability(VehicleStability(machine)).stream(1e-3)
    out = [st.step(r, 1000.0) for r in df.to_dict("records")]
    theta = np.array([o["fa_min_theta"] for o in out])
    ttt = np.array([o["time_to_tip_s"] for o in out])
    assert np.isinf(ttt[900])  # holding
    i0 = int(np.flatnonzero(theta <= 0.0)[0])  # the stream's θ reaches 0
    assert ttt[i0] == 0.0
    i = i0 - 1000  # a second before
    assert np.isfinite(ttt[i]) and ttt[i] == pytest.approx((i0 - i) * 1e-3, rel=0.10)


# --- the tip test ----------------------------------------------------------------------------
LEVEL = TipCase(0.1, "level", 0.0)
NOSE_DOWN = TipCase(-0.4, "nose-down 10°", 0.0)
BALLAST_HIGH = TipCase(0.6, "level", 1000.0)
ROLL = TipCase(0.1, "roll 10°", 0.0)  # front wheels free (the validation's choice on a roll slope)


FIXED = fixed_contacts("reference")
"""The reference without its contact-patch stiffnesses: the default twin's linear tyres hold
their contacts fixed under the chassis, so the compliance model's structure is checked on it
with fixed contacts (the same twin: the twin does not read those fields)."""


@pytest.fixture(scope="module")
def tip_results():
    """Three representative cases, known payload (the built-in, arm-locked tip test), the
    model with fixed contacts (:data:`FIXED`)."""
    return [run_tip_case(c, machine=FIXED)[0] for c in (LEVEL, NOSE_DOWN, BALLAST_HIGH)]


def test_the_contact_patches_keep_the_operator_safe_on_real_tyres(tip_results):
    """The tyres carry a slope's downhill force in their contact patches, and the chassis moves
    over its contacts toward the tip line as the load grows. On the twin with progressive tyres
    (which have that compliance) nose-down, the operator's tipping payload with the contacts
    fixed is too high (the unsafe side: the gap docs/stability.md reports); with the machine
    file's contact-patch stiffnesses (the default) it is at most 1 % above the twin's and
    within 3 % below. On the default twin (contacts fixed by its tyres) the stiffnesses only
    lower the prediction, by less than 5 %: the safe side."""
    tyres = twin_machine(load_machine("reference"), "tyres")
    slid, _ = run_tip_case(NOSE_DOWN, machine=tyres)
    fixed, _ = run_tip_case(NOSE_DOWN, machine=fixed_contacts(tyres))
    assert slid.twin_tip == fixed.twin_tip  # the same twin
    assert fixed.error() > 0.01, fixed
    assert -0.03 < slid.error() <= 0.01, slid
    linear, _ = run_tip_case(NOSE_DOWN)
    base = tip_results[1]  # NOSE_DOWN, contacts fixed
    assert linear.twin_tip == base.twin_tip
    assert -0.05 < linear.error() < base.error()


def test_tip_geometry_and_compliance_within_2_percent(tip_results):
    """Where the static model holds physically (forward tipping: level and nose-down ground),
    the stability geometry, the COG and the compliance model together predict the twin's tip
    from the ramp-start readings within 2 % (the twin's as-built machine)."""
    for r in tip_results:
        assert r.twin_tip is not None and r.twin_wheel in r.lifted
        assert abs(r.error(r.compliant_as_built)) < 0.02, r


def test_roll_tip_with_free_front_wheels():
    """On the 10° roll slope, with free-rolling front wheels (rear axle braked: the chassis can
    turn about the downhill-rear-contact–pivot axis), the twin follows the floating-axle
    stability triangle: the uphill rear wheel lifts at the as-built compliance model's tipping
    payload within 2 % (with braked front tyres it stood on three wheels for ~1000 kg more),
    and the braked rear wheels hold the machine on the slope up to the tip."""
    assert ROLL.wheels == "free" and ROLL.overrides["front_wheels"] == "free"
    r, df = run_tip_case(ROLL, machine=FIXED)
    assert r.twin_tip is not None and r.twin_wheel == "rl" and r.twin_wheel in r.lifted
    assert abs(r.error(r.compliant_as_built)) < 0.02, r
    assert abs(r.error()) < 0.02, r  # the operator's, machine as weighed
    i_tip = int(np.searchsorted(df["t"].to_numpy(float), r.twin_tip_t))
    for ax in ("x", "y"):  # [m] no creep or roll-away before the tip
        c = df[f"true_chassis_{ax}"].to_numpy(float)
        assert abs(c[i_tip] - c[0]) < 0.02


def test_tip_prediction_errors_explained(tip_results):
    """The rigid prediction from the ramp start (compliance off) overestimates the tipping
    payload: the chassis pitches nose-down on its tyres and suspension as the load grows. The
    compliance model predicts that pitch and lowers the prediction; what it leaves is within
    the as-built machine's own 2 %."""
    for r in tip_results:
        assert r.pitch_change > 0.03  # [rad] nose-down while the load grows
        assert r.pitch_change_predicted == pytest.approx(r.pitch_change, rel=0.15)
        assert r.error() < r.error(r.rigid)
        assert abs(r.error() - r.error(r.compliant_as_built)) < 0.02
    level, _, high = tip_results
    assert level.error(level.rigid) > 0.05 and high.error(high.rigid) > 0.15  # +11 %, +25 %


def test_operator_prediction_with_the_weighed_machine(tip_results):
    """What the operator is shown (``VehicleStability`` with the machine file as weighed on the
    twin's wheel scales, compliance on by default, from the ramp-start readings) is the
    validated compliance model and predicts the twin's tip within 2 %; the drawing alone (the
    nominal file) is +2.5 … +2.8 % too high on this machine as built (seed 0, 4 % lighter and
    7 cm further back in its chassis COG than drawn: found by the weighing)."""
    for r in tip_results:
        assert r.predicted == pytest.approx(r.compliant, rel=1e-9)
        assert abs(r.error()) < 0.02, r
        assert r.error(r.drawing) > 0.02
        assert abs(r.error()) < abs(r.error(r.drawing))
        assert r.weighing["chassis_mass_kg"]["fitted"] < r.weighing["chassis_mass_kg"]["file"]


def test_tip_with_estimated_payload():
    """The estimated payload (dynamic estimator calibrated on the twin's calibration log)
    shifts the predicted tip by the conservative payload's error (m̂ + lead + 2σ, what the
    allowable weight is computed from; the lead: the estimate's lag times its rise, while the
    load grows at the ramp's rate); its error at the tip is within 3σ, and the allowable weight
    reaches 0 no later than 1 % above the twin's tip (issue 17, item 4)."""
    (r,) = validate_tip([LEVEL], estimate=True)
    e = r.estimated
    assert e is not None and "skipped" not in e
    assert abs(e["error"]) < 3.0 * e["sigma"]
    err_est = (e["tip"] - e["twin_tip"]) / e["twin_tip"]
    err_known = (r.predicted - e["twin_tip"]) / e["twin_tip"]
    cons = e["error"] + e["lead"] + K_SIGMA * e["sigma"]
    ramp = 150.0  # [kg/s] the tip-test scenario's growth
    assert 0.5 * ramp * e["lag"] < e["lead"] < 1.5 * ramp * e["lag"]  # ≈ τ·ṁ (noisy slope)
    assert abs(err_est - err_known) <= abs(cons) / e["twin_tip"] + 0.005
    assert e["tip"] <= 1.01 * e["twin_tip"], e
    md = tip_table([r])
    assert md.count("\n") == 3 and "level" in md


@pytest.mark.parametrize("block", ["tip-table", "tip-table-tyres"])
def test_generated_tip_table_never_allows_more_than_the_twin_carries(block: str):
    """docs/stability.md (``python -m loadtwin.studies.stability_validation --write``, and with
    ``--twin tyres`` on the progressive tyres): in every tip case, the tip with the estimated
    payload (where m̂ + lead + 2σ reaches the operator's tipping payload) is at most 1 % above
    the twin's; a stale or unsafe table fails here."""
    doc = (Path(__file__).resolve().parents[1] / "docs/stability.md").read_text("utf-8")
    table = doc.split(f"<!-- {block} -->", 1)[1].split(f"<!-- /{block} -->", 1)[0]
    lines = [ln for ln in table.strip().splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    col = next(i for i, c in enumerate(head) if c.startswith("tip with estimate m̂ + lead + 2σ"))
    errors = []
    for ln in lines[2:]:
        cell = [c.strip() for c in ln.strip("|").split("|")][col]
        m = re.search(r"\(([-+]\d+\.\d+) %\)", cell)
        assert m, cell
        errors.append(float(m.group(1)))
    assert len(errors) == 18
    assert max(errors) <= 1.0, errors


@pytest.mark.parametrize("block", ["seed-table", "seed-table-tyres"])
def test_generated_seed_table_never_shows_more_than_the_twin_carries(block: str):
    """docs/stability.md's seed tables (known payload, three machines as built × 18 cases, on
    the default twin and on the progressive tyres): the operator's tipping payload (the first
    figure of each cell) is never above the twin's by more than 1 %."""
    doc = (Path(__file__).resolve().parents[1] / "docs/stability.md").read_text("utf-8")
    table = doc.split(f"<!-- {block} -->", 1)[1].split(f"<!-- /{block} -->", 1)[0]
    rows = [ln for ln in table.strip().splitlines() if re.match(r"\| [-+]\d", ln)]
    ops = []
    for ln in rows:
        for cell in [c.strip() for c in ln.strip("|").split("|")][3:]:
            ops.append(float(re.findall(r"([-+]\d+\.\d+) %", cell)[0]))
    assert len(ops) == 54
    assert max(ops) <= 1.0, ops


# --- COG against the truth -------------------------------------------------------------------
def test_cog_against_truth_over_a_work_cycle():
    """With the known payload the COG matches the twin's within the perturbation (nominal file)
    and within a few mm horizontally with the twin's as-built machine."""
    tw = Twin("reference", "work-cycle", seed=0)
    df = tw.run().df
    known = df["true_payload_mass"].to_numpy(float)
    nominal = cog_error(VehicleStability(tw.machine_nominal).evaluate_log(df, known), df)
    built = cog_error(VehicleStability(tw.machine).evaluate_log(df, known), df)
    assert nominal["norm"]["rms"] < 60.0  # [mm]
    assert built["horizontal"]["rms"] < 10.0
    assert built["norm"]["rms"] < 40.0  # z: the chassis sinks on its tyres
