"""Hydraulic forces and joint torques (Tuerlinckx et al. 2025, eq. 1-5 and 14-15).

Pure functions over NumPy arrays. Forces are rod forces, positive pushing (extending).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loadtwin.kinematics.cylinders import cylinder_geometry
from loadtwin.machine import Machine
from loadtwin.machine.model import Cylinder

F64 = NDArray[np.float64]


def chamber_areas(cyl: Cylinder) -> tuple[float, float]:
    """Cap and rod chamber areas [m²] of the function (all ``count`` cylinders together).

    ``A_cap = π/4·D²`` (eq. 3), ``A_rod = π/4·(D² − d²)`` (eq. 4).
    """
    a_cap = math.pi / 4.0 * cyl.bore**2 * cyl.count
    a_rod = math.pi / 4.0 * (cyl.bore**2 - cyl.rod_diameter**2) * cyl.count
    return a_cap, a_rod


def piston_force(
    p_cap: ArrayLike,
    p_rod: ArrayLike,
    cyl: Cylinder,
    eta_cap: float = 1.0,
    eta_rod: float | None = None,
) -> F64:
    """Hydraulic force on the rod [N] from chamber pressures [Pa].

    ``F = η_cap·p_cap·A_cap − η_rod·p_rod·A_rod`` (eq. 1, 2, 5). The paper uses one η for both
    chambers; ``eta_rod`` defaults to ``eta_cap``.
    """
    a_cap, a_rod = chamber_areas(cyl)
    er = eta_cap if eta_rod is None else eta_rod
    return eta_cap * a_cap * np.asarray(p_cap, dtype=float) - er * a_rod * np.asarray(
        p_rod, dtype=float
    )


def damping_force(v: ArrayLike, c_hc: float) -> F64:
    """Viscous damping force ``F_damp = C_HC·v`` [N] (eq. 15); v [m/s], C_HC [N·s/m]."""
    return c_hc * np.asarray(v, dtype=float)


def compensated_force(force: ArrayLike, v: ArrayLike, c_hc: float) -> F64:
    """Damping-compensated rod force ``F = A·P − C_HC·v`` [N] (eq. 14)."""
    return np.asarray(force, dtype=float) - damping_force(v, c_hc)


def joint_torques(
    machine: Machine, theta3: ArrayLike, theta4: ArrayLike, f_arm: ArrayLike, f_imp: ArrayLike
) -> tuple[F64, F64]:
    """Joint torques by virtual work, ``τ = (∂l/∂θ)·F`` [N·m].

    Args:
        theta3: Arm angle relative to link 2 [rad].
        theta4: Implement angle relative to the arm [rad].
        f_arm: Arm cylinder rod force [N], pushing positive.
        f_imp: Implement cylinder rod force [N], pushing positive.

    Returns:
        (τ3, τ4): torque on the arm at the arm joint and on the implement at the implement
        joint [N·m], counter-clockwise (lifting) positive. The implement cylinder's length
        depends only on θ4, so it adds nothing to τ3.
    """
    j3 = cylinder_geometry(machine, "arm").jacobian(theta3)
    j4 = cylinder_geometry(machine, "implement").jacobian(theta4)
    return j3 * np.asarray(f_arm, dtype=float), j4 * np.asarray(f_imp, dtype=float)


def torques_from_pressures(
    machine: Machine,
    q: ArrayLike,
    p_arm_cap: ArrayLike,
    p_arm_rod: ArrayLike,
    p_imp_cap: ArrayLike,
    p_imp_rod: ArrayLike,
    eta_arm: float | None = None,
    eta_imp: float | None = None,
) -> tuple[F64, F64]:
    """(τ3, τ4) [N·m] from the four pressures [Pa] at model angles q (..., 3) [rad].

    η defaults to the machine file's ``sensors.eta_arm`` / ``sensors.eta_implement``.
    """
    q = np.asarray(q, dtype=float)
    s = machine.spec.sensors
    ea = s.eta_arm if eta_arm is None else eta_arm
    ei = s.eta_implement if eta_imp is None else eta_imp
    fa = piston_force(p_arm_cap, p_arm_rod, machine.arm_cylinder, ea)
    fi = piston_force(p_imp_cap, p_imp_rod, machine.implement_cylinder, ei)
    return joint_torques(machine, q[..., 1], q[..., 2], fa, fi)


__all__ = [
    "chamber_areas",
    "compensated_force",
    "damping_force",
    "joint_torques",
    "piston_force",
    "torques_from_pressures",
]
