"""The dynamic estimator's per-sample model, written once for both backends.

Every function here takes an ops namespace ``o`` first: :data:`SCALAR` (``math``, Python floats,
the streaming path) or :data:`VECTOR` (NumPy arrays, the batch path). The arithmetic is the
same text, so batch and stream cannot drift; the tests also check the torque model equal to
:func:`loadtwin.dynamics.loader_regressor` and the denominator to
:func:`loadtwin.dynamics.payload_denominator`.

Cylinder friction model (force excess of the measured rod force over the ideal one, per
cylinder, linear in its coefficients; ``v`` the rod velocity [m/s]):

    ΔF = c_visc·v + (c_coul + c_coul_p·p̄)·sign(v) + (c_tanh + c_tanh_p·p̄)·tanh(v/v_ε)
         + c_ext·max(v,0)² − c_ret·min(v,0)² + f0

``c_visc`` is the paper's ``C_HC`` (eq. 14-15); the Coulomb seal friction grows with the mean
chamber pressure ``p̄ = (p_cap + p_rod)/2`` [Pa] (a seal pressed harder rubs harder); the
``c_ext``/``c_ret`` terms are a line loss ``∝ v·|v|`` separately for extending and
retracting; ``f0`` a force offset (sensor zero).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from loadtwin.kinematics.cylinders import CylinderGeometry, loop_jacobian

V_EPS = 0.005
"""Velocity scale of the tanh Coulomb model [m/s]."""

V_DEAD = 1.0e-5
"""Dead band of sign(v) [m/s]: below it a rod counts as at rest (sign 0), so that round-off
in a resting velocity cannot flip the Coulomb term."""

FRICTION_TERMS = ("visc", "coul", "tanh", "ext", "ret", "f0", "coul_p", "tanh_p")
"""Friction model terms, in parameter order (see the module docstring)."""


def _sign_s(v: float) -> float:
    return 1.0 if v > V_DEAD else (-1.0 if v < -V_DEAD else 0.0)


def _sign_v(v: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.where(v > V_DEAD, 1.0, np.where(v < -V_DEAD, -1.0, 0.0))
    return out


SCALAR = SimpleNamespace(
    cos=math.cos,
    sin=math.sin,
    sqrt=math.sqrt,
    tanh=math.tanh,
    exp=math.exp,
    abs=abs,
    sign=_sign_s,
    pos=lambda v: v if v > 0.0 else 0.0,
    neg=lambda v: v if v < 0.0 else 0.0,
    where=lambda c, a, b: a if c else b,
    maximum=max,
)
"""Scalar backend (streaming)."""

VECTOR = SimpleNamespace(
    cos=np.cos,
    sin=np.sin,
    sqrt=np.sqrt,
    tanh=np.tanh,
    exp=np.exp,
    abs=np.abs,
    sign=_sign_v,
    pos=lambda v: np.maximum(v, 0.0),
    neg=lambda v: np.minimum(v, 0.0),
    where=np.where,
    maximum=np.maximum,
)
"""Vector backend (batch)."""


@dataclass(frozen=True)
class Cyl:
    """Closed-form loop constants of one cylinder (from :class:`CylinderGeometry`)."""

    uu: float
    K: float
    off: float  # phi_offset − delta [rad]

    @classmethod
    def of(cls, g: CylinderGeometry) -> Cyl:
        return cls(g.uu, g.K, g.phi_offset - g.delta)


def jacobian(o: Any, c: Cyl, angle: Any) -> Any:
    """dl/dθ [m/rad] (:func:`~loadtwin.kinematics.cylinders.loop_jacobian` at θ + off)."""
    x = angle + c.off
    return loop_jacobian(o, c.K, c.uu, o.sin(x), o.cos(x))


def jacobian_cs(o: Any, c: Cyl, ca: Any, sa: Any) -> Any:
    """:func:`jacobian` from the angle's cosine and sine (angle-sum identities: no new trig)."""
    co, so = math.cos(c.off), math.sin(c.off)
    sx = sa * co + ca * so
    cx = ca * co - sa * so
    return loop_jacobian(o, c.K, c.uu, sx, cx)


def friction(o: Any, k: tuple[float, ...], v: Any, pm: Any = 0.0) -> Any:
    """Force excess ΔF [N] of one cylinder at rod velocity v [m/s] and mean chamber pressure
    pm [Pa], coefficients ``k`` in :data:`FRICTION_TERMS` order (zero terms are skipped)."""
    f = 0.0 * v
    if k[0]:
        f = f + k[0] * v
    if k[1]:
        f = f + k[1] * o.sign(v)
    if k[2]:
        f = f + k[2] * o.tanh(v / V_EPS)
    if k[3]:
        p = o.pos(v)
        f = f + k[3] * (p * p)
    if k[4]:
        q = o.neg(v)
        f = f - k[4] * (q * q)
    if k[5]:
        f = f + k[5]
    if k[6]:
        f = f + k[6] * (o.sign(v) * pm)
    if k[7]:
        f = f + k[7] * (o.tanh(v / V_EPS) * pm)
    return f


