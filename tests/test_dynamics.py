"""The 3R regressor against independent inverse dynamics (Pinocchio RNEA, MuJoCo mj_inverse),
the payload formula on noise-free data, and the whole-vehicle COM."""

from __future__ import annotations

import numpy as np
import pytest

from loader_helpers import loader_xml
from loadtwin.dynamics import (
    LoaderParameters,
    loader_regressor,
    payload_denominator,
    payload_from_torques,
    physical_parameters,
    vehicle_com,
)
from loadtwin.machine import load_machine

G = 9.81
N_STATES = 1000


@pytest.fixture(scope="module")
def machine():
    return load_machine("reference")


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(20260101)
    q = rng.uniform(-np.pi, np.pi, (N_STATES, 3))
    qd = rng.normal(0.0, 1.0, (N_STATES, 3))
    qdd = rng.normal(0.0, 3.0, (N_STATES, 3))
    return q, qd, qdd


def _pinocchio_chain(p: LoaderParameters, a2: float):
    pin = pytest.importorskip("pinocchio")
    model = pin.Model()
    model.gravity.linear = np.array([0.0, -G, 0.0])  # the paper's plane: gravity along -Y
    j = 0
    # link 2 (pitch link) is massless; arm and implement are planar bodies turning about z
    bodies = [
        (np.zeros(3), 0.0, np.zeros(3), 0.0),
        (
            np.array([a2, 0, 0]),
            p.m_arm,
            np.array([p.r3 * np.cos(p.alpha3), p.r3 * np.sin(p.alpha3), 0]),
            p.i_arm,
        ),
        (
            np.array([p.a3, 0, 0]),
            p.m_imp,
            np.array([p.r4 * np.cos(p.alpha4), p.r4 * np.sin(p.alpha4), 0]),
            p.i_imp,
        ),
    ]
    for k, (offset, mass, cog, izz) in enumerate(bodies):
        placement = pin.SE3(np.eye(3), offset)
        j = model.addJoint(j, pin.JointModelRZ(), placement, f"j{k}")
        inertia = pin.Inertia(mass, cog, np.diag([1.0, 1.0, izz]))
        model.appendBodyToJoint(j, inertia, pin.SE3.Identity())
    return pin, model


def test_regressor_matches_pinocchio_rnea(machine, states):
    """Y(q, q̇, q̈)·π equals Pinocchio's RNEA on an open planar chain built here, to 1e-6 relative."""
    p = LoaderParameters.from_machine(machine)
    pin, model = _pinocchio_chain(p, machine.a2)
    data = model.createData()
    q, qd, qdd = states
    Y = loader_regressor(q, qd, qdd, machine.a2, machine.a3, G)
    tau = Y @ p.pi()
    for i in range(N_STATES):
        ref = pin.rnea(model, data, q[i], qd[i], qdd[i])
        expected = np.array([ref[2], ref[1] - ref[2]])  # (τ4, τ34 = τ3 − τ4)
        scale = max(np.abs(ref).max(), 1.0)
        np.testing.assert_allclose(tau[i], expected, rtol=0, atol=1e-6 * scale)


MJCF_CHAIN = """
<mujoco>
  <option gravity="0 0 -{g}" integrator="Euler"/>
  <compiler angle="radian"/>
  <worldbody>
    <body name="link2">
      <joint name="t2" type="hinge" axis="0 -1 0"/>
      <inertial pos="0 0 0" mass="1e-9" diaginertia="1e-9 1e-9 1e-9"/>
      <body name="arm" pos="{a2} 0 0">
        <joint name="t3" type="hinge" axis="0 -1 0"/>
        <inertial pos="{ax} 0 {az}" mass="{ma}" diaginertia="{ia} {ia} {ia}"/>
        <body name="imp" pos="{a3} 0 0">
          <joint name="t4" type="hinge" axis="0 -1 0"/>
          <inertial pos="{ix} 0 {iz}" mass="{mi}" diaginertia="{ii} {ii} {ii}"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_regressor_matches_mujoco_inverse(machine, states):
    """The same against MuJoCo's mj_inverse; the plane is world x-z, angles about −y."""
    mujoco = pytest.importorskip("mujoco")
    p = LoaderParameters.from_machine(machine)
    model = mujoco.MjModel.from_xml_string(loader_xml(MJCF_CHAIN, machine, G))
    data = mujoco.MjData(model)
    q, qd, qdd = states
    tau = loader_regressor(q, qd, qdd, machine.a2, machine.a3, G) @ p.pi()
    # the massless link 2 carries 1e-9 kg: its effect on τ is < 1e-7 N·m, far below tolerance
    for i in range(N_STATES):
        data.qpos[:] = q[i]
        data.qvel[:] = qd[i]
        data.qacc[:] = qdd[i]
        mujoco.mj_inverse(model, data)
        ref = data.qfrc_inverse.copy()
        expected = np.array([ref[2], ref[1] - ref[2]])
        scale = max(np.abs(ref).max(), 1.0)
        np.testing.assert_allclose(tau[i], expected, rtol=0, atol=1e-6 * scale)


