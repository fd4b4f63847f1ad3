"""Measured angles ↔ the 3R model's joint angles (conventions in ``docs/conventions.md``).

* ``θ2 = β − pitch``: link 2 (pitch joint → arm pivot) above the horizontal; ``pitch`` is ISO 8855
  (positive nose-down), β the link's angle in the chassis frame.
* ``φ = sign_arm·(arm_angle − zero_arm)``: the arm chord's angle above the chassis x axis;
  ``θ3 = φ − β``.
* ``θ4 = sign_imp·(implement_angle − zero_imp)``: implement relative to the arm chord.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loadtwin.machine import Machine

F64 = NDArray[np.float64]


def arm_phi_from_reading(machine: Machine, arm_angle: ArrayLike) -> F64:
    """Arm chord angle relative to the chassis x axis φ [rad] from the arm sensor reading [rad]."""
    s = machine.spec.sensors.arm_angle
    return s.sign * (np.asarray(arm_angle, dtype=float) - s.zero_offset)


def theta4_from_reading(machine: Machine, implement_angle: ArrayLike) -> F64:
    """Implement angle relative to the arm θ4 [rad] from the implement sensor reading [rad]."""
    s = machine.spec.sensors.implement_angle
    return s.sign * (np.asarray(implement_angle, dtype=float) - s.zero_offset)


def model_angles(
    machine: Machine, pitch: ArrayLike, arm_angle: ArrayLike, implement_angle: ArrayLike
) -> F64:
    """The 3R model's joint angles from the measured ones.

    Args:
        machine: The (nominal) machine.
        pitch: Chassis pitch, ISO 8855, positive nose-down [rad], shape (...).
        arm_angle: Arm sensor reading [rad], shape (...).
        implement_angle: Implement sensor reading [rad], shape (...).

    Returns:
        ``q = (θ2, θ3, θ4)`` [rad] along the last axis, shape (..., 3).
    """
    pitch = np.asarray(pitch, dtype=float)
    phi = arm_phi_from_reading(machine, arm_angle)
    th4 = theta4_from_reading(machine, implement_angle)
    th2 = machine.beta - pitch
    th2, phi, th4 = np.broadcast_arrays(th2, phi, th4)
    return np.stack([th2, phi - machine.beta, th4], axis=-1)


def sensor_angles(machine: Machine, q: ArrayLike) -> tuple[F64, F64, F64]:
    """Inverse of :func:`model_angles`: ``(pitch, arm_angle, implement_angle)`` [rad] from q."""
    q = np.asarray(q, dtype=float)
    sa = machine.spec.sensors.arm_angle
    si = machine.spec.sensors.implement_angle
    pitch = machine.beta - q[..., 0]
    phi = q[..., 1] + machine.beta
    return pitch, sa.sign * phi + sa.zero_offset, si.sign * q[..., 2] + si.zero_offset
