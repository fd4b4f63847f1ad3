"""The twin's MuJoCo models, generated from a machine file (never hand-written per machine).

**Main model** (everything in the chassis frame of ``docs/conventions.md``, world = chassis frame
of the drawing pose on level ground; a ground slope rotates the ground plane *and* the initial
pose of the machine about the world origin, gravity stays ``(0, 0, -g)``):

* ``chassis``: free joint. Its inertial is the machine's chassis minus the rear wheel bodies
  (mass, COG and inertia corrected so the assembly is exactly the machine file's chassis).
* ``rl``/``rr`` wheel bodies on vertical slide joints (chassis z) with stiffness/damping = the
  tyre's radial values; a sphere of the static loaded radius touches the ground plane
  (unilateral contact: a wheel lifts off). The wheels have no spin joint: the machine stands
  braked (with ``InitialState.front_wheels = "free"`` the front wheels get a free hinge about
  their axle). ``springref`` (MuJoCo's spring rest position) is set so that the drawing pose is
  the static equilibrium *for the initial state of the run* (loader pose, payload, slope): see
  :func:`static_support`. The tyre-ground contact is soft (:data:`CONTACT_SOLREF`,
  :data:`CONTACT_SOLIMP`): the radial spring-damper carries the load, the contact only keeps the
  tyre on the ground, smoothly.
* ``axle_carrier`` (slide z, the suspension spring/damper, range ± travel; no joint without a
  suspension) → ``axle`` (hinge about x through the pivot, range ± roll_stop; no joint for a
  rigid axle) → ``fl``/``fr`` wheel bodies as the rear ones.
  The carrier holds 1 % of the axle mass (MuJoCo needs mass on every moving body).
* ``arm`` (hinge about −y at the arm pivot, q = chord angle φ relative to the chassis x axis;
  positive takes +x toward +z) → ``implement`` (hinge about −y at ``(a3, 0)``, q = θ4) →
  ``payload`` (its own body: mass, COG at the load's point, inertia; changed during a run).
* each cylinder: ``*_barrel`` (hinge about −y at the barrel pin on the parent, q = the
  cylinder's angle) → ``*_rod`` (slide along the barrel's x axis, q = pin-to-pin length ``l``,
  range ``[l_min, l_max]``), closed by an ``equality connect`` of two sites at the rod pin (one
  on the rod, one on the child body) with ``solref = 0.002 1`` (two time steps, the stiffest
  MuJoCo allows at 1 ms) and ``solimp = 0.9999 0.9999`` (impedance at MuJoCo's maximum: the
  soft-constraint deflection scales with ``(1 − d)/d``). Masses follow ``dynamics/com.py``:
  barrel COG ``l_min/2`` from the barrel pin along the axis, rod COG ``l_min/2`` from the rod
  pin toward the barrel.
* ballast: rigid child bodies of the chassis (point masses).

With ``Effects.tyre_compliance`` off (ideal mode) the chassis is not free: it hangs on a hinge
about +y (ISO pitch) at ``model.pitch_joint`` with a torsional spring ``k = k_front·L²`` standing
for the front tyres and suspension (L: pitch joint to front axle), and the axle and wheels are
rigid parts of it (no contacts; wheel loads are then not simulated and logged as zero).

**Companion model** (for ``true_tau_*``): a free-floating chassis carrying only arm, implement
and payload (no cylinders, no wheels, no contacts); fed the main model's chassis pose, velocity
and acceleration and the two joint states, ``mj_inverse`` gives the ideal joint torques.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from loadtwin.dynamics.com import attitude_matrix
from loadtwin.machine import Machine
from loadtwin.twin.effects import Effects

F64 = NDArray[np.float64]

WHEELS = ("fl", "fr", "rl", "rr")
WHEEL_MASS_FRACTION = {"rear": 0.03, "front": 0.04}
"""Mass of each wheel body as a fraction of its parent (chassis or front axle): it is taken out
of the parent, so the machine's total mass and COG are the machine file's."""
CARRIER_FRACTION = 0.01
EQ_SOLREF = "0.002 1"
EQ_SOLIMP = "0.9999 0.9999 0.001 0.5 2"
CONTACT_SOLREF = "0.03 1"
CONTACT_SOLIMP = "0.5 0.99 0.002 0.5 2"
CONTACT_IMPRATIO = 60.0
"""Tyre-ground contact (explicit contact pairs): time constant 30 ms, critically damped;
impedance 0.5 at first touch rising to 0.99 at 2 mm penetration; friction 60 times stiffer
than the normal direction (MuJoCo's ``impratio``, elliptic cones). The tyre's radial stiffness
is the wheel's slide joint; the contact adds 1-2 mm of penetration (the tyres deflect 2-8 cm),
which the static balance includes (:func:`_seat_tyres`). Why: the earlier stiff contact
(``0.002 1``, ``0.999 0.999``) chattered: a lightly loaded tyre that slips (the braked rear tyres
when the chassis pitches, on slopes) is pushed off the ground by MuJoCo's convex friction model
for one step, then lands with twice its load (single-sample zero loads at 500 Hz, ±30 kN). A
soft contact alone crept: the braked machine slid down a 10° slope at ~4 mm/s, because MuJoCo's
friction is as soft as the normal direction; ``impratio`` 60 brings that to < 0.1 mm/s
(3 mm over a 35 s work cycle on the slope)."""
FRICTION = 1.0
FRONT_WHEELS = ("braked", "free")
"""``InitialState.front_wheels``: braked (no spin joint, the default) or free-rolling."""
IDEAL_CYL_MASS = 1.0
"""[kg] barrel and rod mass in ideal mode (gravity cancelled by gravcomp; a finite mass keeps
the closed loop well conditioned)."""


def _fmt(v: Any) -> str:
    if isinstance(v, (list, tuple, np.ndarray)):
        return " ".join(_fmt(x) for x in v)
    return repr(float(v))


def _quat_y(angle: float) -> list[float]:
    """Quaternion of a rotation by ``angle`` about −y (the loader's positive sense)."""
    return [math.cos(angle / 2.0), 0.0, -math.sin(angle / 2.0), 0.0]


def _quat_from_matrix(R: F64) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, dtype=float).reshape(9))
    return q.tolist()