def friction_features(o: Any, v: Any, terms: tuple[str, ...], pm: Any = 0.0) -> list[Any]:
    """The friction model's regressor columns for ``terms`` (force per unit coefficient)."""
    cols = {
        "coul_p": lambda: o.sign(v) * pm,
        "tanh_p": lambda: o.tanh(v / V_EPS) * pm,
        "visc": lambda: v,
        "coul": lambda: o.sign(v),
        "tanh": lambda: o.tanh(v / V_EPS),
        "ext": lambda: o.pos(v) ** 2,
        "ret": lambda: -(o.neg(v) ** 2),
        "f0": lambda: 1.0 + 0.0 * v,
    }
    return [cols[t]() for t in terms]


@dataclass(frozen=True)
class KernelParams:
    """Numbers the dynamic kernel needs (all SI).

    Attributes:
        pi: π (6) of the unloaded loader (eq. 9 corrected).
        a2, a3, g: Chain lengths [m], gravity [m/s²].
        px, pz: Assumed payload point in the implement frame [m] (for the denominator).
        arm, imp: Cylinder loop constants.
        fr_arm, fr_imp: Friction coefficients in :data:`FRICTION_TERMS` order.
        s_res: Residual variance model of τ34 [(N·m)²]: ``s0 + s1·θ̈23² + s2·θ̇23²``.
    """

    pi: tuple[float, ...]
    a2: float
    a3: float
    g: float
    px: float
    pz: float
    arm: Cyl
    imp: Cyl
    fr_arm: tuple[float, ...] = (0.0,) * 8
    fr_imp: tuple[float, ...] = (0.0,) * 8
    s_res: tuple[float, float, float] = (0.0, 0.0, 0.0)
    extra: dict[str, float] = field(default_factory=dict)


def payload_kernel(
    o: Any,
    P: KernelParams,
    t2: Any,
    t3: Any,
    t4: Any,
    w2: Any,
    w3: Any,
    w4: Any,
    e2: Any,
    e3: Any,
    e4: Any,
    fa: Any,
    fi: Any,
    pa: Any = 0.0,
    pi_: Any = 0.0,
    g_scale: Any = 1.0,
) -> tuple[Any, ...]:
    """The payload per sample (eq. 13 corrected, with eq. 14-15 compensation); ``pa``, ``pi_``
    the mean chamber pressures [Pa] of the arm and implement cylinders; ``g_scale`` the
    apparent gravity's magnitude over ``P.g`` [-] (its direction is in ``t2``:
    :class:`~loadtwin.estimation.frontend.ApparentGravity`).

    Returns:
        ``(M, den, d34, var34, v3, v4, tau4)``: payload [kg]; denominator [N·m/kg]; τL,34 − τNL,34
        [N·m]; the variance of τ34's residual [(N·m)²]; rod velocities [m/s]; τ4 measured
        [N·m] (compensated).
    """
    t23 = t2 + t3
    w234 = w2 + w3 + w4
    e23 = e2 + e3
    e234 = e23 + e4
    c3, s3 = o.cos(t3), o.sin(t3)
    c4, s4 = o.cos(t4), o.sin(t4)
    c23, s23 = o.cos(t23), o.sin(t23)
    J3 = jacobian_cs(o, P.arm, c3, s3)
    J4 = jacobian_cs(o, P.imp, c4, s4)
    v3 = J3 * w3
    v4 = J4 * w4
    tau4 = J4 * (fi - friction(o, P.fr_imp, v4, pi_))
    tau34 = J3 * (fa - friction(o, P.fr_arm, v3, pa)) - tau4
    w2s = w2 * w2
    w234s = w234 * w234
    a2, a3, g = P.a2, P.a3, P.g * g_scale
    k2 = e2 * c3 + w2s * s3
    pi = P.pi
    nl34 = (
        e23 * pi[1]
        + a3 * (e234 * c4 - w234s * s4) * pi[2]
        + a3 * (-e234 * s4 - w234s * c4) * pi[3]
        + (a2 * k2 + g * c23) * pi[4]
        + (a2 * (-e2 * s3 + w2s * c3) - g * s23) * pi[5]
    )
    # r·cos(θ4+α) = px·c4 − pz·s4 and r·sin(θ4+α) = px·s4 + pz·c4
    den = (
        a3 * a3 * e23
        + a2 * a3 * k2
        + a3 * (e234 * (P.px * c4 - P.pz * s4) - w234s * (P.px * s4 + P.pz * c4))
        + g * a3 * c23
    )
    d34 = tau34 - nl34
    var34 = (
        P.s_res[0]
        + P.s_res[1] * e23 * e23
        + P.s_res[2] * (w2 + w3) * (w2 + w3)
        + J3 * J3 * stiction_variance(o, P.fr_arm, v3, pa)
        + J4 * J4 * stiction_variance(o, P.fr_imp, v4, pi_)
    )
    return d34 / den, den, d34, var34, v3, v4, tau4


