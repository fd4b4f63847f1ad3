"""Machine-level stability: geometry by hand, tipping mass, fast path equal to general path,
the compliance correction (model, cache, batch = streaming, off = the previous numbers)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loadtwin.dynamics import vehicle_com
from loadtwin.machine import load_machine
from loadtwin.stability import RatedCapacityRule, RearAxleShareRule, SupportPolygon
from loadtwin.stability.compliance import (
    ComplianceModel,
    ComplianceRefresh,
    deflection,
    static_wheel_loads,
)
from loadtwin.stability.vehicle import FastVehicleStability, VehicleStability
from loadtwin.studies.stability_validation import RoundTyreStability, edge_tipping_masses


@pytest.fixture(scope="module")
def machine():
    return load_machine("reference")


def test_level_ground_triangle_by_hand(machine):
    """Level ground, floating axle: the front-left margin is the distance from the COG to the
    line rl → apex; the apex is at the front contact line on the centre line."""
    vs = VehicleStability(machine)
    a = vs.evaluate(0.0, 0.0, 0.0, 0.2, 0.1, 300.0)
    assert a.polygon.mode == "floating" and a.axle_on_stop is None
    x, y = a.cog[0], a.cog[1]
    rl = np.array([0.0, 0.95])
    apex = np.array([2.73, 0.0])
    d = apex - rl
    n = np.array([d[1], -d[0]]) / np.hypot(*d)  # inward normal (to the right of rl → apex)
    expected = float(n @ (np.array([x, y]) - rl))
    i = a.polygon.edge_names.index("front-left")
    assert a.margins[i] == pytest.approx(expected, abs=1e-12)
    # rear edge: distance from the rear contact line
    assert a.margins[a.polygon.edge_names.index("rear")] == pytest.approx(x, abs=1e-12)
    c = vehicle_com(machine, 0.2, 0.1, 300.0)
    np.testing.assert_allclose(a.cog, c.com, atol=1e-12)  # level: world = chassis frame


def test_tipping_mass_puts_cog_on_the_edge(machine):
    """Rigid model: adding exactly M_tip at the payload point gives a zero margin on the tipping
    edge at the same attitude."""
    vs = VehicleStability(machine, compliance=False)
    for att in [(0.0, 0.0, 0.0), (0.17, 0.0, 0.0), (0.0, -0.17, -0.17), (0.05, 0.1, -0.1)]:
        pitch, roll, axle = att
        a = vs.evaluate(pitch, roll, axle, 0.6, -0.3, 0.0)
        m_tip = float(a.allowable.tipping_mass)
        assert np.isfinite(m_tip) and m_tip > 0
        b = vs.evaluate(pitch, roll, axle, 0.6, -0.3, m_tip)
        assert b.min_margin == pytest.approx(0.0, abs=1e-9)


def test_nose_down_slope_and_roll_reduce_tipping_mass(machine):
    vs = VehicleStability(machine)
    level = vs.evaluate(0.0, 0.0, 0.0, 0.6, -0.3, 0.0).allowable.tipping_mass
    nose_down = vs.evaluate(0.17, 0.0, 0.0, 0.6, -0.3, 0.0).allowable.tipping_mass
    rolled = vs.evaluate(0.0, 0.17, 0.17, 0.6, -0.3, 0.0).allowable.tipping_mass
    assert nose_down < level and rolled < level


def test_axle_on_stop_gives_quadrilateral(machine):
    vs = VehicleStability(machine)
    stop = machine.spec.front_axle.roll_stop
    # chassis rolled left side up relative to the axle: it leans on the right stop
    a = vs.evaluate(0.0, 0.2, 0.2 - stop - 0.01, 0.0, 0.0, 0.0)
    assert a.axle_on_stop == "right" and a.polygon.edge_names == ("front", "left", "rear", "right")
    b = vs.evaluate(0.0, -0.2, -0.2 + stop + 0.01, 0.0, 0.0, 0.0)
    assert b.axle_on_stop == "left"


@pytest.mark.parametrize("compliance", [False, True])
@pytest.mark.parametrize("rule", [None, RatedCapacityRule(0.5), RearAxleShareRule(0.2)])
def test_fast_path_equals_general_path(machine, rule, compliance):
    """The streaming path reproduces the vectorized one to rounding (1e-9 relative). Without a
    time every sample here moves beyond the refresh steps: the cache refreshes each time."""
    vs = VehicleStability(machine, rule=rule, compliance=compliance)
    fs = FastVehicleStability(machine, rule=rule, compliance=compliance)
    rng = np.random.default_rng(11)
    for _ in range(200):
        p, r = rng.normal(0, 0.1, 2)
        ax = r + rng.normal(0, 0.12)  # sometimes beyond the stops
        arm, imp = rng.uniform(-0.7, 0.7), rng.uniform(-1.0, 0.9)
        pm, ps = rng.uniform(0, 2000), rng.uniform(0, 50)
        a = vs.evaluate(p, r, ax, arm, imp, pm, ps)
        b = fs.evaluate_one(p, r, ax, arm, imp, pm, ps)
        np.testing.assert_allclose(b.margins, a.margins, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.cog, a.cog, rtol=0, atol=1e-9)
        assert b.critical_edge == a.critical_edge
        for got, want in (
            (b.allowable_kg, a.allowable.allowable),
            (b.tipping_mass, a.allowable.tipping_mass),
            (b.load_ratio, a.allowable.load_ratio),
        ):
            if np.isfinite(want):
                assert got == pytest.approx(float(want), rel=1e-9, abs=1e-9)
            else:
                assert got == want


def _close(got, want, what):
    """Equal to 1e-9 relative / 1e-12 absolute (infinities and NaN in the same places)."""
    got, want = np.asarray(got, float), np.asarray(want, float)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=what)


@pytest.mark.parametrize("compliance", [False, True])
@pytest.mark.parametrize("rule", [None, RatedCapacityRule(0.5), RearAxleShareRule(0.2)])
def test_fast_path_new_attitude_every_sample(machine, rule, compliance):
    """A random attitude at every sample (the per-attitude rebuild of the plain-float support
    polygon runs each time), roll beyond the axle stop on either side too: every output field
    equals :meth:`VehicleStability.evaluate` (1e-9 relative, 1e-12 absolute), the polygon
    (built lazily) included."""
    vs = VehicleStability(machine, rule=rule, compliance=compliance)
    fs = FastVehicleStability(machine, rule=rule, compliance=compliance)
    stop = machine.spec.front_axle.roll_stop
    rng = np.random.default_rng(2024)
    n = 60 if compliance else 300
    modes = set()
    for i in range(n):
        p, r = rng.uniform(-0.25, 0.25, 2)
        ax = r + rng.uniform(-2.0, 2.0) * stop  # on a stop about half of the time
        arm, imp = rng.uniform(-0.7, 0.7), rng.uniform(-1.0, 0.9)
        pm, ps = rng.uniform(0, 2500), rng.uniform(0, 50)
        a = vs.evaluate(p, r, ax, arm, imp, pm, ps)
        b = fs.evaluate_one(p, r, ax, arm, imp, pm, ps)  # no time: refreshed every sample
        if compliance:
            assert fs.compliance_cache.refreshes == i + 1
        modes.add(a.polygon.mode)
        assert b.edge_names == a.polygon.edge_names
        assert b.critical_edge == a.critical_edge
        _close(b.margins, a.margins, "margins")
        _close(b.min_margin, a.min_margin, "min_margin")
        _close(b.cog, a.cog, "cog")
        _close(b.allowable_kg, a.allowable.allowable, "allowable")
        _close(b.tipping_mass, a.allowable.tipping_mass, "tipping_mass")
        _close(b.tipping_mass_rigid, a.tipping_mass_rigid, "tipping_mass_rigid")
        _close(b.load_ratio, a.allowable.load_ratio, "load_ratio")
        pb, pa = b.polygon, a.polygon
        assert isinstance(pb, SupportPolygon)
        assert (pb.mode, pb.vertex_names, pb.edge_names) == (
            pa.mode,
            pa.vertex_names,
            pa.edge_names,
        )
        if i % 10 == 0:  # the lazily built attributes
            for f in ("vertices_2d", "normals", "offsets", "vertices_3d", "basis", "beam_length"):
                np.testing.assert_allclose(getattr(pb, f), getattr(pa, f), rtol=0, atol=1e-12)
            _close(pb.margins_2d(pb.project(a.cog)), a.margins, "margins_2d")
    assert modes == {"floating", "stop-left", "stop-right"}
    if not isinstance(rule, RearAxleShareRule):  # the plain-float polygon, never the NumPy one
        assert fs._cache_key is None


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
def test_fast_path_polygon_cache_and_bad_attitudes(machine):
    """One polygon object per attitude (the pipeline keys on it); degenerate or non-finite
    attitudes raise as the general path does."""
    from loadtwin.stability import StabilityGeometryError

    fs = FastVehicleStability(machine, compliance=False)
    vs = VehicleStability(machine, compliance=False)
    a = fs.evaluate_one(0.05, 0.1, 0.08, 0.2, 0.1, 500.0)
    b = fs.evaluate_one(0.05, 0.1, 0.08, 0.4, 0.0, 900.0)
    c = fs.evaluate_one(0.05, 0.1, 0.09, 0.4, 0.0, 900.0)
    assert a.polygon is b.polygon and c.polygon is not b.polygon
    assert a.polygon.vertices_2d is b.polygon.vertices_2d
    assert not a.polygon.vertices_2d.flags.writeable
    for bad in ((np.pi / 2, 0.0, 0.0), (math.nan, 0.0, 0.0), (0.0, math.inf, 0.0)):
        for f in (vs.evaluate, fs.evaluate_one):
            with pytest.raises(ValueError):
                f(*bad, 0.2, 0.1, 500.0)
    with pytest.raises(StabilityGeometryError):
        fs.evaluate_one(np.pi / 2, 0.0, 0.0, 0.2, 0.1, 500.0)
    d = fs.evaluate_one(0.05, 0.1, 0.08, 0.4, 0.0, 900.0)  # usable again after the errors
    assert d.min_margin == pytest.approx(b.min_margin, abs=1e-12)


def test_evaluate_log_groups_attitudes(machine):
    import pandas as pd

    n = 40
    df = pd.DataFrame(
        {
            "pitch": np.repeat([0.0, 0.05], n // 2),
            "roll": 0.0,
            "axle_roll": 0.0,
            "arm_angle": np.linspace(-0.6, 0.6, n),
            "implement_angle": 0.1,
        }
    )
    pm = np.linspace(0, 1000, n)
    out = VehicleStability(machine).evaluate_log(df, pm, 5.0)
    fs = FastVehicleStability(machine)
    for i in (0, 19, 20, 39):
        b = fs.evaluate_one(df.pitch[i], 0.0, 0.0, df.arm_angle[i], 0.1, pm[i], 5.0)
        assert out["min_margin"][i] == pytest.approx(b.min_margin, abs=1e-12)
        assert out["allowable_kg"][i] == pytest.approx(b.allowable_kg, rel=1e-12)
    df.loc[5, "roll"] = np.nan
    out = VehicleStability(machine).evaluate_log(df, pm)
    assert np.isnan(out["min_margin"][5]) and np.isfinite(out["min_margin"][6])


# --- compliance ------------------------------------------------------------------------------
STATES = [  # pitch, roll, axle_roll, arm, implement [rad], payload, sigma [kg]
    (0.0, 0.0, 0.0, 0.1, 0.0, 500.0, 20.0),
    (0.17, 0.0, 0.0, -0.4, 0.3, 800.0, 30.0),
    (0.03, 0.1, 0.08, 0.6, -0.3, 1200.0, 50.0),
    (0.0, 0.2, 0.040000000000000015, 0.2, 0.1, 300.0, 10.0),  # axle on the stop
]
PREVIOUS = {  # FastVehicleStability before the compliance existed: tipping mass, allowable
    None: [
        (3145.856228494155, 2605.856228494155),
        (2489.131844673276, 1629.1318446732762),
        (2052.518453227831, 752.5184532278308),
        (3335.502915750167, 3015.502915750167),
    ],
    0.5: [
        (3145.856228494155, 1032.9281142470775),
        (2489.131844673276, 384.5659223366381),
        (2052.518453227831, -273.7407733860846),
        (3335.502915750167, 1347.7514578750836),
    ],
}


@pytest.mark.parametrize("factor", [None, 0.5])
def test_compliance_off_gives_the_previous_numbers(machine, factor):
    """``compliance=False``: the numbers of the rigid model before the compliance (recorded
    from that code), streaming and general path, to rounding (the streaming path builds the
    support polygon in plain floats since: the last bits may differ)."""
    rule = None if factor is None else RatedCapacityRule(factor)
    fs = FastVehicleStability(machine, rule=rule, compliance=False)
    vs = VehicleStability(machine, rule=rule, compliance=False)
    for st, (tip, allow) in zip(STATES, PREVIOUS[factor], strict=True):
        b = fs.evaluate_one(*st, t=0.0)
        assert b.tipping_mass == pytest.approx(tip, rel=1e-12)
        assert b.allowable_kg == pytest.approx(allow, rel=1e-12)
        assert b.tipping_mass_rigid == b.tipping_mass
        a = vs.evaluate(*st).allowable
        assert a.tipping_mass == pytest.approx(tip, rel=1e-12)
        assert a.allowable == pytest.approx(allow, rel=1e-12)
    assert fs.compliance_cache is None and vs.compliance_model is None


def test_compliant_below_rigid_on_level_ground(machine):
    """Level ground: adding load pitches the machine nose-down on its tyres and suspension, so
    the compliant tipping payload is below the rigid one (by 2 – 15 % on this machine: the
    higher the arm, the more), the
    allowable weight and the load ratio follow from it, the margins do not change."""
    on = VehicleStability(machine)
    off = VehicleStability(machine, compliance=False)
    for arm in (-0.4, 0.1, 0.6):
        for m in (0.0, 500.0, 1500.0):
            a = on.evaluate(0.0, 0.0, 0.0, arm, 0.0, m, 20.0)
            b = off.evaluate(0.0, 0.0, 0.0, arm, 0.0, m, 20.0)
            ratio = a.allowable.tipping_mass / b.allowable.tipping_mass
            assert 0.83 < ratio < 0.98, (arm, m, ratio)
            assert a.tipping_mass_rigid == b.allowable.tipping_mass
            assert a.allowable.allowable == pytest.approx(a.allowable.tipping_mass - m - 40.0)
            assert a.allowable.load_ratio > b.allowable.load_ratio
            np.testing.assert_array_equal(a.margins, b.margins)
    # the payload carried now has deflected the machine already: less correction to come
    k = [
        on.evaluate(0.0, 0.0, 0.0, 0.1, 0.0, m).allowable.tipping_mass
        / off.evaluate(0.0, 0.0, 0.0, 0.1, 0.0, m).allowable.tipping_mass
        for m in (0.0, 1000.0, 2000.0)
    ]
    assert k[0] < k[1] < k[2] < 1.0


def test_support_loads_are_the_twins(machine):
    """The wheel loads of the compliance model solve the same statics as the twin's."""
    from loadtwin.dynamics.com import attitude_matrix
    from loadtwin.twin.mjcf import static_support

    vs = VehicleStability(machine, compliance=False)
    rng = np.random.default_rng(5)
    for _ in range(20):
        p, r = rng.normal(0, 0.1, 2)
        s = dict(
            pitch=p,
            roll=r,
            axle_roll=r + rng.normal(0, 0.1),
            arm_angle=rng.uniform(-0.7, 0.7),
            implement_angle=rng.uniform(-1, 0.9),
        )
        m = rng.uniform(0, 3000)
        N = static_wheel_loads(vs, s, m)
        fa = machine.spec.front_axle
        rel = s["axle_roll"] - s["roll"]
        a = vs.evaluate(
            s["pitch"], s["roll"], s["axle_roll"], s["arm_angle"], s["implement_angle"], m
        )
        R = attitude_matrix(s["roll"], s["pitch"])
        cm = ComplianceModel(machine)
        axle = np.array(cm._axle_com(rel))
        want = static_support(
            machine,
            R.T @ a.cog,
            cm._M0 + m,
            axle,
            fa.mass,
            R.T @ np.array([0, 0, -machine.spec.model.gravity]),
        )
        np.testing.assert_allclose(N, [want[w] for w in ("fl", "fr", "rl", "rr")], rtol=1e-9)