def test_regressor_shapes_and_scalar_path(machine, states):
    q, qd, qdd = states
    Y = loader_regressor(q, qd, qdd, machine.a2, machine.a3)
    assert Y.shape == (N_STATES, 2, 6)
    y0 = loader_regressor(q[0], qd[0], qdd[0], machine.a2, machine.a3)
    assert y0.shape == (2, 6)
    np.testing.assert_array_equal(y0, Y[0])
    Y3 = loader_regressor(
        q.reshape(10, 100, 3),
        qd.reshape(10, 100, 3),
        qdd.reshape(10, 100, 3),
        machine.a2,
        machine.a3,
    )
    np.testing.assert_array_equal(Y3.reshape(N_STATES, 2, 6), Y)
    # structural zeros of eq. (9)
    assert np.all(Y[:, 0, [1, 4, 5]] == 0) and np.all(Y[:, 1, 0] == 0)


def test_payload_formula_recovers_known_payload_exactly(machine, states):
    """Eq. (13) corrected: on noise-free inverse dynamics with a payload at the implement COG,
    the payload comes back to rounding error (1e-9 relative) wherever the denominator is not
    small."""
    p = LoaderParameters.from_machine(machine)
    q, qd, qdd = states
    Y = loader_regressor(q, qd, qdd, machine.a2, machine.a3, G)
    for m_pl in (0.0, 100.0, 475.0, 1500.0):
        tau_loaded = (Y @ p.with_payload(m_pl).pi())[:, 1]
        tau_unloaded = (Y @ p.pi())[:, 1]
        den = payload_denominator(q, qd, qdd, machine.a2, machine.a3, p.r4, p.alpha4, G)
        ok = np.abs(den) > 1.0
        est = payload_from_torques(tau_loaded, tau_unloaded, den)
        np.testing.assert_allclose(est[ok], m_pl, rtol=0, atol=1e-9 * max(m_pl, 1.0))
        assert ok.mean() > 0.9


def test_parameters_from_table1(machine):
    """π from Table 1 by hand for two entries (eq. 9 corrected)."""
    pi = physical_parameters(machine)
    assert pi[0] == pytest.approx(34.59 + 272.7 * 0.4723**2)
    assert pi[4] == pytest.approx(272.7 * 2.85 + 1320 * 1.42 * np.cos(0.23))


def test_masses_add_up(machine):
    """Whole-vehicle mass is the sum of the parts, payload included."""
    s = machine.spec
    parts = (
        s.chassis.mass
        + s.front_axle.mass
        + sum(b.mass for b in s.ballast)
        + s.loader.arm.mass
        + s.loader.implement.mass
        + sum(
            c.count * (c.mass_barrel + c.mass_rod)
            for c in (s.loader.arm_cylinder, s.loader.implement_cylinder)
        )
    )
    assert machine.total_mass == pytest.approx(parts, rel=1e-12)
    assert machine.tractor_mass == pytest.approx(6000.0)  # Table 1 M_Tractor
    c = vehicle_com(machine, np.zeros(5), np.linspace(-0.5, 0.5, 5), payload_mass=475.0)
    np.testing.assert_allclose(c.mass, machine.total_mass + 475.0)
    # payload moves the COM towards the payload point by exactly m/(M+m) of the distance
    from loadtwin.kinematics import loader_points

    pp = loader_points(machine, 0.0, 0.3)["payload"]
    c0 = vehicle_com(machine, 0.0, 0.3, 0.0)
    c1 = vehicle_com(machine, 0.0, 0.3, 475.0)
    frac = 475.0 / (machine.total_mass + 475.0)
    expected = c0.com + frac * (np.array([pp[0], 0.0, pp[1]]) - c0.com)
    np.testing.assert_allclose(c1.com, expected, atol=1e-12)
    assert c1.com[1] == 0.0  # symmetric machine, centred loader
