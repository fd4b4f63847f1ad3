"""The planar 3R loader model in linear-in-parameters form (2025 paper eq. 6-10, corrected).

Rows ``(τ4, τ34)`` with ``τ34 = τ3 − τ4``; parameters
``π = (π_d1, π_d2, π_s1, π_s2, π_s3, π_s4)`` (eq. 9, as corrected in the papers' README):

    π_d1 = I_imp + M_imp·r4²            π_s1 = M_imp·r4·cos α4
    π_d2 = I_arm + M_arm·r3² + M_imp·a3² π_s2 = M_imp·r4·sin α4
    π_s3 = M_imp·a3 + M_arm·r3·cos α3    π_s4 = M_arm·r3·sin α3

Verified in the tests against Pinocchio's RNEA and MuJoCo's ``mj_inverse`` on an open chain
built there.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

PARAM_NAMES = ("pi_d1", "pi_d2", "pi_s1", "pi_s2", "pi_s3", "pi_s4")


def loader_regressor(
    q: ArrayLike, qd: ArrayLike, qdd: ArrayLike, a2: float, a3: float, g: float = 9.81
) -> F64:
    """The regressor Y of eq. (9)-(10), corrected: ``(τ4, τ34) = Y·π``.

    Args:
        q: (θ2, θ3, θ4) [rad] along the last axis, shape (..., 3).
        qd: Joint velocities [rad/s], shape (..., 3).
        qdd: Joint accelerations [rad/s²], shape (..., 3).
        a2: Pitch joint → arm pivot [m].
        a3: Arm pivot → implement pivot [m].
        g: Gravitational acceleration [m/s²].

    Returns:
        Y, shape (..., 2, 6): rows (τ4, τ34) [N·m per unit parameter].
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    qdd = np.asarray(qdd, dtype=float)
    t2, t3, t4 = q[..., 0], q[..., 1], q[..., 2]
    w2 = qd[..., 0]
    w23 = w2 + qd[..., 1]
    w234 = w23 + qd[..., 2]
    e2 = qdd[..., 0]
    e23 = e2 + qdd[..., 1]
    e234 = e23 + qdd[..., 2]
    t23 = t2 + t3
    t34 = t3 + t4
    t234 = t23 + t4
    c34, s34 = np.cos(t34), np.sin(t34)
    c4, s4 = np.cos(t4), np.sin(t4)
    c3, s3 = np.cos(t3), np.sin(t3)
    c234, s234 = np.cos(t234), np.sin(t234)
    c23, s23 = np.cos(t23), np.sin(t23)
    w2s = w2 * w2
    w23s = w23 * w23
    w234s = w234 * w234

    Y = np.zeros((*t2.shape, 2, 6))
    # row τ4 (eq. 10: y11, y13, y14; y13 with θ̇23² as corrected)
    Y[..., 0, 0] = e234
    Y[..., 0, 2] = a2 * (e2 * c34 + w2s * s34) + a3 * (e23 * c4 + w23s * s4) + g * c234
    Y[..., 0, 3] = a2 * (-e2 * s34 + w2s * c34) + a3 * (-e23 * s4 + w23s * c4) - g * s234
    # row τ34 (eq. 10: y22..y26; y23 as corrected)
    Y[..., 1, 1] = e23
    Y[..., 1, 2] = a3 * (e234 * c4 - w234s * s4)
    Y[..., 1, 3] = a3 * (-e234 * s4 - w234s * c4)
    Y[..., 1, 4] = a2 * (e2 * c3 + w2s * s3) + g * c23
    Y[..., 1, 5] = a2 * (-e2 * s3 + w2s * c3) - g * s23
    return Y
