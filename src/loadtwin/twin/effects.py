"""Which physical and sensor effects the twin simulates (realistic by default; `ideal()` = 3R).

Every effect that makes the real machine differ from the estimators' planar 3R model
(Tuerlinckx 2025 eq. 6-13) can be switched off on its own, so that its cost to the payload
estimate can be measured (:mod:`loadtwin.studies.breakdown`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any


@dataclass(frozen=True)
class Effects:
    """Switches of the twin's effects. ``Effects()`` is the realistic twin.

    Attributes:
        damping: Viscous cylinder damping (the machine file's ``twin.damping`` = Table 1 C_HC).
        friction: Seal friction growing with chamber pressure (smooth Coulomb).
        line_loss: Pressure loss between chamber and sensor port (``line_loss·Q|Q|``).
        perturbation: The machine as built differs from the drawing (seeded, within tolerances).
        payload_offset: Payload COG at the load's own point (``payload_point``) with the
            inertia of a heap; off: a point mass at the implement's COG (eq. 13's assumption).
        sensor_noise: Noise, per-sensor offsets and quantization of the sensors.
        sensor_timing: Sensor rates below 1 kHz (camera 30 Hz, IMU 100 Hz) and latencies.
        tyre_compliance: The chassis on four compliant tyres with a free joint, oscillating front
            axle and suspension; off: the chassis pitches about the pitch joint only (a hinge at
            ``model.pitch_joint`` with a torsional spring standing for the front support).
        cylinder_mass: Cylinder barrels and rods carry weight; off: their gravity is cancelled
            (MuJoCo ``gravcomp``), their small inertia is kept for the closed loops' numerics.
    """

    damping: bool = True
    friction: bool = True
    line_loss: bool = True
    perturbation: bool = True
    payload_offset: bool = True
    sensor_noise: bool = True
    sensor_timing: bool = True
    tyre_compliance: bool = True
    cylinder_mass: bool = True

    @classmethod
    def ideal(cls) -> Effects:
        """The 3R model's assumptions: every effect off."""
        return cls(**{f.name: False for f in fields(cls)})

    def with_(self, **changes: bool) -> Effects:
        """A copy with some switches changed."""
        return replace(self, **changes)

    @property
    def is_ideal(self) -> bool:
        """True when every effect is off."""
        return not any(asdict(self).values())

    def to_dict(self) -> dict[str, Any]:
        """Plain data for the log metadata."""
        return asdict(self)


EFFECT_NAMES: tuple[str, ...] = tuple(f.name for f in fields(Effects))
