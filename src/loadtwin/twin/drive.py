"""The driving twin: wheel spin and steer joints, drive torques, brakes, a rut, the driver.

Built only when a scenario drives (:attr:`loadtwin.twin.scenario.Scenario.drives`), so the
standing twin's models and logs stay as they were. In each wheel body, after the tyre's slides
(:mod:`loadtwin.twin.mjcf`), MuJoCo composes in order:

* ``steer_<w>`` (front wheels): a hinge about the axle's z through the wheel centre, driven by
  a position servo (:data:`STEER_KP`, :data:`STEER_KV`) to the wheel's Ackermann angle
  ``tan δ_w = L·tan δ / (L − y_w·tan δ)`` (``δ`` the steer angle of the axle's middle, ``L``
  the wheelbase, ``y_w`` the wheel's lateral position: the wheels' axes meet on the rear
  axle's line);
* ``spin_<w>``: a hinge about the (steered) wheel axle. A motor gives the drive torque; the
  service brake is a damping that gives the brake torque at the wheel's spin
  (:data:`BRAKE_SLIP`); the parking brake, while the twin settles and whenever it stands
  with a zero speed target, is the hinge's **friction loss** (MuJoCo's dry-friction
  constraint, :data:`PARK_TORQUE`).

The tyre's longitudinal and lateral forces are MuJoCo's contact friction at the tyre sphere's
contact (elliptic cone, ``impratio``: :data:`loadtwin.twin.mjcf.DRIVE_IMPRATIO`); on the
progressive tyres the wheel's tangential slides add the carcass compliance
(:mod:`loadtwin.twin.tyres`). Rolling resistance is a viscous loss on the spin hinge
(:data:`SPIN_DAMPING`).

**The driver** (:class:`Driver`, every control step): the speed reference moves toward the
phase's ``speed`` at its ``acceleration`` (built at its ``jerk``); the longitudinal force
demand is
``F = M·(dv_ref/dt + g·x_z + k_p·e + k_i·∫e)`` (``M`` the machine's mass, ``x_z`` the world
z component of the chassis x axis: the grade's pull fed forward, ``e = v_ref − v`` with ``v``
the chassis' forward speed; the integral held within :data:`INTEGRAL_MAX`); ``F > 0`` is
shared as drive torque over the four wheels (four-wheel drive), ``F < 0`` as brake torque
over the four, each wheel's share its tyre's load of the last step (the torque each tyre can
pass on; an idealized four-wheel brake, *assumed*). The steer reference moves toward the
phase's ``steer`` at ``steer_rate``.

**A rut** (``[rut]`` of the scenario): the rut wheel touches a height field instead of the
ground plane: a lane 2 m wide along the machine's initial heading, level with the ground, that
steps down by ``depth`` at ``start`` metres ahead of the wheel's contact.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from loadtwin.twin.spec import F64, HINGE, WHEELS, floats, ground_geom, joint

if TYPE_CHECKING:
    from loadtwin.twin.scenario import Phase, Scenario
    from loadtwin.twin.spec import TwinModel

STEER_MAX = 0.7
"""[rad] the steer hinges' range (*assumed*: a tractor's front wheels steer about 40–55°)."""
STEER_KP = 2.0e4
"""[N·m/rad] the steering servo's stiffness (a hydrostatic steering holds the wheels firmly;
with the front wheel's inertia about its steer axis it follows within a few hundredths of a
second, far faster than any steer profile of a scenario)."""
STEER_KV = 2.0e3
"""[N·m·s/rad] the steering servo's damping."""
SPIN_DAMPING = 5.0
"""[N·m·s/rad] rolling loss on each spin hinge (*assumed*: about 1 % of the wheel load's
rolling resistance at 10 km/h)."""
PARK_TORQUE = 1.0e6
"""[N·m] the brake's friction loss while the twin settles and whenever the machine stands
with a zero speed target (a parking brake far beyond what the tyres transmit)."""
BRAKE_SLIP = 0.2
"""[rad/s] the service brake is a damping on the spin hinge set every control step to the
brake torque over the wheel's spin (so it brakes with that torque at the spin it has, and
MuJoCo integrates it implicitly: a lightly loaded wheel's small inertia does not make it
unstable, as an explicit torque did), its spin floored at this value (below it the brake acts
as a damper; the machine then holds on the parking brake). MuJoCo's friction-loss
constraint held the wheels far below its bound while they rolled (measured on the downhill:
the machine decelerated much less than demanded), so it is only the parking brake."""
PARK_SOLREF = (0.005, 1.0)
PARK_SOLIMP = (0.999, 0.999, 0.001, 0.5, 2.0)
"""The spin hinge's friction-loss constraint (the parking brake): 5 ms, critically damped,
impedance 0.999. MuJoCo's soft constraint gives way at a speed proportional to the torque it
holds (about ``(1 − d)/d`` of the hinge's inverse inertia times the torque, over
``2/time constant``); with MuJoCo's defaults (20 ms, 0.9–0.95) the machine parked facing down
a slope rolled down it. What is left is MuJoCo's soft friction of the contacts and the
friction loss (its ``noslip`` iterations would take off most of it, but stiffen the tyre's
friction that :data:`loadtwin.twin.mjcf.DRIVE_IMPRATIO` keeps soft for the turn). The creep
before and after, measured once: docs/twin.md; ``tests/test_driving.py`` bounds it."""
BRAKE_MIN = 50.0
"""[N·m] friction loss of a released brake (bearings and seals)."""
STANDSTILL = 0.05
"""[m/s] below this speed the machine counts as standing (parking brake with a zero target; the
direction of travel is then the driver's)."""
INTEGRAL_MAX = 2.0
"""[m/s²] the speed controller's integral term is held within this (anti-windup: a machine
stuck against an obstacle does not build up a force that throws it forward when it frees)."""
G = 9.81
"""[m/s²] gravity of the driver's grade feed-forward."""
LANE_HALF_WIDTH = 1.0
"""[m] half width of a rut's lane (the rut wheel's ground)."""
LANE_CELL = 0.05
"""[m] the rut lane's height-field cell along its length."""
LANE_BEHIND, LANE_AHEAD = 3.0, 60.0
"""[m] the lane's extent behind the rut wheel's contact and ahead of the rut's start."""