def _skew_inertia(d: F64) -> F64:
    return float(d @ d) * np.eye(3) - np.outer(d, d)


def remove_points(
    mass: float, cog: F64, inertia: F64, points: list[tuple[float, F64, F64]]
) -> tuple[float, F64, F64]:
    """Take point-like bodies out of a rigid body, keeping the assembly's mass, COG, inertia.

    Args:
        mass: Body mass [kg]. cog: Its COG (3,) [m]. inertia: Inertia about the COG (3, 3).
        points: ``(m_i, p_i, J_i)``: each removed part's mass, COG and inertia about its COG.

    Returns:
        ``(mass', cog', inertia')`` of the remainder (inertia about ``cog'``).
    """
    m2 = mass - sum(p[0] for p in points)
    if m2 <= 0:
        raise ValueError("removed parts weigh more than the body")
    c2 = (mass * cog - sum(p[0] * p[1] for p in points)) / m2
    I2 = inertia.copy()
    for m_i, p_i, J_i in points:
        I2 -= J_i + m_i * _skew_inertia(p_i - cog)
    I2 -= m2 * _skew_inertia(c2 - cog)
    if np.min(np.linalg.eigvalsh(I2)) <= 0:
        raise ValueError("inertia not positive after removing the wheel bodies")
    return m2, c2, I2


