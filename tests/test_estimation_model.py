"""The dynamic estimator's per-sample model (one text for both backends) against the project's
dynamics: the regressor, the payload denominator, the cylinder Jacobian, and the scalar path
against the vector path."""

from __future__ import annotations

import numpy as np
import pytest

from loadtwin.dynamics import (
    LoaderParameters,
    loader_regressor,
    payload_denominator,
    physical_parameters,
)
from loadtwin.estimation.model import (
    FRICTION_TERMS,
    SCALAR,
    VECTOR,
    Cyl,
    KernelParams,
    friction,
    friction_features,
    jacobian,
    payload_cog_kernel,
    payload_kernel,
    stiction_variance,
)
from loadtwin.kinematics import cylinder_geometry
from loadtwin.machine import load_machine

N = 500


@pytest.fixture(scope="module")
def setup():
    m = load_machine("reference")
    rng = np.random.default_rng(5)
    ga, gi = cylinder_geometry(m, "arm"), cylinder_geometry(m, "implement")
    q = np.stack(
        [
            m.beta + rng.uniform(-0.05, 0.05, N),
            rng.uniform(*ga.angle_range(), N),
            rng.uniform(*gi.angle_range(), N),
        ],
        -1,
    )
    qd = rng.normal(0, 0.3, (N, 3))
    qdd = rng.normal(0, 1.0, (N, 3))
    imp = m.spec.loader.implement
    px, pz = float(imp.payload_point[0]), float(imp.payload_point[1])
    fr = tuple(float(v) for v in rng.uniform(100, 1000, len(FRICTION_TERMS)))
    P = KernelParams(
        tuple(physical_parameters(m)),
        m.a2,
        m.a3,
        m.g,
        px,
        pz,
        Cyl.of(ga),
        Cyl.of(gi),
        fr,
        fr[::-1],
        (1.0, 2.0, 3.0),
    )
    return m, q, qd, qdd, P, ga, gi


def _args(q, qd, qdd, fa, fi):
    return (
        q[..., 0],
        q[..., 1],
        q[..., 2],
        qd[..., 0],
        qd[..., 1],
        qd[..., 2],
        qdd[..., 0],
        qdd[..., 1],
        qdd[..., 2],
        fa,
        fi,
    )


def test_jacobian_matches_kinematics(setup):
    _m, q, *_, ga, gi = setup
    np.testing.assert_allclose(
        jacobian(VECTOR, Cyl.of(ga), q[:, 1]), ga.jacobian(q[:, 1]), rtol=1e-14
    )
    np.testing.assert_allclose(
        jacobian(VECTOR, Cyl.of(gi), q[:, 2]), gi.jacobian(q[:, 2]), rtol=1e-14
    )


def test_kernel_recovers_payload_and_matches_dynamics(setup):
    """Torques from the regressor with a payload at (px, pz), pushed through the Jacobians and
    friction: the kernel returns the payload, its denominator equals payload_denominator and
    its τ34 excess the regressor's."""
    m, q, qd, qdd, P, ga, gi = setup
    mass = 475.0
    pi_l = np.array(P.pi) + mass * np.array([P.px**2 + P.pz**2, m.a3**2, P.px, P.pz, m.a3, 0.0])
    Y = loader_regressor(q, qd, qdd, m.a2, m.a3, m.g)
    tau = Y @ pi_l
    J3, J4 = ga.jacobian(q[:, 1]), gi.jacobian(q[:, 2])
    v3, v4 = J3 * qd[:, 1], J4 * qd[:, 2]
    pa, pi_ = np.full(N, 5e6), np.full(N, 3e6)
    fa = (tau[:, 0] + tau[:, 1]) / J3 + friction(VECTOR, P.fr_arm, v3, pa)
    fi = tau[:, 0] / J4 + friction(VECTOR, P.fr_imp, v4, pi_)
    M, den, d34, var, kv3, kv4, tau4 = payload_kernel(
        VECTOR, P, *_args(q, qd, qdd, fa, fi), pa, pi_
    )
    r = np.hypot(P.px, P.pz)
    al = np.arctan2(P.pz, P.px)
    np.testing.assert_allclose(
        den, payload_denominator(q, qd, qdd, m.a2, m.a3, r, al, m.g), rtol=1e-10, atol=1e-9
    )
    np.testing.assert_allclose(d34, Y[:, 1] @ (pi_l - np.array(P.pi)), rtol=1e-8, atol=1e-6)
    ok = np.abs(den) > 5
    np.testing.assert_allclose(M[ok], mass, rtol=1e-8)
    np.testing.assert_allclose(kv3, v3, rtol=1e-14)
    np.testing.assert_allclose(tau4, tau[:, 0], rtol=1e-9, atol=1e-6)
    # the joint solve gets the mass and the first moment along the implement
    mm, u = payload_cog_kernel(VECTOR, P, *_args(q, qd, qdd, fa, fi)[:9], d34, tau4)
    good = ok & np.isfinite(mm)
    np.testing.assert_allclose(mm[good], mass, rtol=1e-6)
    np.testing.assert_allclose(u[good] / mm[good], P.px, rtol=1e-6)
    # scalar path = vector path
    for i in range(0, N, 37):
        s = payload_kernel(
            SCALAR,
            P,
            *(float(a[i]) for a in _args(q, qd, qdd, fa, fi)),
            float(pa[i]),
            float(pi_[i]),
        )
        for a, b in zip(s, (M, den, d34, var, kv3, kv4, tau4), strict=True):
            assert a == pytest.approx(float(b[i]), rel=1e-10, abs=1e-9)  # libm vs NumPy ulps


