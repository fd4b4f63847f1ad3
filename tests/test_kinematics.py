"""Kinematics: angle conversions, cylinder loops against finite differences and round trips."""

from __future__ import annotations

import numpy as np
import pytest

from loadtwin.hydraulics import chamber_areas, joint_torques, piston_force
from loadtwin.kinematics import (
    cylinder_angle,
    cylinder_geometry,
    cylinder_jacobian,
    cylinder_length,
    cylinder_velocity,
    loader_points,
    model_angles,
    sensor_angles,
)
from loadtwin.kinematics.cylinders import SCALAR_OPS, VECTOR_OPS
from loadtwin.machine import load_machine

WHICH = ("arm", "implement")


@pytest.fixture(scope="module")
def machine():
    return load_machine("reference")


@pytest.mark.parametrize("which", WHICH)
def test_length_matches_pin_distance(machine, which):
    """The closed form equals the distance between the pins computed by forward kinematics."""
    lo, hi = cylinder_geometry(machine, which).angle_range()
    ang = np.linspace(lo, hi, 201)
    if which == "arm":
        pts = loader_points(machine, ang + machine.beta, 0.0)
        d = pts["arm_cyl_rod"] - pts["arm_cyl_barrel"]
    else:
        pts = loader_points(machine, 0.37, ang)  # any arm angle: both pins move with the arm
        d = pts["imp_cyl_rod"] - pts["imp_cyl_barrel"]
    np.testing.assert_allclose(
        cylinder_length(machine, which, ang), np.hypot(d[:, 0], d[:, 1]), atol=1e-12
    )


def _jacobian_on(backend: str, geo, ang: np.ndarray) -> np.ndarray:
    """dl/dθ through the one formula on a backend: NumPy over the array, math per float."""
    if backend == "vector":
        return geo.dl_dphi(VECTOR_OPS, ang + geo.phi_offset)
    return np.array([geo.dl_dphi(SCALAR_OPS, float(a) + geo.phi_offset) for a in ang])


@pytest.mark.parametrize("backend", ("vector", "scalar"))
@pytest.mark.parametrize("which", WHICH)
def test_jacobian_matches_central_differences(machine, which, backend):
    """dl/dθ on each backend against central differences, h = 1e-6 rad: truncation error
    ~ h²·l''' ≈ 1e-12 m, rounding ~ 1e-16/h ≈ 1e-10 m/rad, so 1e-8 is a safe bound."""
    rng = np.random.default_rng(7)
    geo = cylinder_geometry(machine, which)
    lo, hi = geo.angle_range()
    ang = rng.uniform(lo, hi, 500)
    h = 1e-6
    fd = (cylinder_length(machine, which, ang + h) - cylinder_length(machine, which, ang - h)) / (
        2 * h
    )
    jac = _jacobian_on(backend, geo, ang)
    np.testing.assert_allclose(jac, fd, atol=1e-8)
    # the public API is this formula, to the bit
    assert np.array_equal(jac, cylinder_jacobian(machine, which, ang))
    rate = rng.normal(0, 0.5, 500)
    np.testing.assert_allclose(
        cylinder_velocity(machine, which, ang, rate), cylinder_jacobian(machine, which, ang) * rate
    )


@pytest.mark.parametrize("which", WHICH)
def test_angle_length_round_trip_over_whole_stroke(machine, which):
    geo = cylinder_geometry(machine, which)
    lengths = np.linspace(geo.l_min, geo.l_max, 1001)
    ang = cylinder_angle(machine, which, lengths)
    np.testing.assert_allclose(cylinder_length(machine, which, ang), lengths, atol=1e-12)
    lo, hi = geo.angle_range()
    a = np.linspace(lo, hi, 1001)
    np.testing.assert_allclose(
        cylinder_angle(machine, which, cylinder_length(machine, which, a)), a, atol=1e-9
    )
    # the working branch is monotonic: no dead centre inside the stroke
    j = cylinder_jacobian(machine, which, a)
    assert np.all(np.sign(j) == np.sign(j[0])) and np.abs(j).min() > 0.1


def test_working_ranges_of_the_reference(machine):
    """Arm chord from about −40° to +40° (chassis frame); implement about ±50°; extending the
    arm cylinder lifts, extending the implement cylinder dumps."""
    lo, hi = cylinder_geometry(machine, "arm").angle_range()
    assert np.degrees(lo + machine.beta) == pytest.approx(-40.4, abs=1.0)
    assert np.degrees(hi + machine.beta) == pytest.approx(40.3, abs=1.0)
    assert cylinder_jacobian(machine, "arm", (lo + hi) / 2) > 0
    assert cylinder_jacobian(machine, "implement", 0.0) < 0


def test_model_angles_round_trip_and_signs(machine):
    rng = np.random.default_rng(3)
    pitch = rng.normal(0, 0.05, 100)
    arm = rng.uniform(-0.7, 0.7, 100)
    imp = rng.uniform(-1, 0.9, 100)
    q = model_angles(machine, pitch, arm, imp)
    assert q.shape == (100, 3)
    # nose-down (positive ISO) pitch lowers θ2
    assert model_angles(machine, 0.1, 0, 0)[0] < model_angles(machine, 0.0, 0, 0)[0]
    np.testing.assert_allclose(q[:, 0] + q[:, 1], arm - pitch)  # chord angle above horizontal
    back = sensor_angles(machine, q)
    for got, want in zip(back, (pitch, arm, imp), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-14)


def test_hydraulic_force_and_torque(machine):
    """Eq. 1-4 by hand; torque = J·F (virtual work: τ·δθ = F·δl)."""
    cyl = machine.arm_cylinder
    a_cap, a_rod = chamber_areas(cyl)
    assert a_cap == pytest.approx(np.pi / 4 * 0.1475**2)
    assert a_rod == pytest.approx(np.pi / 4 * (0.1475**2 - 0.0381**2))
    f = piston_force(100e5, 20e5, cyl)
    assert f == pytest.approx(100e5 * a_cap - 20e5 * a_rod)
    assert piston_force(100e5, 0, cyl, eta_cap=0.58) == pytest.approx(0.58 * 100e5 * a_cap)
    th3 = np.array([-1.2, -0.6])
    th4 = np.array([0.2, -0.4])
    t3, t4 = joint_torques(machine, th3, th4, np.array([1e5, 1e5]), np.array([5e4, 5e4]))
    h = 1e-7
    for k in range(2):
        dl = cylinder_length(machine, "arm", th3[k] + h) - cylinder_length(machine, "arm", th3[k])
        assert t3[k] * h == pytest.approx(1e5 * dl, rel=1e-5)
    assert np.all(t4 < 0)  # pushing the implement cylinder dumps (clockwise)