def _full(I: F64) -> str:
    return _fmt([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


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
    """

    arm_phi: float
    theta4: float
    payload_mass: float
    payload_point: tuple[float, float]
    payload_inertia: tuple[float, float, float]
    slope_pitch: float = 0.0
    slope_roll: float = 0.0
    front_wheels: str = "braked"


def heap_inertia(width: float) -> tuple[float, float, float]:
    """Principal moments per kg of a heap in a bucket: a 0.6 × 0.9·width × 0.4 m box."""
    a, b, c = 0.6, 0.9 * width, 0.4
    return ((b * b + c * c) / 12.0, (a * a + c * c) / 12.0, (a * a + b * b) / 12.0)


@dataclass
class TwinModel:
    """A compiled main model and companion, with the indices the run loop needs."""

    xml: str
    model: mujoco.MjModel
    companion_xml: str
    companion: mujoco.MjModel
    machine: Machine
    effects: Effects
    initial: InitialState
    slope_rot: F64
    ids: dict[str, int] = field(default_factory=dict)
    qadr: dict[str, int] = field(default_factory=dict)
    dadr: dict[str, int] = field(default_factory=dict)
    sensors: dict[str, tuple[int, int]] = field(default_factory=dict)
    """Sensor name → (address in ``sensordata``, dimension)."""
    static: dict[str, Any] = field(default_factory=dict)

    def new_data(self) -> mujoco.MjData:
        """MjData at the initial configuration (qpos0)."""
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)
        return d


def _loader_xml(machine: Machine, eff: Effects, ini: InitialState, *, cylinders: bool) -> str:
    """The arm/implement/payload (and cylinder) bodies, as children of the chassis body."""
    ld = machine.spec.loader
    arm, imp = ld.arm, ld.implement
    A = np.array(ld.arm_pivot)
    phi0, th40 = ini.arm_phi, ini.theta4
    ac, ic = ld.arm_cylinder, ld.implement_cylinder

    def cyl_bodies(
        prefix: str, cyl: Any, barrel_parent_xz: F64, rod_world_xz: F64, parent_angle: float
    ) -> tuple[str, float, float]:
        """Barrel/rod bodies in the parent frame: barrel pin given in the parent's frame,
        rod pin given in that frame too (at the initial pose)."""
        dvec = rod_world_xz - barrel_parent_xz
        l0 = float(np.hypot(*dvec))
        psi0 = math.atan2(dvec[1], dvec[0])
        if eff.cylinder_mass:
            mb, mr = cyl.count * cyl.mass_barrel, cyl.count * cyl.mass_rod
            grav = ""
        else:
            mb = mr = IDEAL_CYL_MASS
            grav = ' gravcomp="1"'
        mb, mr = max(mb, 1e-3), max(mr, 1e-3)
        L = cyl.l_min
        ib = [0.5 * mb * (cyl.bore / 2) ** 2 + 1e-6, mb * L * L / 12 + 1e-6, mb * L * L / 12 + 1e-6]
        ir = [
            0.5 * mr * (cyl.rod_diameter / 2) ** 2 + 1e-6,
            mr * L * L / 12 + 1e-6,
            mr * L * L / 12 + 1e-6,
        ]
        lo, hi = cyl.l_min, cyl.l_max
        xml = f"""
      <body name="{prefix}_barrel" pos="{_fmt([barrel_parent_xz[0], 0, barrel_parent_xz[1]])}"
            quat="{_fmt(_quat_y(psi0))}"{grav}>
        <joint name="{prefix}_barrel" type="hinge" axis="0 -1 0" ref="{_fmt(psi0 + parent_angle)}"/>
        <inertial pos="{_fmt([L / 2, 0, 0])}" mass="{_fmt(mb)}" diaginertia="{_fmt(ib)}"/>
        <geom type="capsule" fromto="0 0 0 {_fmt(L)} 0 0" size="{_fmt(cyl.bore / 2 + 0.02)}"
              rgba="0.9 0.7 0.1 1"/>
        <body name="{prefix}_rod" pos="{_fmt([l0, 0, 0])}"{grav}>
          <joint name="{prefix}_rod" type="slide" axis="1 0 0" ref="{_fmt(l0)}"
                range="{_fmt([lo, hi])}" limited="true"/>
          <inertial pos="{_fmt([-L / 2, 0, 0])}" mass="{_fmt(mr)}" diaginertia="{_fmt(ir)}"/>
          <geom type="capsule" fromto="0 0 0 {_fmt(-L)} 0 0"
                size="{_fmt(cyl.rod_diameter / 2 + 0.01)}" rgba="0.8 0.8 0.8 1"/>
          <site name="{prefix}_pin_rod" pos="0 0 0" size="0.03"/>
        </body>
      </body>"""
        return xml, l0, psi0

    # arm cylinder: parent = chassis, rod pin on the arm
    c0, s0 = math.cos(phi0), math.sin(phi0)
    rod_arm = A + np.array([c0 * ac.rod[0] - s0 * ac.rod[1], s0 * ac.rod[0] + c0 * ac.rod[1]])
    arm_cyl = ""
    imp_cyl = ""
    if cylinders:
        arm_cyl, _, _ = cyl_bodies("arm_cyl", ac, np.array(ac.barrel), rod_arm, 0.0)
        # implement cylinder, in the arm frame: rod pin on the implement
        c4, s4 = math.cos(th40), math.sin(th40)
        rod_imp = np.array(
            [arm.length + c4 * ic.rod[0] - s4 * ic.rod[1], s4 * ic.rod[0] + c4 * ic.rod[1]]
        )
        imp_cyl, _, _ = cyl_bodies("imp_cyl", ic, np.array(ic.barrel), rod_imp, 0.0)

    acog = [arm.r * math.cos(arm.alpha), 0.0, arm.r * math.sin(arm.alpha)]
    icog = [imp.r * math.cos(imp.alpha), 0.0, imp.r * math.sin(imp.alpha)]
    ai = [arm.mass * 0.8**2 + 0.1 * arm.inertia, arm.inertia, arm.inertia + arm.mass * 0.8**2]
    w2 = imp.width**2 / 12.0
    ii = [imp.mass * w2 + imp.inertia, imp.inertia, imp.inertia + imp.mass * w2]
    if eff.payload_offset:
        ppos = [ini.payload_point[0], 0.0, ini.payload_point[1]]
        pin = [max(ini.payload_mass * v, 0.0) for v in ini.payload_inertia]
    else:
        ppos = icog
        pin = [0.0, 0.0, 0.0]
    pm = max(ini.payload_mass, 0.0)
    inertial_p = f'<inertial pos="0 0 0" mass="{_fmt(pm)}" diaginertia="{_fmt(pin)}"/>'
    return f"""
    <body name="arm" pos="{_fmt([A[0], 0, A[1]])}" quat="{_fmt(_quat_y(phi0))}">
      <joint name="arm" type="hinge" axis="0 -1 0" ref="{_fmt(phi0)}"/>
      <inertial pos="{_fmt(acog)}" mass="{_fmt(arm.mass)}" diaginertia="{_fmt(ai)}"/>
      <geom type="capsule" fromto="0 0 0 {_fmt(arm.length)} 0 0" size="0.08" rgba="0.2 0.4 0.8 1"/>
      <site name="arm_cyl_pin_arm" pos="{_fmt([ac.rod[0], 0, ac.rod[1]])}" size="0.03"/>
      {imp_cyl}
      <body name="implement" pos="{_fmt([arm.length, 0, 0])}" quat="{_fmt(_quat_y(th40))}">
        <joint name="implement" type="hinge" axis="0 -1 0" ref="{_fmt(th40)}"/>
        <inertial pos="{_fmt(icog)}" mass="{_fmt(imp.mass)}" diaginertia="{_fmt(ii)}"/>
        <geom type="box" pos="{_fmt([0.4, 0, 0.1])}" size="{_fmt([0.45, imp.width / 2, 0.05])}"
              rgba="0.8 0.2 0.2 1"/>
        <site name="imp_cyl_pin_imp" pos="{_fmt([ic.rod[0], 0, ic.rod[1]])}" size="0.03"/>
        <body name="payload" pos="{_fmt(ppos)}">
          {inertial_p}
          <site name="payload" size="0.05"/>
        </body>
      </body>
    </body>
    {arm_cyl}"""


def static_support(
    machine: Machine, com: F64, mass: float, axle_com: F64, axle_mass: float, g_c: F64
) -> dict[str, float]:
    """Static normal loads on the four tyres [N] at the drawing pose.

    The oscillating front axle makes the support statically determinate: four unknowns, four
    equations (vertical force, pitch and roll moments of the whole machine about the chassis
    origin, roll moment of the axle subsystem about its pivot). A rigid front axle replaces the
    last one by the compatibility of the tyres (a machine built square: the tyre deflections
    ``N_i/k_i`` lie on a plane, ``v·(N/k) = 0`` with ``v`` spanning the null space of the
    first three rows). Tangential (friction) forces on a slope are taken proportional to the
    normal loads.

    Args:
        com: Whole-machine COM (3,) in the chassis frame [m]. mass: [kg].
        axle_com, axle_mass: The front-axle subsystem (axle + front wheels).
        g_c: Gravity (3,) in the chassis frame [m/s²].
    """
    w = machine.spec.wheels
    P = np.array(machine.spec.front_axle.pivot)
    G = mass * g_c
    Ga = axle_mass * g_c
    xs = [getattr(w, n).center[0] for n in WHEELS]
    ys = [getattr(w, n).center[1] for n in WHEELS]
    cxG = np.cross(com, G)
    ax = np.cross(axle_com - P, Ga)
    ty = G[1] / G[2]
    M = np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            xs,
            ys,
            [ys[0] - P[1] + P[2] * ty, ys[1] - P[1] + P[2] * ty, 0.0, 0.0],
        ]
    )
    rhs = np.array([-G[2], cxG[1], -cxG[0], -ax[0]])
    if machine.spec.front_axle.rigid:
        v = np.linalg.svd(M[:3])[2][-1]
        M[3] = v / np.array([getattr(w, n).stiffness for n in WHEELS])
        rhs[3] = 0.0
    N = np.linalg.solve(M, rhs)
    return dict(zip(WHEELS, N.tolist(), strict=True))


def build_model(
    machine: Machine, effects: Effects, initial: InitialState, dt: float = 1e-3
) -> TwinModel:
    """Generate, compile and statically balance the twin for ``machine`` (already as built)."""
    s = machine.spec
    eff = effects
    R = attitude_matrix(initial.slope_roll, initial.slope_pitch)
    g = s.model.gravity
    chq = _quat_from_matrix(R)

    # --- wheel bodies taken out of their parents --------------------------------------
    ch = s.chassis
    fa = s.front_axle
    ch_I = np.diag(ch.inertia)
    fa_I = np.diag(fa.inertia)
    free = eff.tyre_compliance
    if initial.front_wheels not in FRONT_WHEELS:
        raise ValueError(
            f"front_wheels must be one of {FRONT_WHEELS}, not {initial.front_wheels!r}"
        )
    spin_front = free and initial.front_wheels == "free"
    wheel_parts: dict[str, tuple[float, F64, F64]] = {}
    for n in WHEELS:
        wh = getattr(s.wheels, n)
        parent_m = ch.mass if n[0] == "r" else fa.mass
        m_w = parent_m * WHEEL_MASS_FRACTION["rear" if n[0] == "r" else "front"]
        J = m_w * 0.1 * np.eye(3)
        wheel_parts[n] = (m_w, np.array(wh.center, dtype=float), J)
    ch_m, ch_c, ch_I2 = remove_points(
        ch.mass, np.array(ch.cog), ch_I, [wheel_parts["rl"], wheel_parts["rr"]]
    )
    fa_m_total = fa.mass
    # carrier keeps CARRIER_FRACTION of the axle at the axle COG (its inertia scaled alike)
    carrier_m = CARRIER_FRACTION * fa_m_total
    fa_m, fa_c, fa_I2 = remove_points(
        fa_m_total,
        np.array(fa.cog),
        fa_I,
        [
            wheel_parts["fl"],
            wheel_parts["fr"],
            (carrier_m, np.array(fa.cog), CARRIER_FRACTION * fa_I),
        ],
    )
    P = np.array(fa.pivot)

    def wheel_xml(n: str, origin: F64) -> str:
        wh = getattr(s.wheels, n)
        c_tyre = getattr(machine.twin.damping, n)
        m_w, c_w, J = wheel_parts[n]
        pos = c_w - origin
        joint = (
            f'<joint name="tyre_{n}" type="slide" axis="0 0 1" stiffness="{_fmt(wh.stiffness)}" '
            f'damping="{_fmt(c_tyre)}"/>'
            if free
            else ""
        )
        if spin_front and n[0] == "f":
            joint += f'<joint name="spin_{n}" type="hinge" axis="0 1 0"/>'  # free rolling
        coll = 'contype="0" conaffinity="0"'  # the tyre-ground contacts are explicit pairs
        return f"""
      <body name="wheel_{n}" pos="{_fmt(pos)}">
        {joint}
        <inertial pos="0 0 0" mass="{_fmt(m_w)}" diaginertia="{_fmt(np.diag(J))}"/>
        <geom name="tyre_{n}" type="sphere" size="{_fmt(wh.radius)}" {coll} rgba="0.1 0.1 0.1 0.6"
              condim="3" friction="{FRICTION} 0.005 0.0001" solref="{CONTACT_SOLREF}"
                    solimp="{CONTACT_SOLIMP}"/>
      </body>"""

    ballast = "".join(
        f"""
    <body name="ballast_{i}" pos="{_fmt(b.cog)}">
      <inertial pos="0 0 0" mass="{_fmt(b.mass)}" diaginertia="{_fmt([b.mass * 0.05] * 3)}"/>
      <geom type="box" size="0.25 0.4 0.25" rgba="0.3 0.3 0.3 1"/>
    </body>"""
        for i, b in enumerate(s.ballast)
    )
    imu_c = s.sensors.imu_chassis.position
    imu_a = np.array(s.sensors.imu_axle.position) - P
    if free:
        axle_joints = (
            f'<joint name="suspension" type="slide" axis="0 0 1" '
            f'stiffness="{_fmt(fa.suspension_stiffness)}" '
            f'damping="{_fmt(machine.twin.damping.suspension)}" '
            f'range="{_fmt([-fa.suspension_travel, fa.suspension_travel])}" limited="true"/>'
            if fa.suspension_stiffness is not None and fa.suspension_travel is not None
            else ""  # no suspension: the axle carrier is part of the chassis
        )
        roll_joint = (
            f'<joint name="axle_roll" type="hinge" axis="1 0 0" '
            f'range="{_fmt([-fa.roll_stop, fa.roll_stop])}" limited="true"/>'
            if fa.roll_stop is not None
            else ""  # rigid axle: no oscillation joint
        )
        base_joint = '<freejoint name="chassis"/>'
    else:
        axle_joints = roll_joint = ""
        pj = s.model.pitch_joint
        base_joint = (
            f'<joint name="pitch" type="hinge" axis="0 1 0" pos="{_fmt([pj[0], 0, pj[1]])}" '
            f'stiffness="1" damping="1"/>'
        )
    loader = _loader_xml(machine, eff, initial, cylinders=True)
    pairs = "".join(
        f'''
    <pair name="tyre_{n}" geom1="ground" geom2="tyre_{n}" condim="3"
          friction="{FRICTION} {FRICTION} 0.005 0.0001 0.0001" solref="{CONTACT_SOLREF}"
          solimp="{CONTACT_SOLIMP}"/>'''
        for n in (WHEELS if free else ())
    )
    arm_cyl_eq = (
        f'<connect name="arm_loop" site1="arm_cyl_pin_rod" site2="arm_cyl_pin_arm" '
        f'solref="{EQ_SOLREF}" solimp="{EQ_SOLIMP}"/>'
        f'<connect name="imp_loop" site1="imp_cyl_pin_rod" site2="imp_cyl_pin_imp" '
        f'solref="{EQ_SOLREF}" solimp="{EQ_SOLIMP}"/>'
        f'<joint name="arm_lock" joint1="arm" polycoef="0 1 0 0 0" active="false" '
        f'solref="{EQ_SOLREF}" solimp="{EQ_SOLIMP}"/>'
    )
    xml = f"""<mujoco model="loadtwin-{machine.name}">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true" balanceinertia="true"/>
  <option timestep="{_fmt(dt)}" gravity="0 0 {_fmt(-g)}" integrator="Euler" cone="elliptic"
          impratio="{_fmt(CONTACT_IMPRATIO)}"
          solver="Newton" iterations="30" ls_iterations="20" tolerance="1e-10">
    <flag island="disable"/>
  </option>
  <size memory="4M"/>
  <worldbody>
    <geom name="ground" type="plane" size="30 30 0.1" quat="{_fmt(chq)}" contype="1" conaffinity="0"
          rgba="0.5 0.6 0.4 1" friction="{FRICTION} 0.005 0.0001" solref="{CONTACT_SOLREF}"
                solimp="{CONTACT_SOLIMP}"/>
    <body name="chassis" pos="0 0 0" quat="{_fmt(chq)}">
      {base_joint}
      <inertial pos="{_fmt(ch_c)}" mass="{_fmt(ch_m)}" fullinertia="{_full(ch_I2)}"/>
      <geom type="box" pos="{_fmt([ch.cog[0], 0, ch.cog[2]])}" size="1.6 0.5 0.4"
            rgba="0.1 0.5 0.2 1" contype="0" conaffinity="0"/>
      <site name="imu_chassis" pos="{_fmt(imu_c)}" size="0.05"/>
      {wheel_xml("rl", np.zeros(3))}
      {wheel_xml("rr", np.zeros(3))}
      {ballast}
      <body name="axle_carrier" pos="{_fmt(P)}">
        {axle_joints}
        <inertial pos="{_fmt(np.array(fa.cog) - P)}" mass="{_fmt(carrier_m)}"
              diaginertia="{_fmt(CARRIER_FRACTION * np.array(fa.inertia))}"/>
        <body name="axle" pos="0 0 0">
          {roll_joint}
          <inertial pos="{_fmt(fa_c - P)}" mass="{_fmt(fa_m)}" fullinertia="{_full(fa_I2)}"/>
          <geom type="box" pos="{_fmt(np.array(fa.cog) - P)}" size="0.15 0.8 0.1"
                rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>
          <site name="imu_axle" pos="{_fmt(imu_a)}" size="0.05"/>
          {wheel_xml("fl", P)}
          {wheel_xml("fr", P)}
        </body>
      </body>
      {loader}
    </body>
  </worldbody>
  <contact>{pairs}
  </contact>
  <equality>{arm_cyl_eq}</equality>
  <sensor>{_sensors_xml()}
  </sensor>
  <default/>
</mujoco>"""
    # every non-wheel, non-ground geom: no collisions
    xml = _no_collide(xml)
    model = mujoco.MjModel.from_xml_string(xml)

    tm = TwinModel(
        xml=xml,
        model=model,
        companion_xml="",
        companion=model,
        machine=machine,
        effects=eff,
        initial=initial,
        slope_rot=R,
    )
    m = model
    name = lambda t, n: mujoco.mj_name2id(m, t, n)  # noqa: E731
    B, J, S, E, G_ = (
        mujoco.mjtObj.mjOBJ_BODY,
        mujoco.mjtObj.mjOBJ_JOINT,
        mujoco.mjtObj.mjOBJ_SITE,
        mujoco.mjtObj.mjOBJ_EQUALITY,
        mujoco.mjtObj.mjOBJ_GEOM,
    )
    for b in (
        "chassis",
        "axle_carrier",
        "axle",
        "arm",
        "implement",
        "payload",
        "arm_cyl_barrel",
        "arm_cyl_rod",
        "imp_cyl_barrel",
        "imp_cyl_rod",
        *(f"wheel_{n}" for n in WHEELS),
    ):
        tm.ids[b] = name(B, b)
    for st in (
        "imu_chassis",
        "imu_axle",
        "arm_cyl_pin_rod",
        "arm_cyl_pin_arm",
        "imp_cyl_pin_rod",
        "imp_cyl_pin_imp",
        "payload",
    ):
        tm.ids["site_" + st] = name(S, st)
    for e in ("arm_loop", "imp_loop", "arm_lock"):
        tm.ids["eq_" + e] = name(E, e)
    for n in WHEELS:
        tm.ids["geom_" + n] = name(G_, "tyre_" + n)
    joints = ["arm", "implement", "arm_cyl_barrel", "arm_cyl_rod", "imp_cyl_barrel", "imp_cyl_rod"]
    joints += (
        [
            "chassis",
            *(["suspension"] if fa.suspended else []),
            *([] if fa.rigid else ["axle_roll"]),
            *(f"tyre_{n}" for n in WHEELS),
        ]
        if free
        else ["pitch"]
    )
    if spin_front:
        joints += ["spin_fl", "spin_fr"]
    for j in joints:
        jid = name(J, j)
        tm.qadr[j] = int(m.jnt_qposadr[jid])
        tm.dadr[j] = int(m.jnt_dofadr[jid])
    for i in range(m.nsensor):
        sn = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i)
        tm.sensors[sn] = (int(m.sensor_adr[i]), int(m.sensor_dim[i]))
    _balance(tm, g)
    tm.companion_xml = companion_xml(machine, eff, initial, dt, g)
    tm.companion = mujoco.MjModel.from_xml_string(tm.companion_xml)
    return tm


SENSORS = (
    ("accelerometer", "imu_acc", 'site="imu_chassis"'),
    ("gyro", "imu_gyro", 'site="imu_chassis"'),
    ("framexaxis", "chassis_xaxis", 'objtype="xbody" objname="chassis"'),
    ("frameyaxis", "chassis_yaxis", 'objtype="xbody" objname="chassis"'),
    ("framezaxis", "chassis_zaxis", 'objtype="xbody" objname="chassis"'),
    ("frameyaxis", "axle_yaxis", 'objtype="xbody" objname="axle"'),
    ("framezaxis", "axle_zaxis", 'objtype="xbody" objname="axle"'),
    ("framepos", "chassis_pos", 'objtype="xbody" objname="chassis"'),
    ("jointpos", "q_arm", 'joint="arm"'),
    ("jointpos", "q_implement", 'joint="implement"'),
    ("subtreecom", "com", 'body="world"'),
    ("framepos", "arm_pin_rod", 'objtype="site" objname="arm_cyl_pin_rod"'),
    ("framepos", "arm_pin_arm", 'objtype="site" objname="arm_cyl_pin_arm"'),
    ("framepos", "imp_pin_rod", 'objtype="site" objname="imp_cyl_pin_rod"'),
    ("framepos", "imp_pin_imp", 'objtype="site" objname="imp_cyl_pin_imp"'),
    ("jointlimitfrc", "arm_rod_limit", 'joint="arm_cyl_rod"'),
    ("jointlimitfrc", "imp_rod_limit", 'joint="imp_cyl_rod"'),
    *(
        ("contact", f"contact_{n}", f'geom1="ground" geom2="tyre_{n}" data="force" num="1"')
        for n in WHEELS
    ),
)
"""What the run loop records each step in one copy of ``sensordata`` (all at the step's state
``q_k, v_k, a_k``): the IMU; the chassis and axle frame axes (``xmat``: attitude); the chassis
origin; the loader joint angles; the whole-model COM (``subtree_com`` of the world body); the
four pin sites of the two cylinder loops (loop error = ``efc_pos`` of the connects); the rod
slide limit forces; the four tyre-ground contact forces (contact frame: normal first)."""


def _sensors_xml() -> str:
    return "".join(f'\n    <{t} name="{n}" {a}/>' for t, n, a in SENSORS)


def _no_collide(xml: str) -> str:
    """Every geom without an explicit ``contype`` is visual only (no collisions)."""

    def fix(m: re.Match[str]) -> str:
        tag = m.group(0)
        off = '<geom contype="0" conaffinity="0"'
        return tag if "contype" in tag else tag.replace("<geom", off, 1)

    return re.sub(r"<geom\b[^>]*>", fix, xml)


def _balance(tm: TwinModel, g: float) -> None:
    """Set spring rest positions so that the initial (drawing) pose is the static equilibrium."""
    m = tm.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    R = tm.slope_rot
    g_c = R.T @ np.array([0.0, 0.0, -g])
    root = tm.ids["chassis"]
    com_w = d.subtree_com[root].copy()
    com = R.T @ com_w
    mass = float(m.body_subtreemass[root])
    tm.static["mass"] = mass
    tm.static["com"] = com.tolist()
    if tm.effects.tyre_compliance:
        ax = tm.ids["axle_carrier"]
        axle_com = R.T @ d.subtree_com[ax]
        axle_mass = float(m.body_subtreemass[ax])
        N = static_support(tm.machine, com, mass, axle_com, axle_mass, g_c)
        tm.static["wheel_loads"] = N
        for n in WHEELS:
            wid = tm.ids[f"wheel_{n}"]
            m_w = float(m.body_mass[wid])
            k = getattr(tm.machine.spec.wheels, n).stiffness
            f_j = -(N[n] + m_w * g_c[2])
            m.qpos_spring[tm.qadr[f"tyre_{n}"]] = f_j / k
        f_s = -(N["fl"] + N["fr"] + axle_mass * g_c[2])
        k_s = tm.machine.spec.front_axle.suspension_stiffness
        if k_s is not None:
            m.qpos_spring[tm.qadr["suspension"]] = f_s / k_s
        tm.static["suspension_force"] = -f_s
        pen = _seat_tyres(tm, N)
        for n in WHEELS:
            # the wheel body sits lower (along its slide axis, the parent's z) by its contact's
            # static penetration, its spring still carrying the load: the run starts at rest
            m.body_pos[tm.ids[f"wheel_{n}"], 2] -= pen[n]
        tm.static["contact_penetration"] = pen
    else:
        s = tm.machine.spec
        P = np.array([s.model.pitch_joint[0], 0.0, s.model.pitch_joint[1]])
        L = s.front_axle.pivot[0] - P[0]
        kt = s.wheels.fl.stiffness + s.wheels.fr.stiffness
        ks = s.front_axle.suspension_stiffness
        k_front = kt if ks is None else 1.0 / (1.0 / kt + 1.0 / ks)
        td = s.twin.damping
        c_front = td.fl + td.fr + (td.suspension if ks is not None else 0.0)
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "pitch")
        k_th = k_front * L * L
        m.jnt_stiffness[jid] = k_th
        m.dof_damping[tm.dadr["pitch"]] = 0.5 * c_front * L * L
        tau = np.cross(com - P, mass * g_c)[1]
        m.qpos_spring[tm.qadr["pitch"]] = -tau / k_th
        tm.static["pitch_stiffness"] = k_th
    mujoco.mj_setConst(m, d)


def _seat_tyres(tm: TwinModel, loads: dict[str, float]) -> dict[str, float]:
    """The static penetration [m] of each tyre's soft contact under its load [N].

    At rest a soft contact's normal force is MuJoCo's ``efc_aref / efc_R`` of its normal row
    (the reference acceleration over the constraint's regularizer, at zero velocity): found by
    bisection on the tyre joints (each moves its own contact along the ground normal)."""
    m = tm.model
    d = mujoco.MjData(m)
    geom = {tm.ids["geom_" + n]: n for n in WHEELS}
    lo = dict.fromkeys(WHEELS, 0.0)
    hi = dict.fromkeys(WHEELS, 0.05)
    pen = dict.fromkeys(WHEELS, 0.0)
    for _ in range(60):
        for n in WHEELS:
            pen[n] = 0.5 * (lo[n] + hi[n])
            d.qpos[tm.qadr[f"tyre_{n}"]] = m.qpos0[tm.qadr[f"tyre_{n}"]] - pen[n]  # slide: q − q0
        mujoco.mj_forward(m, d)
        force = dict.fromkeys(WHEELS, 0.0)
        for i in range(d.ncon):
            w = geom.get(int(d.contact.geom2[i])) or geom.get(int(d.contact.geom1[i]))
            adr = int(d.contact.efc_address[i])
            if w is not None and adr >= 0:
                force[w] += float(d.efc_aref[adr] / d.efc_R[adr])
        for n in WHEELS:
            if force[n] < loads[n]:
                lo[n] = pen[n]
            else:
                hi[n] = pen[n]
    return {n: (pen[n] if loads[n] > 0.0 else 0.0) for n in WHEELS}


def batched_companion(companion_xml: str, copies: int) -> str:
    """The companion ``copies`` times in one model (independent trees, names suffixed ``_i``;
    without the visual geoms and sites): one ``mj_inverse`` gives the ideal torques of
    ``copies`` samples at once. Every copy's ``qpos``/``qvel``/``qacc`` is contiguous, in the
    companion's own layout, copy after copy."""
    i0 = companion_xml.index("<worldbody>") + len("<worldbody>")
    i1 = companion_xml.index("</worldbody>")
    tree = re.sub(r"<(geom|site)\b[^>]*/>", "", companion_xml[i0:i1])  # no use for mj_inverse
    name = re.compile(r'name="([^"]+)"')
    parts = [name.sub(lambda mm: f'name="{mm.group(1)}_{c}"', tree) for c in range(copies)]  # noqa: B023
    return companion_xml[:i0] + "".join(parts) + companion_xml[i1:]


def companion_xml(machine: Machine, eff: Effects, ini: InitialState, dt: float, g: float) -> str:
    """The open-chain companion: a floating chassis (0.01 kg, its own torques are not used),
    arm, implement and payload, no cylinders, no contacts."""
    loader = _loader_xml(machine, eff, ini, cylinders=False)
    if eff.tyre_compliance:
        base = '<freejoint name="chassis"/>'
    else:
        pj = machine.spec.model.pitch_joint
        base = f'<joint name="pitch" type="hinge" axis="0 1 0" pos="{_fmt([pj[0], 0, pj[1]])}"/>'
    R = attitude_matrix(ini.slope_roll, ini.slope_pitch)
    xml = f"""<mujoco model="loadtwin-companion">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true" balanceinertia="true"/>
  <option timestep="{_fmt(dt)}" gravity="0 0 {_fmt(-g)}" integrator="Euler">
    <flag contact="disable" constraint="disable"/>
  </option>
  <worldbody>
    <body name="chassis" quat="{_fmt(_quat_from_matrix(R))}">
      {base}
      <inertial pos="0 0 0" mass="0.01" diaginertia="0.01 0.01 0.01"/>
      {loader}
    </body>
  </worldbody>
</mujoco>"""
    return _no_collide(xml)
