"""Loader kinematics: measured angles ↔ model angles, forward kinematics, cylinder loops.

Pure functions over NumPy arrays (vectorized over samples, cheap for one).
"""

from loadtwin.kinematics.angles import (
    arm_phi_from_reading,
    model_angles,
    sensor_angles,
    theta4_from_reading,
)
from loadtwin.kinematics.cylinders import (
    CylinderGeometry,
    cylinder_angle,
    cylinder_geometry,
    cylinder_jacobian,
    cylinder_length,
    cylinder_velocity,
)
from loadtwin.kinematics.forward import chain_points, loader_points, polar, rot2, to_chassis_3d

__all__ = [
    "CylinderGeometry",
    "arm_phi_from_reading",
    "chain_points",
    "cylinder_angle",
    "cylinder_geometry",
    "cylinder_jacobian",
    "cylinder_length",
    "cylinder_velocity",
    "loader_points",
    "model_angles",
    "polar",
    "rot2",
    "sensor_angles",
    "theta4_from_reading",
    "to_chassis_3d",
]