def _reference_compliant(machine, s0, m0):
    """The compliance model composed from its public pieces (slow): wheel loads, deflection,
    round tyres on the ground parallel to the chassis at ``s0``, fixed-point iteration."""
    from loadtwin.dynamics.com import attitude_matrix

    vs0 = VehicleStability(machine, compliance=False)
    N0 = static_wheel_loads(vs0, s0, m0)
    normal = attitude_matrix(s0["roll"], s0["pitch"])[:, 2]
    w = [getattr(machine.spec.wheels, n) for n in ("fl", "fr", "rl", "rr")]
    k = np.array(
        [[x.longitudinal_stiffness or 0.0 for x in w], [x.lateral_stiffness or 0.0 for x in w]]
    )
    M0 = ComplianceModel(machine)._M0

    def downhill(st, m):  # gravity on the machine along the chassis x, y [N]
        g = attitude_matrix(st["roll"], st["pitch"]).T @ [0.0, 0.0, -machine.spec.model.gravity]
        return (M0 + m) * g[:2]

    m_tip, s = min(edge_tipping_masses(vs0, s0).values()), dict(s0)
    for _ in range(8):
        if not np.isfinite(m_tip):
            break
        N = static_wheel_loads(vs0, s, m_tip)
        d = deflection(machine, N - N0)
        s = dict(
            s0,
            pitch=s0["pitch"] + d.pitch,
            roll=s0["roll"] + d.roll,
            axle_roll=s0["axle_roll"] + d.axle_roll,
        )
        # the contact patches carry the downhill force, each wheel by its stiffness and by its
        # load's share of the load now (an unloading tyre's friction holds less)
        share = np.clip(N / N0, 0.0, 1.0)
        keff = np.maximum((k * share).sum(axis=1), 0.05 * k.sum(axis=1))
        u = downhill(s, m_tip) / keff - downhill(s0, m0) / k.sum(axis=1)
        vs = RoundTyreStability(machine, normal, d.shifts, d.pivot_shift, slide=-u)
        m_new = min(edge_tipping_masses(vs, s).values())
        done, m_tip = abs(m_new - m_tip) < 0.1, m_new
        if done:
            break
    return m_tip, s, vs


