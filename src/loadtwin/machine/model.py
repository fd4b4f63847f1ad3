"""The machine description: frozen, validated pydantic models.

Every field is SI (m, kg, kg·m², rad, s, N/m, N·s/m, Pa, m³/s). Points are in the chassis frame
(ISO 8855, origin on the ground midway between the rear tyre contacts in the drawing pose), or
in a loader body's own frame where the field says so; see ``docs/conventions.md`` and
``docs/machine-file.md``. Unknown keys are rejected (a typo is an error, not a silent default).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

MAX_MAGNITUDE = 1e15
"""Largest magnitude of any number in a machine file (above every SI quantity of a tractor:
stiffness [N/m], pressure [Pa] and line loss [Pa·s/m³] included); 1e300 is a typo."""

Pos = Annotated[float, Field(gt=0.0, le=MAX_MAGNITUDE, allow_inf_nan=False, strict=True)]
NonNeg = Annotated[float, Field(ge=0.0, le=MAX_MAGNITUDE, allow_inf_nan=False, strict=True)]
Real = Annotated[
    float, Field(ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE, allow_inf_nan=False, strict=True)
]
Vec2 = tuple[Real, Real]
Vec3 = tuple[Real, Real, Real]
Inertia3 = tuple[NonNeg, NonNeg, NonNeg]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Chassis(_Model):
    """The tractor body (everything but the front axle and the loader).

    mass [kg]; cog [m] chassis frame; inertia: principal moments (Ixx, Iyy, Izz) about the
    COG [kg·m²].
    """

    mass: Pos
    cog: Vec3
    inertia: Inertia3


class Wheel(_Model):
    """One wheel. center [m] chassis frame (drawing pose); radius: static loaded radius [m]
    (centre height above ground under the drawing load); width [m]; stiffness: radial tyre
    stiffness [N/m] (the stability's compliance and the twin; the tyre's damping is a twin
    setting, ``twin.damping``). The wheel's mass is part of the chassis (rear) or front-axle
    (front) mass; the twin splits it off for its wheel bodies.

    Optional, for the stability's compliance (:mod:`loadtwin.stability.compliance`):
    longitudinal_stiffness, lateral_stiffness [N/m]: the tyre's contact-patch stiffness along
    the wheel's x and y, with which the standing machine's tyres carry the slope's downhill
    force (a braked wheel along x; a free-rolling one carries no longitudinal force: leave it
    out). Unset on every wheel: the contacts are taken as fixed under the chassis."""

    center: Vec3
    radius: Pos
    width: Pos
    stiffness: Pos
    longitudinal_stiffness: Pos | None = None
    lateral_stiffness: Pos | None = None


class Wheels(_Model):
    """The four wheels: fl, fr, rl, rr (y is left, so fl and rl have y > 0)."""

    fl: Wheel
    fr: Wheel
    rl: Wheel
    rr: Wheel

    @model_validator(mode="after")
    def _left_is_left(self) -> Wheels:
        if not (self.fl.center[1] > self.fr.center[1] and self.rl.center[1] > self.rr.center[1]):
            raise ValueError("left wheels (fl, rl) must have larger y than right ones (ISO 8855)")
        if not (self.fl.center[0] > self.rl.center[0] and self.fr.center[0] > self.rr.center[0]):
            raise ValueError("front wheels must have larger x than rear wheels")
        return self


class FrontAxle(_Model):
    """The front axle carrying the front wheels: oscillating (pinned to the chassis about x) or
    rigid (bolted to it).

    type: ``"oscillating"`` (default) or ``"rigid"``; mass [kg] (axle, hubs and front wheels);
    cog [m] chassis frame; inertia (Ixx, Iyy, Izz) [kg·m²] about its COG; pivot [m] chassis
    frame: the oscillation axis (parallel to x) passes through it (rigid: only the axle's
    reference point, default the midpoint of the front wheel centres); roll_stop [rad]
    oscillation limit each side (oscillating only: required there, refused for a rigid axle).
    An optional vertical suspension between chassis and axle (TerraGlide-type):
    suspension_stiffness [N/m] and suspension_travel [m] each way from the drawing pose, both
    or neither (neither: no suspension; its damping is a twin setting, ``twin.damping``).
    """

    type: Literal["oscillating", "rigid"] = "oscillating"
    mass: Pos
    cog: Vec3
    inertia: Inertia3
    pivot: Vec3
    roll_stop: Annotated[float, Field(gt=0.0, lt=math.pi / 4)] | None = None
    suspension_stiffness: Pos | None = None
    suspension_travel: Pos | None = None

    @property
    def rigid(self) -> bool:
        """True for a rigid axle (no oscillation joint)."""
        return self.type == "rigid"

    @property
    def suspended(self) -> bool:
        """True if the axle has a vertical suspension."""
        return self.suspension_stiffness is not None

    @model_validator(mode="after")
    def _kind(self) -> FrontAxle:
        if self.type == "oscillating" and self.roll_stop is None:
            raise ValueError("roll_stop: required for an oscillating front axle")
        if self.type == "rigid" and self.roll_stop is not None:
            raise ValueError("roll_stop: a rigid front axle has no oscillation stop")
        if (self.suspension_stiffness is None) != (self.suspension_travel is None):
            raise ValueError(
                "suspension_travel: give suspension_stiffness and suspension_travel together "
                "(or neither: no suspension)"
            )
        return self


class Ballast(_Model):
    """A ballast mass rigidly fixed to the chassis: mass [kg], cog [m] chassis frame."""

    name: str
    mass: Pos
    cog: Vec3


class Body(_Model):
    """A loader body in the loader plane.

    mass [kg]; r [m] and alpha [rad]: polar COG in the body frame (papers' r, α); inertia
    [kg·m²]: moment about the COG, about the lateral axis (the papers' I).
    """

    mass: Pos
    r: NonNeg
    alpha: Real
    inertia: NonNeg


class Arm(Body):
    """The loader arm (boom). length [m]: the chord a3 from the arm pivot to the implement
    pivot; the arm frame has its origin at the arm pivot and x along the chord."""

    length: Pos


class Implement(Body):
    """The implement (bucket, forks). Its frame has origin at the implement pivot and x along
    its reference line (bucket floor towards the edge). payload_point [m] (x, z) in the
    implement frame: where a typical load's COG sits (used for the allowable weight);
    width [m] across the machine (display and twin geometry only)."""

    payload_point: Vec2
    width: Pos = 2.2
    kind: Literal["bucket", "pallet-forks"] = "bucket"


class Cylinder(_Model):
    """A double-acting hydraulic cylinder between two pins in the loader plane.

    barrel: barrel pin (x, z) [m] in the parent frame (chassis for the arm cylinder, arm frame
    for the implement cylinder); rod: rod pin (x, z) [m] in the child frame (arm frame for the
    arm cylinder, implement frame for the implement cylinder); bore D [m] and rod_diameter d
    [m] (eq. 3-4); l_min, l_max [m] pin-to-pin length closed and fully open; count: identical
    cylinders acting in parallel (both sides of the loader); mass_barrel, mass_rod [kg] each.
    (Its viscous damping C_HC, eq. 15, is a twin setting: ``twin.damping``; an estimator
    identifies its own.)
    """

    barrel: Vec2
    rod: Vec2
    bore: Pos
    rod_diameter: Pos
    l_min: Pos
    l_max: Pos
    count: Annotated[int, Field(ge=1, le=4)] = 1
    mass_barrel: NonNeg = 0.0
    mass_rod: NonNeg = 0.0

    @model_validator(mode="after")
    def _sizes(self) -> Cylinder:
        if self.rod_diameter >= self.bore:
            raise ValueError("rod_diameter: must be smaller than bore")
        if self.l_max <= self.l_min:
            raise ValueError("l_max: must be larger than l_min")
        return self


class Loader(_Model):
    """The front loader: arm pivot (x, z) [m] in the chassis frame, the bodies, the cylinders;
    rated_payload [kg]: the loader's rated capacity, the full scale that every "percentage of
    full scale" refers to."""

    arm_pivot: Vec2
    rated_payload: Pos
    arm: Arm
    implement: Implement
    arm_cylinder: Cylinder
    implement_cylinder: Cylinder
    linkage: Literal["direct"] = "direct"


class AngleSensor(_Model):
    """An angle sensor: reading = sign·angle + zero_offset [rad]; rate [Hz]; latency [s]
    (its noise is a twin setting: ``twin.sensors``)."""

    zero_offset: Real = 0.0
    sign: Literal[-1, 1] = 1
    rate: Pos
    latency: NonNeg


class PressureSensors(_Model):
    """The four pressure transducers: rate [Hz]; latency [s]; span [Pa] full scale (noise,
    zero offsets and quantization are twin settings: ``twin.sensors.pressure``)."""

    rate: Pos
    latency: NonNeg
    span: Pos


class Imu(_Model):
    """An IMU: position [m] chassis frame (or on the front axle for the axle IMU); rate [Hz];
    latency [s] (its noise is a twin setting: ``twin.sensors``)."""

    position: Vec3
    rate: Pos
    latency: NonNeg


class Sensors(_Model):
    """Sensors and the pressure correction factors (paper's η_P, eq. 5; default 1)."""

    arm_angle: AngleSensor
    implement_angle: AngleSensor
    pressure: PressureSensors
    imu_chassis: Imu
    imu_axle: Imu
    eta_arm: Annotated[float, Field(gt=0.0, le=2.0)] = 1.0
    eta_implement: Annotated[float, Field(gt=0.0, le=2.0)] = 1.0


class ModelSettings(_Model):
    """The estimators' planar model: pitch_joint (x, z) [m] in the chassis frame, the point
    the 3R chain's first joint turns about (its distance to the arm pivot is the papers' a2);
    gravity [m/s²]."""

    pitch_joint: Vec2
    gravity: Pos = 9.81


class Tolerances(_Model):
    """How far the machine as built may differ from this drawing (used by the twin's seeded
    perturbation): mass [fraction, 1 sigma], cog [m, 1 sigma], pivot [m, 1 sigma], inertia
    [fraction, 1 sigma]."""

    mass: NonNeg = 0.03
    cog: NonNeg = 0.02
    pivot: NonNeg = 0.003
    inertia: NonNeg = 0.10


# --- the twin's realism settings (``[twin]``: outside the machine's identity) ---------------


class Hydraulics(_Model):
    """The hydraulic supply, valve and lines, as the twin simulates them (``twin.hydraulics``).

    supply_pressure [Pa] (load-sensing pump margin above the load is not modelled: the valve
    sees this pressure); relief_pressure [Pa]; tank_pressure [Pa]; max_flow [m³/s] per
    function at full lever; bulk_modulus [Pa] effective (oil and hoses); dead_volume [m³] each
    chamber's hose and fitting volume; line_loss [Pa/(m³/s)²]: pressure drop between chamber and
    sensor port per flow squared; seal_friction [N] Coulomb seal friction at zero pressure and
    seal_friction_per_pa [N/Pa] its growth with the mean chamber pressure. Defaults: the
    reference machine's (a 6 t tractor's load-sensing hydraulics; the losses as fitted to the
    papers, :mod:`loadtwin.studies.reproduce.fit`).
    """

    supply_pressure: Pos = 2.0e7
    relief_pressure: Pos = 2.3e7
    tank_pressure: NonNeg = 2.0e5
    max_flow: Pos = 2.0e-3
    bulk_modulus: Pos = 1.0e9
    dead_volume: Pos = 1.0e-3
    line_loss: NonNeg = 1.25e10
    seal_friction: NonNeg = 1095.0
    seal_friction_per_pa: NonNeg = 3.65e-4

    @model_validator(mode="after")
    def _order(self) -> Hydraulics:
        if self.relief_pressure < self.supply_pressure:
            raise ValueError("relief_pressure: must be at least supply_pressure")
        return self


class TwinDamping(_Model):
    """Viscous damping the twin simulates [N·s/m] (``twin.damping``): arm_cylinder and
    implement_cylinder, the coefficient C_HC of each whole function (eq. 15, Table 1); the
    radial tyre damping fl, fr, rl, rr; the front suspension's (used only if the machine has
    one). Defaults: the reference machine's (C_HC as fitted to the papers: 0)."""

    arm_cylinder: NonNeg = 0.0
    implement_cylinder: NonNeg = 0.0
    fl: NonNeg = 2.5e3
    fr: NonNeg = 2.5e3
    rl: NonNeg = 3.0e3
    rr: NonNeg = 3.0e3
    suspension: NonNeg = 3.0e4


class AngleNoise(_Model):
    """An angle sensor in the twin: noise [rad] (1σ)."""

    noise: NonNeg = 0.003


class PressureNoise(_Model):
    """The pressure transducers in the twin: noise [Pa] (1σ); offset_max: bound of the
    per-sensor zero offset [Pa]; resolution: quantization step [Pa]."""

    noise: NonNeg = 2.0e4
    offset_max: NonNeg = 1.0e5
    resolution: NonNeg = 9.77e3


class ImuNoise(_Model):
    """An IMU in the twin (1σ of the fused outputs): angle_noise [rad]; acc_noise [m/s²];
    gyro_noise [rad/s]."""

    angle_noise: NonNeg = 0.002
    acc_noise: NonNeg = 0.015
    gyro_noise: NonNeg = 0.004


class TwinSensors(_Model):
    """What the twin adds to the true values of each sensor (``twin.sensors``)."""

    arm_angle: AngleNoise = AngleNoise()
    implement_angle: AngleNoise = AngleNoise(noise=0.004)
    pressure: PressureNoise = PressureNoise()
    imu_chassis: ImuNoise = ImuNoise()
    imu_axle: ImuNoise = ImuNoise()


class TwinTyre(_Model):
    """The twin's tyre on one axle (``twin.tyres.front`` / ``rear``), from its size class, not
    from the stability model's linear ``wheels.*.stiffness``.

    free_radius: unloaded radius [m] (half the overall diameter the size designation gives);
    load_rated [N] and deflection_rated [m]: one point of the radial load-deflection curve;
    exponent: its progression, F = load_rated·(δ/deflection_rated)^exponent for a deflection
    δ ≥ 0 (1: linear; no pull below 0); longitudinal_stiffness and lateral_stiffness [N/m]:
    the contact patch's compliance along the wheel's x and y (linear); tangential_damping
    [N·s/m] on both (about critical for the wheel body on its lateral spring: lighter damping let
    the wheel's tangential mode drive the loader's hydraulic coupling unstable on a 10° slope,
    measured). The rest state is not solved: the twin settles on these tyres
    (``settle_time``)."""

    free_radius: Pos
    load_rated: Pos
    deflection_rated: Pos
    exponent: Annotated[float, Field(ge=1.0, le=3.0, strict=True)] = 1.3
    longitudinal_stiffness: Pos
    lateral_stiffness: Pos
    tangential_damping: NonNeg = 1.5e4


class TwinTyres(_Model):
    """The twin's tyres (``[twin.tyres]``). model: ``"linear"`` (default, the first twin's: the
    radial springs ``wheels.*.stiffness`` of the stability model, their rest positions set so
    that the drawing pose is the equilibrium, no tangential compliance) or ``"progressive"``
    (:class:`TwinTyre` per axle, the rest found by settling for ``settle_time`` [s],
    :mod:`loadtwin.twin.tyres`; opt-in, ``--twin tyres``: not yet the default, docs/twin.md
    says why). The other defaults: the reference machine's (rear 650/65R38, front 540/65R28
    classes)."""

    model: Literal["progressive", "linear"] = "linear"
    front: TwinTyre = TwinTyre(
        free_radius=0.715,
        load_rated=2.65e4,
        deflection_rated=0.070,
        longitudinal_stiffness=3.0e5,
        lateral_stiffness=1.5e5,
        tangential_damping=1.0e4,
    )
    rear: TwinTyre = TwinTyre(
        free_radius=0.925,
        load_rated=4.05e4,
        deflection_rated=0.085,
        longitudinal_stiffness=4.0e5,
        lateral_stiffness=2.0e5,
        tangential_damping=1.5e4,
    )
    settle_time: Annotated[float, Field(gt=0.0, le=30.0, strict=True)] = 2.0


class TwinStress(_Model):
    """The harsh twin's losses (``twin.stress``, used by ``--twin stress``): the five loss
    settings of ``twin.damping`` and ``twin.hydraulics`` that replace the fitted ones. The
    built-in machines carry the first twin's (Table 1's C_HC as physical damping, 5 bar line
    loss at full flow, the drawing's seal friction), and its tyres (``tyres``, default
    ``"linear"``: the first twin's, :class:`TwinTyres`)."""

    arm_cylinder: NonNeg
    implement_cylinder: NonNeg
    line_loss: NonNeg
    seal_friction: NonNeg
    seal_friction_per_pa: NonNeg
    tyres: Literal["progressive", "linear"] = "linear"


class TwinSettings(_Model):
    """The twin's realism settings (``[twin]``): hydraulics, damping, sensor noise, the
    tolerances of the machine as built. Read by the simulator only; not part of the machine's
    identity (editing them keeps every calibration valid). Every field has a default (the
    reference machine's values), so a machine file may leave ``[twin]`` out."""

    hydraulics: Hydraulics = Hydraulics()
    damping: TwinDamping = TwinDamping()
    sensors: TwinSensors = TwinSensors()
    tolerances: Tolerances = Tolerances()
    tyres: TwinTyres = TwinTyres()
    stress: TwinStress | None = None


class MachineSpec(_Model):
    """The whole machine file: the description of the machine (its identity) and ``twin``."""

    name: str
    description: str = ""
    chassis: Chassis
    front_axle: FrontAxle
    wheels: Wheels
    ballast: tuple[Ballast, ...] = ()
    loader: Loader
    sensors: Sensors
    model: ModelSettings
    twin: TwinSettings = TwinSettings()

    @model_validator(mode="before")
    @classmethod
    def _rigid_axle_defaults(cls, data: Any) -> Any:
        """A rigid axle without ``pivot``: the midpoint of the front wheel centres; without
        ``sensors.imu_axle`` (an axle that rolls with the chassis needs none): the chassis
        IMU's rate and latency at that point (the twin's ``axle_roll`` channel is then the
        chassis roll)."""
        if not isinstance(data, dict):
            return data
        fa, w = data.get("front_axle"), data.get("wheels")
        if not (isinstance(fa, dict) and fa.get("type") == "rigid"):
            return data
        if "pivot" not in fa:
            try:
                fl, fr = w["fl"]["center"], w["fr"]["center"]  # type: ignore[index]
                mid = [0.5 * (float(a) + float(b)) for a, b in zip(fl, fr, strict=True)]
            except (KeyError, TypeError, ValueError):
                return data  # the wheels' own errors are reported
            fa = {**fa, "pivot": mid}
            data = {**data, "front_axle": fa}
        sen = data.get("sensors")
        if (
            isinstance(sen, dict)
            and "imu_axle" not in sen
            and isinstance(sen.get("imu_chassis"), dict)
        ):
            ic = sen["imu_chassis"]
            imu = {k: ic[k] for k in ("rate", "latency") if k in ic}
            data = {**data, "sensors": {**sen, "imu_axle": {**imu, "position": fa["pivot"]}}}
        return data
