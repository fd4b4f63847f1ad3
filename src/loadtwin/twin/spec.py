"""Building blocks of the twin's :class:`mujoco.MjSpec` models (laid out in
:mod:`loadtwin.twin.mjcf`): the compiler and option settings, bodies with explicit inertials,
joints, visual geoms, sites and the recorded sensors.

Every element is added through the MjSpec API, in the order the compiled model numbers it
(bodies depth first). Only the tyres and the ground collide (explicit contact pairs); every
other geom is visual (``contype = conaffinity = 0``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from loadtwin.machine import Machine
    from loadtwin.twin.effects import Effects

F64 = NDArray[np.float64]
Vec = Sequence[float] | NDArray[Any]
"""A 3-vector (or n-vector) of floats: a sequence or an array."""
WHEELS = ("fl", "fr", "rl", "rr")
EQ_SOLREF = (0.002, 1.0)
EQ_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
CONTACT_SOLREF = (0.03, 1.0)
CONTACT_SOLIMP = (0.5, 0.99, 0.002, 0.5, 2.0)
FRICTION = 1.0
HINGE, SLIDE = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE
CAPSULE, BOX = mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX
SPHERE, PLANE = mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_PLANE
LIMITED = mujoco.mjtLimited.mjLIMITED_TRUE

SENSORS: tuple[tuple[str, str, str, str, str], ...] = (
    ("ACCELEROMETER", "imu_acc", "SITE", "imu_chassis", ""),
    ("GYRO", "imu_gyro", "SITE", "imu_chassis", ""),
    ("FRAMEXAXIS", "chassis_xaxis", "XBODY", "chassis", ""),
    ("FRAMEYAXIS", "chassis_yaxis", "XBODY", "chassis", ""),
    ("FRAMEZAXIS", "chassis_zaxis", "XBODY", "chassis", ""),
    ("FRAMEYAXIS", "axle_yaxis", "XBODY", "axle", ""),
    ("FRAMEZAXIS", "axle_zaxis", "XBODY", "axle", ""),
    ("FRAMEPOS", "chassis_pos", "XBODY", "chassis", ""),
    ("JOINTPOS", "q_arm", "JOINT", "arm", ""),
    ("JOINTPOS", "q_implement", "JOINT", "implement", ""),
    ("SUBTREECOM", "com", "BODY", "world", ""),
    ("FRAMEPOS", "arm_pin_rod", "SITE", "arm_cyl_pin_rod", ""),
    ("FRAMEPOS", "arm_pin_arm", "SITE", "arm_cyl_pin_arm", ""),
    ("FRAMEPOS", "imp_pin_rod", "SITE", "imp_cyl_pin_rod", ""),
    ("FRAMEPOS", "imp_pin_imp", "SITE", "imp_cyl_pin_imp", ""),
    ("JOINTLIMITFRC", "arm_rod_limit", "JOINT", "arm_cyl_rod", ""),
    ("JOINTLIMITFRC", "imp_rod_limit", "JOINT", "imp_cyl_rod", ""),
    *(("CONTACT", f"contact_{n}", "GEOM", "ground", f"tyre_{n}") for n in WHEELS),
)
"""What the run loop records each step in one copy of ``sensordata`` (all at the step's state
``q_k, v_k, a_k``), as (sensor type, name, object type, object, second geom of a contact
sensor): the IMU; the chassis and axle frame axes (``xmat``: attitude); the chassis origin;
the loader joint angles; the whole-model COM (``subtree_com`` of the world body); the four pin
sites of the two cylinder loops (loop error = ``efc_pos`` of the connects); the rod slide limit
forces; the four tyre-ground contact forces (the first contact's force, contact frame: normal
first)."""

CONTACT_FORCE = 2
"""``intprm[0]`` of a contact sensor: which data (the XML ``data="force"``)."""
CONTACT_NETFORCE = 3
"""``intprm[1]`` of a contact sensor: how contacts are combined (the XML
``reduce="netforce"``)."""


FRONT_WHEELS = ("braked", "free")
"""``InitialState.front_wheels``: braked (no spin joint, the default) or free-rolling."""


@dataclass(frozen=True)
class InitialState:
    """The state a run starts from (the drawing pose of the chassis).

    Attributes:
        arm_phi: Arm chord angle relative to the chassis x axis φ [rad].
        theta4: Implement angle relative to the arm θ4 [rad].
        payload_mass: [kg].
        payload_point: Payload COG (x, z) [m] in the implement frame.
        payload_inertia: Principal moments (Ixx, Iyy, Izz) [kg·m²] about its COG, per kg.
        slope_pitch: Ground slope [rad], ISO sign (positive: the machine faces downhill).
        slope_roll: Ground slope [rad], ISO sign (positive: left side up).
        front_wheels: ``"braked"`` (no spin joint) or ``"free"`` (a free hinge about each front
            wheel's axle: the front wheels roll).
        drive: The machine drives (:mod:`loadtwin.twin.drive`): every wheel spins on a hinge
            with a drive torque and a brake, the front wheels steer.
        rut: ``(wheel, start [m], depth [m])`` of a rut under a front wheel's track, or None.
    """

    arm_phi: float
    theta4: float
    payload_mass: float
    payload_point: tuple[float, float]
    payload_inertia: tuple[float, float, float]
    slope_pitch: float = 0.0
    slope_roll: float = 0.0
    front_wheels: str = "braked"
    drive: bool = False
    rut: tuple[str, float, float] | None = None


@dataclass
class TwinModel:
    """A compiled main model and companion, with the indices the run loop needs."""

    spec: mujoco.MjSpec
    model: mujoco.MjModel
    companion_spec: mujoco.MjSpec
    companion: mujoco.MjModel
    machine: Machine
    effects: Effects
    initial: InitialState
    slope_rot: F64
    dt: float
    gravity: float
    ids: dict[str, int] = field(default_factory=dict)
    qadr: dict[str, int] = field(default_factory=dict)
    dadr: dict[str, int] = field(default_factory=dict)
    sensors: dict[str, tuple[int, int]] = field(default_factory=dict)
    """Sensor name → (address in ``sensordata``, dimension)."""
    static: dict[str, Any] = field(default_factory=dict)
    tyres: Any = None
    """The progressive tyres' radial law (:class:`loadtwin.twin.tyres.TyreLaw`), or None for
    the linear tyres (MuJoCo joint springs) and the ideal mode."""

    @property
    def xml(self) -> str:
        """The main model as MJCF (for inspection)."""
        xml: str = self.spec.to_xml()
        return xml

    def new_data(self) -> mujoco.MjData:
        """MjData at the initial configuration (qpos0)."""
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)
        return d


def heap_inertia(width: float) -> tuple[float, float, float]:
    """Principal moments per kg of a heap in a bucket: a 0.6 × 0.9·width × 0.4 m box."""
    a, b, c = 0.6, 0.9 * width, 0.4
    return ((b * b + c * c) / 12.0, (a * a + c * c) / 12.0, (a * a + b * b) / 12.0)


def quat_y(angle: float) -> list[float]:
    """Quaternion of a rotation by ``angle`` about −y (the loader's positive sense)."""
    return [math.cos(angle / 2.0), 0.0, -math.sin(angle / 2.0), 0.0]


def quat_from_matrix(R: F64) -> list[float]:
    """Unit quaternion of a rotation matrix."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, dtype=float).reshape(9))
    return q.tolist()


def floats(v: Any) -> list[float]:
    """Floats, as the compiled model reads them."""
    return [float(x) for x in np.asarray(v, dtype=float).ravel()]


def new_spec(name: str, dt: float, g: float) -> mujoco.MjSpec:
    """An empty spec: radians, explicit inertias, automatic limits, Euler at ``dt`` [s]."""
    spec = mujoco.MjSpec()
    spec.modelname = name
    c = spec.compiler
    c.degree = False
    c.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    c.autolimits = True
    c.balanceinertia = True
    o = spec.option
    o.timestep = float(dt)
    o.gravity = [0.0, 0.0, -float(g)]
    o.integrator = mujoco.mjtIntegrator.mjINT_EULER
    return spec


def body(
    parent: mujoco.MjsBody,
    name: str,
    pos: Vec | None = None,
    quat: Vec | None = None,
    *,
    ipos: Vec = (0.0, 0.0, 0.0),
    mass: float,
    inertia: Vec | None = None,
    fullinertia: Vec | None = None,
    gravcomp: float = 0.0,
) -> mujoco.MjsBody:
    """A child body with an explicit inertial (principal ``inertia`` or 6-vector
    ``fullinertia`` = Ixx, Iyy, Izz, Ixy, Ixz, Iyz) [kg, m, kg·m²]."""
    b = parent.add_body(name=name)
    if pos is not None:
        b.pos = floats(pos)
    if quat is not None:
        b.quat = floats(quat)
    b.explicitinertial = True
    b.ipos = floats(ipos)
    b.mass = float(mass)
    if fullinertia is not None:
        b.fullinertia = floats(fullinertia)
    else:
        b.inertia = floats(inertia)
    b.gravcomp = float(gravcomp)
    return b


def joint(
    b: mujoco.MjsBody,
    name: str,
    kind: mujoco.mjtJoint,
    axis: Vec,
    *,
    pos: Vec | None = None,
    ref: float | None = None,
    range_: Vec | None = None,
    stiffness: float | None = None,
    damping: float | None = None,
) -> mujoco.MjsJoint:
    """A hinge or slide joint (``range_``: limited)."""
    j = b.add_joint(name=name, type=kind)
    j.axis = floats(axis)
    if pos is not None:
        j.pos = floats(pos)
    if ref is not None:
        j.ref = float(ref)
    if range_ is not None:
        j.range = floats(range_)
        j.limited = LIMITED
    if stiffness is not None:
        j.stiffness[0] = float(stiffness)
    if damping is not None:
        j.damping[0] = float(damping)
    return j


def visual(
    b: mujoco.MjsBody,
    kind: mujoco.mjtGeom,
    rgba: Vec,
    *,
    size: Vec,
    pos: Vec | None = None,
    fromto: Vec | None = None,
) -> mujoco.MjsGeom:
    """A geom that does not collide."""
    g = b.add_geom(type=kind)
    if pos is not None:
        g.pos = floats(pos)
    if fromto is not None:
        g.fromto = floats(fromto)
    for i, v in enumerate(size):
        g.size[i] = float(v)
    g.rgba = floats(rgba)
    g.contype = 0
    g.conaffinity = 0
    return g


def ground_geom(
    spec: mujoco.MjSpec, name: str, kind: mujoco.mjtGeom, quat: Vec, rgba: Vec
) -> mujoco.MjsGeom:
    """A world geom the tyres touch (explicit pairs): the tyre-ground friction and contact
    softness (:data:`FRICTION`, :data:`CONTACT_SOLREF`, :data:`CONTACT_SOLIMP`)."""
    g = spec.worldbody.add_geom(name=name, type=kind)
    g.quat = floats(quat)
    g.contype, g.conaffinity = 1, 0
    g.rgba = floats(rgba)
    g.friction = [FRICTION, 0.005, 0.0001]
    g.solref = floats(CONTACT_SOLREF)
    g.solimp = floats(CONTACT_SOLIMP)
    return g


def site(b: mujoco.MjsBody, name: str, size: float, pos: Vec | None = None) -> None:
    """A site (a sphere of radius ``size`` [m])."""
    s = b.add_site(name=name)
    if pos is not None:
        s.pos = floats(pos)
    s.size[0] = float(size)


def add_sensors(spec: mujoco.MjSpec, grounds: dict[str, str] | None = None) -> None:
    """The sensors of :data:`SENSORS`; ``grounds``: the geom each tyre touches where it is not
    ``ground`` (a rut's lane, :mod:`loadtwin.twin.drive`)."""
    alt = {f"tyre_{n}": g for n, g in (grounds or {}).items() if g != "ground"}
    for kind, name, objtype, objname, ref in SENSORS:
        net = ref in alt
        if net:
            objname = alt[ref]
        s = spec.add_sensor(
            name=name,
            type=getattr(mujoco.mjtSensor, f"mjSENS_{kind}"),
            objtype=getattr(mujoco.mjtObj, f"mjOBJ_{objtype}"),
            objname=objname,
        )
        if ref:
            s.reftype = mujoco.mjtObj.mjOBJ_GEOM
            s.refname = ref
            # data="force", no reduction, num="1"; on a rut's lane (a height field: several
            # contacts at once) reduce="netforce", the sum
            s.intprm = [CONTACT_FORCE, CONTACT_NETFORCE if net else 0, 1]
