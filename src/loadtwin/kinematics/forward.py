"""Forward kinematics of the loader in the chassis frame and of the planar 3R chain.

Loader-plane points are (x, z) in the chassis frame; :func:`to_chassis_3d` lifts them to 3D at
y = 0. The arm frame has its origin at the arm pivot A and x along the chord (at angle φ above
the chassis x axis); the implement frame has its origin at the implement pivot B and x along the
implement's reference line (at φ + θ4).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loadtwin.machine import Machine

F64 = NDArray[np.float64]


def rot2(angle: ArrayLike) -> F64:
    """Planar rotation matrices, shape (..., 2, 2), for angles [rad] (x toward z positive)."""
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _apply(origin: F64, angle: F64, local: ArrayLike) -> F64:
    local = np.asarray(local, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    x = origin[..., 0] + c * local[..., 0] - s * local[..., 1]
    z = origin[..., 1] + s * local[..., 0] + c * local[..., 1]
    return np.stack([x, z], axis=-1)


def polar(r: float, alpha: float) -> F64:
    """Body-frame point of a polar COG (r [m], α [rad])."""
    return np.array([r * np.cos(alpha), r * np.sin(alpha)])


def loader_points(
    machine: Machine, arm_phi: ArrayLike, theta4: ArrayLike, payload_point: ArrayLike | None = None
) -> dict[str, F64]:
    """Loader points in the chassis frame's loader plane, (x, z) [m], shape (..., 2) each.

    Args:
        machine: The machine.
        arm_phi: Arm chord angle above the chassis x axis φ = θ3 + β [rad].
        theta4: Implement angle relative to the chord θ4 [rad].
        payload_point: Payload COG in the implement frame [m]; default the machine's.

    Returns:
        ``arm_pivot``, ``implement_pivot``, ``arm_cog``, ``implement_cog``, ``payload``,
        ``arm_cyl_barrel``, ``arm_cyl_rod``, ``imp_cyl_barrel``, ``imp_cyl_rod``.
    """
    ld = machine.spec.loader
    phi = np.asarray(arm_phi, dtype=float)
    th4 = np.asarray(theta4, dtype=float)
    phi, th4 = np.broadcast_arrays(phi, th4)
    A = np.broadcast_to(machine.arm_pivot, (*phi.shape, 2))
    B = _apply(A, phi, (machine.a3, 0.0))
    imp = phi + th4
    pp = ld.implement.payload_point if payload_point is None else payload_point
    return {
        "arm_pivot": np.array(A),
        "implement_pivot": B,
        "arm_cog": _apply(A, phi, polar(ld.arm.r, ld.arm.alpha)),
        "implement_cog": _apply(B, imp, polar(ld.implement.r, ld.implement.alpha)),
        "payload": _apply(B, imp, pp),
        "arm_cyl_barrel": np.broadcast_to(
            np.array(ld.arm_cylinder.barrel, float), (*phi.shape, 2)
        ).copy(),
        "arm_cyl_rod": _apply(A, phi, ld.arm_cylinder.rod),
        "imp_cyl_barrel": _apply(A, phi, ld.implement_cylinder.barrel),
        "imp_cyl_rod": _apply(B, imp, ld.implement_cylinder.rod),
    }


def to_chassis_3d(xz: ArrayLike, y: float = 0.0) -> F64:
    """Lift loader-plane points (..., 2) to chassis-frame 3D points (..., 3) at lateral y [m]."""
    xz = np.asarray(xz, dtype=float)
    return np.stack([xz[..., 0], np.full(xz.shape[:-1], y), xz[..., 1]], axis=-1)


def chain_points(q: ArrayLike, a2: float, a3: float) -> tuple[F64, F64]:
    """Arm pivot and implement pivot of the planar 3R chain, relative to the pitch joint.

    Args:
        q: (θ2, θ3, θ4) [rad], shape (..., 3).
        a2: Pitch joint → arm pivot [m].
        a3: Arm pivot → implement pivot [m].

    Returns:
        (A, B), each (..., 2) [m] in a frame with X horizontal forward, Y up.
    """
    q = np.asarray(q, dtype=float)
    t2 = q[..., 0]
    t23 = t2 + q[..., 1]
    A = np.stack([a2 * np.cos(t2), a2 * np.sin(t2)], -1)
    B = A + np.stack([a3 * np.cos(t23), a3 * np.sin(t23)], -1)
    return A, B