def test_compliance_model_equals_its_pieces(machine):
    """The plain-float model equals the composition of the public pieces, and its tip is a
    fixed point: the deflected machine carrying M_tip has a zero margin."""
    cm = ComplianceModel(machine)
    rng = np.random.default_rng(2)
    for i in range(12):
        p, r = rng.normal(0, 0.08, 2)
        ax = r + (0.2 if i % 4 == 0 else rng.normal(0, 0.05))  # sometimes on a stop
        s0 = dict(
            pitch=p,
            roll=r,
            axle_roll=ax,
            arm_angle=rng.uniform(-0.7, 0.7),
            implement_angle=rng.uniform(-1.0, 0.9),
        )
        m0 = rng.uniform(0, 1500)
        want, s_want, vs = _reference_compliant(machine, s0, m0)
        got = cm.solve(
            *(s0[k] for k in ("pitch", "roll", "axle_roll", "arm_angle", "implement_angle")), m0
        )
        assert got.tipping_mass == pytest.approx(want, rel=1e-9)
        assert got.readings["pitch"] == pytest.approx(s_want["pitch"], abs=1e-12)
        assert got.rigid == pytest.approx(
            float(
                VehicleStability(machine, compliance=False)
                .evaluate(p, r, ax, s0["arm_angle"], s0["implement_angle"], 0.0)
                .allowable.tipping_mass
            ),
            rel=1e-9,
        )
        if got.iterations < 8:  # converged: on the edge of the deflected machine (0.1 kg)
            sw = s_want
            a = vs.evaluate(
                sw["pitch"],
                sw["roll"],
                sw["axle_roll"],
                sw["arm_angle"],
                sw["implement_angle"],
                want,
            )
            assert abs(a.min_margin) < 1e-4  # [m]


