"""The log schema: one place that names every channel, its unit and its plausible range.

Version 1. The twin writes it, the estimators read it, the UDP packets carry its sensor
channels in this order, and a user's own logs must follow it.

Conventions (the full list is in ``docs/conventions.md``):

* Axes follow ISO 8855: x forward, y left, z up, right-handed.
* ``pitch`` is the chassis pitch from the chassis IMU, ISO 8855 sign: **positive nose-down**
  [rad]. ``roll`` is positive when the left side rises (right side down) [rad].
* ``axle_roll`` is the front-axle roll from the front-axle IMU, same sign as ``roll`` [rad].
* ``arm_angle`` is the raw reading of the arm angle sensor and ``implement_angle`` that of the
  implement angle sensor [rad]; the machine file gives each sensor's zero offset and sign, and
  :mod:`loadtwin.kinematics` converts them to the model's joint angles.
* Pressures are absolute-free gauge pressures [Pa] of the cap (piston) and rod chambers.
"""

from __future__ import annotations

from dataclasses import dataclass

SCHEMA_VERSION = 1
"""Integer version of the log schema; bumped on any incompatible change."""


@dataclass(frozen=True)
class Channel:
    """One log column.

    Attributes:
        name: Column name.
        unit: SI unit, as text.
        lo: Lowest plausible value (inclusive) in ``unit``; outside it a sample is flagged.
        hi: Highest plausible value (inclusive) in ``unit``.
        doc: One-line meaning.
    """

    name: str
    unit: str
    lo: float
    hi: float
    doc: str


BAR = 1.0e5  # [Pa] one bar

SENSOR_CHANNELS: tuple[Channel, ...] = (
    Channel("pitch", "rad", -0.8, 0.8, "chassis pitch, ISO 8855 (positive nose-down)"),
    Channel("roll", "rad", -0.8, 0.8, "chassis roll, ISO 8855 (positive left side up)"),
    Channel("axle_roll", "rad", -0.8, 0.8, "front-axle roll, ISO 8855"),
    Channel("acc_x", "m/s^2", -80.0, 80.0, "chassis IMU specific force, x"),
    Channel("acc_y", "m/s^2", -80.0, 80.0, "chassis IMU specific force, y"),
    Channel("acc_z", "m/s^2", -80.0, 80.0, "chassis IMU specific force, z"),
    Channel("gyro_x", "rad/s", -10.0, 10.0, "chassis IMU angular rate, x"),
    Channel("gyro_y", "rad/s", -10.0, 10.0, "chassis IMU angular rate, y"),
    Channel("gyro_z", "rad/s", -10.0, 10.0, "chassis IMU angular rate, z"),
    Channel("arm_angle", "rad", -3.2, 3.2, "arm angle sensor reading"),
    Channel("implement_angle", "rad", -3.2, 3.2, "implement angle sensor reading"),
    Channel("p_arm_cap", "Pa", -5.0 * BAR, 450.0 * BAR, "arm cylinder cap-side pressure"),
    Channel("p_arm_rod", "Pa", -5.0 * BAR, 450.0 * BAR, "arm cylinder rod-side pressure"),
    Channel("p_imp_cap", "Pa", -5.0 * BAR, 450.0 * BAR, "implement cylinder cap-side pressure"),
    Channel("p_imp_rod", "Pa", -5.0 * BAR, 450.0 * BAR, "implement cylinder rod-side pressure"),
)
"""Sensor channels, in packet order. ``t`` [s] comes first in every log and packet."""

SENSOR_NAMES: tuple[str, ...] = tuple(c.name for c in SENSOR_CHANNELS)
CHANNELS_BY_NAME: dict[str, Channel] = {c.name: c for c in SENSOR_CHANNELS}
PRESSURE_NAMES: tuple[str, ...] = ("p_arm_cap", "p_arm_rod", "p_imp_cap", "p_imp_rod")
REQUIRED_COLUMNS: tuple[str, ...] = ("t", *SENSOR_NAMES)

TRUTH_CHANNELS: tuple[Channel, ...] = (
    Channel("true_payload_mass", "kg", 0.0, 1.0e5, "payload mass in the twin"),
    Channel("true_theta2", "rad", -3.2, 3.2, "model pitch angle θ2 (nose-up +)"),
    Channel("true_theta3", "rad", -6.3, 6.3, "model arm angle θ3 relative to link 2"),
    Channel("true_theta4", "rad", -6.3, 6.3, "model implement angle θ4 relative to the arm"),
    Channel("true_pitch", "rad", -0.8, 0.8, "true chassis pitch, ISO 8855"),
    Channel("true_roll", "rad", -0.8, 0.8, "true chassis roll, ISO 8855"),
    Channel("true_f_arm", "N", -1e7, 1e7, "arm cylinder rod force (pushing +)"),
    Channel("true_f_imp", "N", -1e7, 1e7, "implement cylinder rod force (pushing +)"),
    Channel("true_tau_arm", "N*m", -1e7, 1e7, "ideal arm joint torque, no damping/friction"),
    Channel("true_tau_imp", "N*m", -1e7, 1e7, "ideal implement joint torque"),
    Channel("true_cog_x", "m", -50, 50, "whole-vehicle COG, world x"),
    Channel("true_cog_y", "m", -50, 50, "whole-vehicle COG, world y"),
    Channel("true_cog_z", "m", -50, 50, "whole-vehicle COG, world z"),
    Channel("true_fz_fl", "N", 0, 1e7, "vertical load, front-left wheel"),
    Channel("true_fz_fr", "N", 0, 1e7, "vertical load, front-right wheel"),
    Channel("true_fz_rl", "N", 0, 1e7, "vertical load, rear-left wheel"),
    Channel("true_fz_rr", "N", 0, 1e7, "vertical load, rear-right wheel"),
    Channel("true_chassis_x", "m", -1e3, 1e3, "chassis frame origin, world x"),
    Channel("true_chassis_y", "m", -1e3, 1e3, "chassis frame origin, world y"),
    Channel("true_chassis_z", "m", -1e3, 1e3, "chassis frame origin, world z"),
)
"""Ground-truth channels written by the twin (all from MuJoCo's own state)."""

TRUTH_NAMES: tuple[str, ...] = tuple(c.name for c in TRUTH_CHANNELS)

METADATA_KEYS = ("loadtwin_schema", "machine_name", "machine_hash")
"""Metadata every log carries (more keys, e.g. scenario, seed, perturbation, are allowed)."""
