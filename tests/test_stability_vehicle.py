"""Machine-level stability: geometry by hand, tipping mass, fast path equal to general path."""

from __future__ import annotations

import numpy as np
import pytest

from loadtwin.dynamics import vehicle_com
from loadtwin.machine import load_machine
from loadtwin.stability import RatedCapacityRule, RearAxleShareRule
from loadtwin.stability.vehicle import FastVehicleStability, VehicleStability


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
    """Adding exactly M_tip at the payload point gives a zero margin on the tipping edge."""
    vs = VehicleStability(machine)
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


@pytest.mark.parametrize("rule", [None, RatedCapacityRule(0.5), RearAxleShareRule(0.2)])
def test_fast_path_equals_general_path(machine, rule):
    """The streaming path reproduces the vectorized one to rounding (1e-9 relative)."""
    vs = VehicleStability(machine, rule=rule)
    fs = FastVehicleStability(machine, rule=rule)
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