def _moving_log(n=3000, dt=1e-3, step=False):
    """A 1 kHz log: arm raised, payload filled and part dumped at 2.5 s (over 0.4 s, or as a
    step), IMU held at 100 Hz."""
    import pandas as pd

    t = np.arange(n) * dt
    imu = np.floor(t / 0.01) * 0.01
    pm = np.clip(400.0 * t, 0.0, 900.0)
    pm -= 500.0 * ((t > 2.5) if step else np.clip((t - 2.5) / 0.4, 0.0, 1.0))
    df = pd.DataFrame(
        {
            "t": t,
            "pitch": 0.02 + 0.01 * np.sin(imu) + 0.00002 * pm,
            "roll": 0.03 * np.sin(0.7 * imu),
            "axle_roll": 0.01,
            "arm_angle": -0.5 + 0.4 * t,
            "implement_angle": 0.1 * np.cos(t),
        }
    )
    return df, pm, np.full(n, 15.0)


@pytest.mark.parametrize("rule", [None, RatedCapacityRule(0.5), RearAxleShareRule(0.2)])
def test_streaming_cache_equals_batch(machine, rule):
    """Fed the same samples, the streaming path (cached correction) and the batch path give the
    same numbers: both refresh by the same rule at the same samples."""
    df, pm, ps = _moving_log()
    rf = ComplianceRefresh()
    out = VehicleStability(machine, rule=rule, refresh=rf).evaluate_log(df, pm, ps)
    fs = FastVehicleStability(machine, rule=rule, refresh=rf)
    cols = df[["t", "pitch", "roll", "axle_roll", "arm_angle", "implement_angle"]].to_numpy()
    for i, (t, p, r, ax, arm, imp) in enumerate(cols):
        b = fs.evaluate_one(p, r, ax, arm, imp, pm[i], ps[i], t)
        for got, key in (
            (b.tipping_mass, "tipping_mass"),
            (b.allowable_kg, "allowable_kg"),
            (b.load_ratio, "load_ratio"),
            (b.tipping_mass_rigid, "tipping_mass_rigid"),
            (b.min_margin, "min_margin"),
        ):
            assert got == pytest.approx(out[key][i], rel=1e-9, abs=1e-9), (i, key)
    n = fs.compliance_cache.refreshes
    assert 10 < n <= 3.0 / rf.min_interval + 1  # decimated: at most every 50 ms
    assert (out["tipping_mass"] < out["tipping_mass_rigid"]).all()