def stiction_variance(o: Any, k: tuple[float, ...], v: Any, pm: Any = 0.0) -> Any:
    """Variance [N²] of a cylinder's friction force that the model cannot know at rest.

    A seal at rest holds any force within its Coulomb band ±F_c (F_c = c_coul + c_tanh +
    (c_coul_p + c_tanh_p)·p̄, the identified coefficients of :func:`friction`), where the model
    puts ``F_c·tanh(v/v_ε) ≈ 0``: uniform over the band, variance F_c²/3. It fades with
    speed as the model's own sign term takes over, weight ``1 − tanh²(v/v_ε)``. No new
    parameter: the band is the calibration's friction, the only place it matters is a
    cylinder that stands still (a held load). Without Coulomb terms it is zero."""
    if not (k[1] or k[2] or k[6] or k[7]):
        return 0.0 * v  # no Coulomb terms (as friction() skips zero terms)
    fc = k[1] + k[2] + (k[6] + k[7]) * pm
    # 1 − tanh²(x) = 4e^{−2|x|}/(1 + e^{−2|x|})²: no cancellation at speed
    e = o.exp(-2.0 * o.abs(v) / V_EPS)
    return fc * fc * (4.0 * e / ((1.0 + e) * (1.0 + e))) / 3.0


def payload_cog_kernel(
    o: Any,
    P: KernelParams,
    t2: Any,
    t3: Any,
    t4: Any,
    w2: Any,
    w3: Any,
    w4: Any,
    e2: Any,
    e3: Any,
    e4: Any,
    d34: Any,
    tau4: Any,
    g_scale: Any = 1.0,
) -> tuple[Any, Any]:
    """Payload mass and first moment along the implement from both rows (option); ``g_scale``
    as in :func:`payload_kernel`.

    Unknowns ``m`` [kg] and ``u = m·x_p`` [kg·m] (payload COG along the implement's x axis),
    with the COG height ``z_p = P.pz`` assumed; the payload's point-mass inertia about the
    implement pivot uses the nominal ``(px, pz)``. Rows (deviation from the unloaded model):

        Δτ4  = m·(z_p·y14 + |p|²·θ̈234) + u·y13
        Δτ34 = m·(a3²·θ̈23 + a3·y25 + z_p·y24) + u·y23

    Returns:
        ``(m, u)`` per sample; NaN where the 2×2 system is singular.
    """
    t23 = t2 + t3
    t234 = t23 + t4
    t34 = t3 + t4
    w23 = w2 + w3
    w234 = w23 + w4
    e23 = e2 + e3
    e234 = e23 + e4
    a2, a3, g = P.a2, P.a3, P.g * g_scale
    pi = P.pi
    c3, s3, c4, s4 = o.cos(t3), o.sin(t3), o.cos(t4), o.sin(t4)
    c34, s34, c234, s234 = o.cos(t34), o.sin(t34), o.cos(t234), o.sin(t234)
    w2s, w23s, w234s = w2 * w2, w23 * w23, w234 * w234
    y13 = a2 * (e2 * c34 + w2s * s34) + a3 * (e23 * c4 + w23s * s4) + g * c234
    y14 = a2 * (-e2 * s34 + w2s * c34) + a3 * (-e23 * s4 + w23s * c4) - g * s234
    nl4 = e234 * pi[0] + y13 * pi[2] + y14 * pi[3]
    d4 = tau4 - nl4
    y23 = a3 * (e234 * c4 - w234s * s4)
    y24 = a3 * (-e234 * s4 - w234s * c4)
    y25 = a2 * (e2 * c3 + w2s * s3) + g * o.cos(t23)
    p2 = P.px * P.px + P.pz * P.pz
    a11 = P.pz * y14 + p2 * e234
    a12 = y13
    a21 = a3 * a3 * e23 + a3 * y25 + P.pz * y24
    a22 = y23
    det = a11 * a22 - a12 * a21
    m = (d4 * a22 - a12 * d34) / det
    u = (a11 * d34 - a21 * d4) / det
    return m, u