def test_friction_features_are_the_friction_model():
    rng = np.random.default_rng(3)
    v = rng.normal(0, 0.05, 100)
    pm = rng.uniform(1e6, 1e7, 100)
    k = tuple(float(x) for x in rng.uniform(-5, 5, len(FRICTION_TERMS)))
    cols = friction_features(VECTOR, v, FRICTION_TERMS, pm)
    np.testing.assert_allclose(
        sum(c * kk for c, kk in zip(cols, k, strict=True)),
        friction(VECTOR, k, v, pm),
        rtol=1e-12,
        atol=1e-9,
    )
    for i in range(10):
        assert friction(SCALAR, k, float(v[i]), float(pm[i])) == pytest.approx(
            float(friction(VECTOR, k, v, pm)[i]), rel=1e-13
        )


def test_sigma_holds_the_seal_band_at_rest(setup):
    """A cylinder at rest may hold any friction force in its Coulomb band ±F_c: the kernel's
    τ34 variance grows by J²·F_c²/3 per resting cylinder (a uniform band), the term fades
    within a few v_ε of speed, and it is zero for a friction model without Coulomb terms."""
    _m, q, qd, qdd, P, ga, gi = setup
    k = (0.0, 300.0, 500.0, 0.0, 0.0, 0.0, 1e-5, 2e-5)
    pm = 8e6
    fc = 300.0 + 500.0 + (1e-5 + 2e-5) * pm
    assert stiction_variance(SCALAR, k, 0.0, pm) == pytest.approx(fc * fc / 3.0, rel=1e-12)
    assert stiction_variance(SCALAR, k, 0.05, pm) < 1e-6 * fc * fc
    v = np.linspace(-0.05, 0.05, 11)
    np.testing.assert_allclose(
        stiction_variance(VECTOR, k, v, pm),
        [stiction_variance(SCALAR, k, float(x), pm) for x in v],
        rtol=1e-12,
    )
    assert stiction_variance(SCALAR, (7.0, 0, 0, 3.0, 4.0, 5.0, 0, 0), 0.0, pm) == 0.0
    # in the kernel: both cylinders at rest (θ̇ = 0), with and without the Coulomb terms
    P_band = KernelParams(
        *(getattr(P, f) for f in ("pi", "a2", "a3", "g", "px", "pz", "arm", "imp")), k, k, P.s_res
    )
    P_none = KernelParams(
        *(getattr(P, f) for f in ("pi", "a2", "a3", "g", "px", "pz", "arm", "imp")),
        (0.0,) * 8,
        (0.0,) * 8,
        P.s_res,
    )
    still = np.zeros_like(qd)
    a = _args(q, still, qdd, np.full(N, 1e5), np.full(N, 5e4))
    var_band = payload_kernel(VECTOR, P_band, *a, pm, pm)[3]
    var_none = payload_kernel(VECTOR, P_none, *a, pm, pm)[3]
    J3, J4 = ga.jacobian(q[:, 1]), gi.jacobian(q[:, 2])
    np.testing.assert_allclose(var_band - var_none, (J3**2 + J4**2) * fc * fc / 3.0, rtol=1e-9)


def test_nominal_parameters_are_table1(setup):
    m = setup[0]
    np.testing.assert_allclose(setup[4].pi, LoaderParameters.from_machine(m).pi())


def test_frontend_conversion_equals_kinematics_and_hydraulics() -> None:
    """The front-end's one conversion (scalar and array) is the project's model_angles and
    piston_force (eq. 1-5), to rounding."""
    import numpy as np

    from loadtwin.estimation.frontend import Delays, Frontend, FrontendConfig
    from loadtwin.hydraulics import piston_force
    from loadtwin.kinematics import model_angles
    from loadtwin.machine import load_machine

    m = load_machine("reference")
    fe = Frontend(
        m,
        FrontendConfig(
            dt=1e-3,
            cutoff_hz=1.5,
            zeta=1.0,
            delays=Delays(0, 0, 0, 0),
            settle=0,
            eta=(1.0, 1.0, 1.0, 1.0),
        ),
    )
    rng = np.random.default_rng(5)
    pitch, arm, imp = rng.normal(0, 0.05, 50), rng.uniform(-0.7, 0.7, 50), rng.uniform(-1, 0.9, 50)
    p = rng.uniform(0, 2e7, (4, 50))
    out = fe.convert(pitch, arm, imp, *p)
    np.testing.assert_allclose(np.stack(out[:3], -1), model_angles(m, pitch, arm, imp), atol=1e-15)
    np.testing.assert_allclose(out[3], piston_force(p[0], p[1], m.arm_cylinder), rtol=1e-12)
    np.testing.assert_allclose(out[4], piston_force(p[2], p[3], m.implement_cylinder), rtol=1e-12)
    one = fe.convert(float(pitch[0]), float(arm[0]), float(imp[0]), *(float(v) for v in p[:, 0]))
    np.testing.assert_allclose(one, [o[0] for o in out], rtol=1e-15)
