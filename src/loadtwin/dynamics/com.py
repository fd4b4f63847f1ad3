"""Whole-vehicle centre of mass in 3D for given angles, payload mass and payload position.

Parts: chassis, front axle (rolled about its pivot), ballast, arm, implement, cylinder barrels
and rods, payload. A cylinder's barrel COG is taken at ``l_min/2`` from its barrel pin along the
cylinder axis and its rod COG at ``l_min/2`` from the rod pin (the twin builds its bodies the
same way, but computes its COG with MuJoCo's ``subtree_com``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loadtwin.kinematics.forward import loader_points
from loadtwin.machine import Machine

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleCom:
    """Result of :func:`vehicle_com`.

    Attributes:
        com: Whole-vehicle COM [m], chassis frame, shape (..., 3).
        mass: Total mass including payload [kg], shape (...).
        com_no_payload: COM without the payload [m], shape (..., 3).
        mass_no_payload: [kg] (scalar).
    """

    com: F64
    mass: F64
    com_no_payload: F64
    mass_no_payload: float


def attitude_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike = 0.0) -> F64:
    """Chassis → world rotation ``R = Rz(ψ)·Ry(θ)·Rx(φ)`` (ISO 8855), shape (..., 3, 3).

    Args:
        roll: φ [rad], left side up positive. pitch: θ [rad], nose-down positive. yaw: ψ [rad].
    """
    r, p, y = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty((*r.shape, 3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def _lift(xz: F64) -> F64:
    return np.stack([xz[..., 0], np.zeros(xz.shape[:-1]), xz[..., 1]], axis=-1)


def cylinder_cogs(barrel_pin: F64, rod_pin: F64, l_min: float) -> tuple[F64, F64]:
    """Barrel and rod COGs (x, z) [m] of a cylinder from its pins (see the module docstring)."""
    d = rod_pin - barrel_pin
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return barrel_pin + 0.5 * l_min * u, rod_pin - 0.5 * l_min * u


def vehicle_com(
    machine: Machine,
    arm_phi: ArrayLike,
    theta4: ArrayLike,
    payload_mass: ArrayLike = 0.0,
    payload_point: ArrayLike | None = None,
    axle_roll: ArrayLike = 0.0,
) -> VehicleCom:
    """Whole-vehicle centre of mass in the chassis frame.

    Args:
        machine: The machine.
        arm_phi: Arm chord angle relative to the chassis x axis φ = θ3 + β [rad], (...).
        theta4: Implement angle relative to the arm [rad], (...).
        payload_mass: Payload [kg], (...).
        payload_point: Payload COG in the implement frame (x, z) [m]; default the machine's.
        axle_roll: Front-axle roll relative to the chassis [rad] (about the pivot's x axis).

    Returns:
        :class:`VehicleCom`.
    """
    s = machine.spec
    ld = s.loader
    pts = loader_points(machine, arm_phi, theta4, payload_point)
    shape = pts["arm_cog"].shape[:-1]
    mp = np.broadcast_to(np.asarray(payload_mass, dtype=float), shape)

    m_sum = s.chassis.mass
    mom = s.chassis.mass * np.array(s.chassis.cog)
    for b in s.ballast:
        m_sum += b.mass
        mom = mom + b.mass * np.array(b.cog)
    fa = s.front_axle
    piv = np.array(fa.pivot)
    off = np.array(fa.cog) - piv
    ar = np.asarray(axle_roll, dtype=float)
    c, sn = np.cos(ar), np.sin(ar)
    axle_cog = np.stack(
        np.broadcast_arrays(
            piv[0] + off[0] + 0 * ar,
            piv[1] + c * off[1] - sn * off[2],
            piv[2] + sn * off[1] + c * off[2],
        ),
        axis=-1,
    )
    m_sum += fa.mass
    mom = mom + fa.mass * axle_cog
    mom = (
        mom + ld.arm.mass * _lift(pts["arm_cog"]) + ld.implement.mass * _lift(pts["implement_cog"])
    )
    m_sum += ld.arm.mass + ld.implement.mass
    for cyl, pin_b, pin_r in (
        (ld.arm_cylinder, "arm_cyl_barrel", "arm_cyl_rod"),
        (ld.implement_cylinder, "imp_cyl_barrel", "imp_cyl_rod"),
    ):
        cb, cr = cylinder_cogs(pts[pin_b], pts[pin_r], cyl.l_min)
        mom = mom + cyl.count * (cyl.mass_barrel * _lift(cb) + cyl.mass_rod * _lift(cr))
        m_sum += cyl.count * (cyl.mass_barrel + cyl.mass_rod)
    mom = np.broadcast_to(mom, (*shape, 3))
    com0 = mom / m_sum
    mom_p = mom + mp[..., None] * _lift(pts["payload"])
    mass = m_sum + mp
    return VehicleCom(
        com=mom_p / mass[..., None], mass=mass, com_no_payload=com0, mass_no_payload=float(m_sum)
    )
