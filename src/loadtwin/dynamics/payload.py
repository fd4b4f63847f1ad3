"""The payload from the arm-minus-implement torque (2025 paper eq. 11-13, corrected)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def payload_denominator(
    q: ArrayLike,
    qd: ArrayLike,
    qdd: ArrayLike,
    a2: float,
    a3: float,
    r4: float,
    alpha4: float,
    g: float = 9.81,
) -> F64:
    """∂τ34/∂M_pl for a point payload at polar (r4, α4) in the implement frame [N·m/kg].

    ``a3²·θ̈23 + a2·a3(θ̈2·cos θ3 + θ̇2²·sin θ3) + a3·r4(θ̈234·cos(θ4+α4) − θ̇234²·sin(θ4+α4))
    + g·a3·cos θ23`` (eq. 13, corrected).
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    qdd = np.asarray(qdd, dtype=float)
    t3, t4 = q[..., 1], q[..., 2]
    t23 = q[..., 0] + t3
    w2 = qd[..., 0]
    w234 = w2 + qd[..., 1] + qd[..., 2]
    e2 = qdd[..., 0]
    e23 = e2 + qdd[..., 1]
    e234 = e23 + qdd[..., 2]
    return (
        a3 * a3 * e23
        + a2 * a3 * (e2 * np.cos(t3) + w2 * w2 * np.sin(t3))
        + a3 * r4 * (e234 * np.cos(t4 + alpha4) - w234 * w234 * np.sin(t4 + alpha4))
        + g * a3 * np.cos(t23)
    )


def payload_from_torques(
    tau34_loaded: ArrayLike, tau34_unloaded: ArrayLike, denominator: ArrayLike
) -> F64:
    """``M_pl = (τL,34 − τNL,34) / denominator`` [kg] (eq. 13)."""
    return (np.asarray(tau34_loaded, float) - np.asarray(tau34_unloaded, float)) / np.asarray(
        denominator, float
    )
