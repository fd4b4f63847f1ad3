"""Cylinder length ↔ joint angle, and the cylinder Jacobian dl/dθ (closed form).

A cylinder joins a barrel pin ``b`` on the parent body to a rod pin ``r`` on the child body; the
child turns by ``φ`` about the joint ``J`` (all in the parent frame, loader plane):

    l(φ)² = |u + R(φ) r|²,   u = J − b
          = |u|² + |r|² + 2K·cos(φ − δ),   K = |u||r|,  δ = atan2(u_z r_x − u_x r_z, u·r)
    dl/dφ = −K·sin(φ − δ) / l

and the inverse ``φ = δ + s·acos((l² − |u|² − |r|²) / 2K)`` on the branch ``s`` the machine works
on (fixed per cylinder: the one whose mid-stroke angle is nearest zero). For the arm cylinder the
parent is the chassis, the joint the arm pivot and ``φ`` the chord angle relative to the chassis
(``θ3 = φ − β``); for the implement cylinder the parent is the arm frame, the joint the implement
pivot ``(a3, 0)`` and ``φ = θ4``. Since β is constant, ``dl/dθ3 = dl/dφ``.

The Jacobian is written once, :func:`loop_jacobian`, over an ops namespace: :data:`VECTOR_OPS`
(NumPy, batch) or :data:`SCALAR_OPS` (:mod:`math`, the twin's controller and the streaming
estimators); the two give the same bits for the same inputs. Its callers differ only in how
they form ``φ − δ`` (or its sine and cosine).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loadtwin.machine import Machine
from loadtwin.machine.model import Cylinder

F64 = NDArray[np.float64]
Which = Literal["arm", "implement"]

SCALAR_OPS = SimpleNamespace(sin=math.sin, cos=math.cos, sqrt=math.sqrt)
"""Scalar backend of :func:`loop_jacobian` (Python floats)."""

VECTOR_OPS = SimpleNamespace(sin=np.sin, cos=np.cos, sqrt=np.sqrt)
"""Vector backend of :func:`loop_jacobian` (NumPy arrays)."""


def loop_jacobian(o: Any, K: float, uu: float, sx: Any, cx: Any) -> Any:
    """dl/dφ = −K·sin(φ − δ) / l [m/rad], ``l = √(uu + 2K·cos(φ − δ))`` (module docstring).

    Args:
        o: Ops namespace (:data:`SCALAR_OPS`, :data:`VECTOR_OPS` or a superset of one).
        K: |u||r| [m²]. uu: |u|² + |r|² [m²].
        sx, cx: sin(φ − δ) and cos(φ − δ).
    """
    return -K * sx / o.sqrt(uu + 2.0 * K * cx)


@dataclass(frozen=True)
class CylinderGeometry:
    """Closed-form constants of one cylinder's loop (see the module docstring).

    Attributes:
        uu: |u|² + |r|² [m²].
        K: |u||r| [m²].
        delta: δ [rad].
        branch: s, +1 or −1.
        phi_offset: added to the joint angle to get φ (β for the arm, 0 for the implement) [rad].
        l_min, l_max: stroke limits [m].
    """

    uu: float
    K: float
    delta: float
    branch: float
    phi_offset: float
    l_min: float
    l_max: float

    def length(self, angle: ArrayLike) -> F64:
        """Pin-to-pin length l [m] at the model joint angle (θ3 or θ4) [rad]."""
        phi = np.asarray(angle, dtype=float) + self.phi_offset
        return np.sqrt(self.uu + 2.0 * self.K * np.cos(phi - self.delta))

    def jacobian(self, angle: ArrayLike) -> F64:
        """dl/dθ [m/rad] at the model joint angle [rad]."""
        out: F64 = self.dl_dphi(VECTOR_OPS, np.asarray(angle, dtype=float) + self.phi_offset)
        return out

    def dl_dphi(self, o: Any, phi: Any) -> Any:
        """dl/dφ [m/rad] at the loop angle φ (arm: chord angle; implement: θ4) [rad], on the
        backend ``o`` (:data:`SCALAR_OPS` for a float, :data:`VECTOR_OPS` for an array)."""
        x = phi - self.delta
        return loop_jacobian(o, self.K, self.uu, o.sin(x), o.cos(x))

    def angle(self, length: ArrayLike) -> F64:
        """Model joint angle [rad] from the pin-to-pin length [m] (inverse of :meth:`length`).

        Raises:
            ValueError: a length no pose of the loop can have.
        """
        ll = np.asarray(length, dtype=float)
        c = (ll * ll - self.uu) / (2.0 * self.K)
        if np.any(np.abs(c) > 1.0 + 1e-12):
            raise ValueError("cylinder length outside what the pins can reach")
        phi = self.delta + self.branch * np.arccos(np.clip(c, -1.0, 1.0))
        ang = phi - self.phi_offset
        return (ang + math.pi) % (2.0 * math.pi) - math.pi

    def velocity(self, angle: ArrayLike, rate: ArrayLike) -> F64:
        """Cylinder velocity dl/dt [m/s] from the joint angle [rad] and its rate [rad/s]."""
        return self.jacobian(angle) * np.asarray(rate, dtype=float)

    def angle_range(self) -> tuple[float, float]:
        """Joint-angle range [rad] that the stroke allows, (low, high)."""
        a, b = float(self.angle(self.l_min)), float(self.angle(self.l_max))
        return (min(a, b), max(a, b))


def _geometry(
    joint: F64, barrel: F64, rod: F64, phi_offset: float, cyl: Cylinder
) -> CylinderGeometry:
    u = joint - barrel
    uu = float(u @ u + rod @ rod)
    K = float(np.hypot(*u) * np.hypot(*rod))
    delta = math.atan2(u[1] * rod[0] - u[0] * rod[1], float(u @ rod))
    c_mid = (((cyl.l_min + cyl.l_max) / 2.0) ** 2 - uu) / (2.0 * K)
    best = 1.0
    best_abs = math.inf
    for s in (1.0, -1.0):
        ang = delta + s * math.acos(max(-1.0, min(1.0, c_mid))) - phi_offset
        ang = (ang + math.pi) % (2.0 * math.pi) - math.pi
        if abs(ang) < best_abs:
            best, best_abs = s, abs(ang)
    return CylinderGeometry(uu, K, delta, best, phi_offset, cyl.l_min, cyl.l_max)


def cylinder_geometry(machine: Machine, which: Which) -> CylinderGeometry:
    """The closed-form loop constants of the arm or implement cylinder of ``machine``."""
    cache = machine._extra
    key = f"cyl_{which}"
    if key not in cache:
        ld = machine.spec.loader
        if which == "arm":
            cyl = ld.arm_cylinder
            geo = _geometry(
                machine.arm_pivot, np.array(cyl.barrel), np.array(cyl.rod), machine.beta, cyl
            )
        elif which == "implement":
            cyl = ld.implement_cylinder
            geo = _geometry(
                np.array([machine.a3, 0.0]), np.array(cyl.barrel), np.array(cyl.rod), 0.0, cyl
            )
        else:
            raise ValueError(f"which must be 'arm' or 'implement', not {which!r}")
        cache[key] = geo
    geo_out: CylinderGeometry = cache[key]
    return geo_out


def cylinder_length(machine: Machine, which: Which, angle: ArrayLike) -> F64:
    """Cylinder pin-to-pin length [m] at θ3 (arm) or θ4 (implement) [rad]."""
    return cylinder_geometry(machine, which).length(angle)


def cylinder_angle(machine: Machine, which: Which, length: ArrayLike) -> F64:
    """θ3 (arm) or θ4 (implement) [rad] at a cylinder length [m]."""
    return cylinder_geometry(machine, which).angle(length)


def cylinder_jacobian(machine: Machine, which: Which, angle: ArrayLike) -> F64:
    """dl/dθ [m/rad] of the arm (θ3) or implement (θ4) cylinder."""
    return cylinder_geometry(machine, which).jacobian(angle)


def cylinder_velocity(machine: Machine, which: Which, angle: ArrayLike, rate: ArrayLike) -> F64:
    """Cylinder velocity [m/s] from the joint angle [rad] and rate [rad/s] (v = J·θ̇)."""
    return cylinder_geometry(machine, which).velocity(angle, rate)