@pytest.mark.parametrize("step", [False, True])
def test_decimated_correction_tracks_the_exact_one(machine, step):
    """Between refreshes the cached correction times the per-sample rigid tipping mass stays
    within 1 % of the correction solved at every sample (arm at 0.4 rad/s, filling at
    400 kg/s, dumping at 1250 kg/s). A payload *step* down (500 kg in one sample) leaves the
    correction of the heavier load, 2 % too high, until the next refresh (≤ 50 ms later)."""
    df, pm, ps = _moving_log(step=step)
    vs = VehicleStability(machine)
    out = vs.evaluate_log(df, pm, ps)
    cm = vs.compliance_model
    cols = df[["pitch", "roll", "axle_roll", "arm_angle", "implement_angle"]].to_numpy()
    idx = np.arange(0, len(df), 3)
    exact = np.array([cm.solve(*cols[i], pm[i]).tipping_mass for i in idx])
    err = out["tipping_mass"][idx] / exact - 1.0
    after_step = (df["t"].to_numpy()[idx] > 2.5) & (df["t"].to_numpy()[idx] <= 2.5 + 0.05)
    assert np.abs(err[~after_step] if step else err).max() < 0.01
    assert np.sqrt(np.mean(err[~after_step] ** 2)) < 0.002
    if step:
        assert 0.01 < err[after_step].max() < 0.03