def add_drive_joints(b: mujoco.MjsBody, n: str) -> None:
    """The steer (front wheels) and spin hinges of wheel ``n``'s body (after its slides)."""
    if n[0] == "f":
        joint(b, f"steer_{n}", HINGE, (0, 0, 1), range_=[-STEER_MAX, STEER_MAX])
    sp = joint(b, f"spin_{n}", HINGE, (0, 1, 0), damping=SPIN_DAMPING)
    sp.frictionloss = PARK_TORQUE
    sp.solref_friction = list(PARK_SOLREF)
    sp.solimp_friction = list(PARK_SOLIMP)


def add_drive_actuators(spec: mujoco.MjSpec) -> None:
    """A motor on every spin hinge (``drive_<w>``, ctrl = torque [N·m]) and a position servo
    on every steer hinge (``steer_<w>``, ctrl = angle [rad])."""
    for n in WHEELS:
        a = spec.add_actuator(name=f"drive_{n}", target=f"spin_{n}")
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
    for n in ("fl", "fr"):
        a = spec.add_actuator(name=f"steer_{n}", target=f"steer_{n}")
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.gainprm[0] = STEER_KP
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.biasprm[0], a.biasprm[1], a.biasprm[2] = 0.0, -STEER_KP, -STEER_KV


def add_rut(
    spec: mujoco.MjSpec, rut: tuple[str, float, float], contact: F64, quat: list[float], R: F64
) -> str:
    """The rut lane (a height field geom) under wheel ``rut[0]`` whose contact point in the
    drawing pose is ``contact`` (ground frame before the slope rotation ``R``); returns the
    lane geom's name."""
    wheel, start, depth = rut
    x0 = float(contact[0]) - LANE_BEHIND
    x1 = float(contact[0]) + start + LANE_AHEAD
    ncol = math.ceil((x1 - x0) / LANE_CELL) + 1
    nrow = 5
    xs = np.linspace(x0, x1, ncol)
    level = (xs < contact[0] + start).astype(float)
    h = spec.add_hfield(name=f"rut_{wheel}")
    rx = 0.5 * (x1 - x0)
    h.size = [rx, LANE_HALF_WIDTH, float(depth), 0.1]
    h.nrow, h.ncol = nrow, ncol
    h.userdata = floats(np.tile(level, nrow))
    g = ground_geom(
        spec, f"lane_{wheel}", mujoco.mjtGeom.mjGEOM_HFIELD, quat, (0.45, 0.35, 0.25, 1.0)
    )
    g.hfieldname = f"rut_{wheel}"
    g.pos = floats(R @ np.array([x0 + rx, float(contact[1]), float(contact[2]) - depth]))
    return f"lane_{wheel}"