def test_cache_ignores_samples_it_cannot_use(machine):
    """A NaN payload (or reading) neither refreshes nor poisons the cached correction; a time
    going backwards refreshes it."""
    fs = FastVehicleStability(machine)
    vs = VehicleStability(machine)
    fs.evaluate_one(0.0, 0.0, 0.0, 0.1, 0.0, 500.0, 10.0, t=0.0)
    n = fs.compliance_cache.refreshes
    fs.evaluate_one(0.0, 0.0, 0.0, 0.4, 0.0, float("nan"), 10.0, t=1.0)
    assert fs.compliance_cache.refreshes == n
    b = fs.evaluate_one(0.0, 0.0, 0.0, 0.4, 0.0, 900.0, 10.0, t=1.001)
    want = vs.evaluate(0.0, 0.0, 0.0, 0.4, 0.0, 900.0, 10.0).allowable.tipping_mass
    assert b.tipping_mass == pytest.approx(want, rel=1e-9)
    fs.evaluate_one(0.0, 0.0, 0.0, 0.4, 0.0, 900.0, 10.0, t=0.5)  # a replay restarted
    assert fs.compliance_cache.refreshes == n + 2


def test_contact_slide_is_the_downhill_force_over_the_patch_stiffness(machine):
    """``ComplianceModel.slide``: with the wheel loads unchanged, the contacts move by the
    change of the downhill force over the summed contact-patch stiffness (x: nose-down pitch
    puts gravity along +x, so the contacts move back under the chassis; y: a roll to the left
    side up, gravity along −y); an unloading wheel's share falls with its load; a file without
    the stiffnesses keeps the contacts fixed, and then the tipping payload is the fixed one's,
    which the slide lowers nose-down."""
    from loadtwin.studies.stability_validation import fixed_contacts

    cm = ComplianceModel(machine)
    w = [getattr(machine.spec.wheels, n) for n in ("fl", "fr", "rl", "rr")]
    kx = sum(x.longitudinal_stiffness for x in w)
    ky = sum(x.lateral_stiffness for x in w)
    g, M0 = machine.spec.model.gravity, cm._M0
    N = [2e4, 2e4, 3e4, 3e4]
    att0, att = (0.0, 0.10, 0.0), (0.05, 0.14, 0.05)
    sx, sy = cm.slide(att0, 500.0, N, att, 1500.0, N)
    assert sx == pytest.approx(
        -(g * ((M0 + 1500) * math.sin(0.14) - (M0 + 500) * math.sin(0.10))) / kx
    )
    assert sy == pytest.approx(g * (M0 + 1500) * math.cos(0.14) * math.sin(0.05) / ky)
    assert sx < 0.0 < sy
    rr_off = [2e4, 2e4, 3e4, 0.0]  # the rear-right tyre lifted: the others carry it all
    sx2, _ = cm.slide(att0, 500.0, N, att, 1500.0, rr_off)
    keff = kx - w[3].longitudinal_stiffness
    assert sx2 == pytest.approx(
        -(g * ((M0 + 1500) * math.sin(0.14) / keff - (M0 + 500) * math.sin(0.10) / kx))
    )
    fixed = ComplianceModel(fixed_contacts(machine))
    assert fixed.slide(att0, 500.0, N, att, 1500.0, N) == (0.0, 0.0)
    s0 = (0.17, 0.0, 0.0, -0.4, 0.3)  # 10° nose-down, arm low
    assert cm.solve(*s0, 500.0).tipping_mass < fixed.solve(*s0, 500.0).tipping_mass