def ackermann(delta: float, wheelbase: float, y: float) -> float:
    """Steer angle [rad] of a front wheel at lateral position ``y`` [m] (left +) for the
    middle steer angle ``delta`` [rad] (positive left): ``tan δ_w = L tan δ / (L − y tan δ)``."""
    t = math.tan(delta)
    return math.atan2(wheelbase * t, wheelbase - y * t)


class Driver:
    """The driver of a driving scenario: speed and steer references, torques and brakes.

    Args:
        tm: The compiled twin (its actuators ``drive_*``, ``steer_*`` and spin hinges).
        scenario: The scenario (its controller's speed gains).
        mass: The machine's total mass [kg] (the force demand's scale).
    """

    def __init__(self, tm: TwinModel, scenario: Scenario, mass: float) -> None:
        m = tm.model
        act = mujoco.mjtObj.mjOBJ_ACTUATOR
        self.model = m
        self.act_drive = [mujoco.mj_name2id(m, act, f"drive_{n}") for n in WHEELS]
        self.act_steer = [mujoco.mj_name2id(m, act, f"steer_{n}") for n in ("fl", "fr")]
        self.dof_spin = [tm.dadr[f"spin_{n}"] for n in WHEELS]
        self.contact = [tm.sensors[f"contact_{n}"][0] for n in WHEELS]
        """``sensordata`` addresses of the tyres' normal forces (the last step's)."""
        rut = tm.initial.rut
        self.rut_wheel = -1 if rut is None else WHEELS.index(rut[0])
        self.normal = np.asarray(tm.slope_rot, float)[:, 2]
        """The ground's normal in world axes."""
        w = tm.machine.spec.wheels
        self.radius = [getattr(w, n).radius for n in WHEELS]
        self.wheelbase = float(w.fl.center[0] - w.rl.center[0])
        self.y_front = (float(w.fl.center[1]), float(w.fr.center[1]))
        self.body = tm.ids["chassis"]
        self.dof_chassis = tm.dadr["chassis"]
        self.mass = float(mass)
        c = scenario.controller
        self.kp, self.ki = c.speed_gain, c.speed_integral
        self.v_ref = 0.0
        self._a_ref = 0.0
        self.delta_ref = 0.0
        self.integral = 0.0
        self.force = 0.0
        """The last longitudinal force demand [N]."""

    def speed(self, d: mujoco.MjData) -> float:
        """The chassis origin's forward speed [m/s] (world velocity on the chassis x axis)."""
        v = d.qvel[self.dof_chassis : self.dof_chassis + 3]
        x = d.xmat[self.body].reshape(3, 3)[:, 0]
        return float(v @ x)

    def control(self, d: mujoco.MjData, ph: Phase | None, dt: float) -> None:
        """Set the torques, brakes and steer angles for the next ``dt`` [s] from phase ``ph``
        (None: after the last phase, the references hold)."""
        if ph is not None:
            if ph.speed is not None:
                self._speed_ref(ph.speed, ph.acceleration, ph.jerk, dt)
            else:
                self._a_ref = 0.0
            if ph.steer is not None:
                s = ph.steer_rate * dt
                self.delta_ref += max(-s, min(s, ph.steer - self.delta_ref))
        else:
            self._a_ref = 0.0
        m = self.model
        v = self.speed(d)
        # the grade's pull along the heading, fed forward (the driver feels the slope)
        x_z = float(d.xmat[self.body][6])  # world z of the chassis x axis
        e = self.v_ref - v
        # with a zero target the parking brake holds once the service brake no longer can:
        # every wheel spinning slower than BRAKE_SLIP, where the service brake is a damper
        standing = self.v_ref == 0.0 and (
            abs(v) < STANDSTILL or max(abs(float(d.qvel[j])) for j in self.dof_spin) < BRAKE_SLIP
        )
        if standing:
            self.integral = 0.0
            f = 0.0
        else:
            # the integral held within INTEGRAL_MAX of the force (anti-windup)
            lim = INTEGRAL_MAX / self.ki
            self.integral = max(-lim, min(lim, self.integral + e * dt))
            f = self.mass * (self._a_ref + G * x_z + self.kp * e + self.ki * self.integral)
        self.force = f
        # a force against the direction of travel (at a near standstill: the driver's) brakes,
        # one along it drives; shared by the tyres' loads (four-wheel drive and brakes whose
        # torque each tyre can pass: a lifting wheel gets none and does not spin up or lock)
        sign = 1.0 if (v if abs(v) > STANDSTILL else self.v_ref) >= 0.0 else -1.0
        sd = d.sensordata
        loads = [max(float(sd[a]), 0.0) for a in self.contact]
        if self.rut_wheel >= 0:  # the lane's sensor: the net force in world axes
            a = self.contact[self.rut_wheel]
            loads[self.rut_wheel] = max(float(sd[a : a + 3] @ self.normal), 0.0)
        total = sum(loads)
        shares = [n / total for n in loads] if total > 0.0 else [0.25] * 4
        for k, a in enumerate(self.act_drive):
            torque = shares[k] * f * self.radius[k]
            j = self.dof_spin[k]
            if standing:
                d.ctrl[a] = 0.0
                m.dof_frictionloss[j] = PARK_TORQUE
                m.dof_damping[j] = SPIN_DAMPING
            elif f * sign >= 0.0:
                d.ctrl[a] = torque
                m.dof_frictionloss[j] = BRAKE_MIN
                m.dof_damping[j] = SPIN_DAMPING
            else:  # the brake: the torque as a damping at the wheel's spin (implicit)
                d.ctrl[a] = 0.0
                m.dof_frictionloss[j] = BRAKE_MIN
                w = abs(float(d.qvel[j]))
                m.dof_damping[j] = SPIN_DAMPING + abs(torque) / max(w, BRAKE_SLIP)
        for k, a in enumerate(self.act_steer):
            d.ctrl[a] = ackermann(self.delta_ref, self.wheelbase, self.y_front[k])

    def _speed_ref(self, target: float, accel: float, jerk: float | None, dt: float) -> None:
        """Move the speed reference toward ``target`` [m/s] at most at ``accel`` [m/s²], its
        acceleration changing at most at ``jerk`` [m/s³] (None: at once), reaching the target
        with zero acceleration."""
        dv = target - self.v_ref
        if jerk is None:
            a = max(-accel, min(accel, dv / dt))
        else:
            # the acceleration that can still be taken back to zero at the jerk by the target
            # (from the next step's speed on, so the discrete steps do not overshoot it)
            rest = max(abs(dv) - abs(self._a_ref) * dt, 0.0)
            cap = min(accel, math.sqrt(2.0 * jerk * rest))
            want = math.copysign(cap, dv)
            a = self._a_ref + max(-jerk * dt, min(jerk * dt, want - self._a_ref))
        self._a_ref = a
        new = self.v_ref + a * dt
        if (new - target) * (self.v_ref - target) <= 0.0:  # reached (or crossed) the target
            new, self._a_ref = target, 0.0
        self.v_ref = new
