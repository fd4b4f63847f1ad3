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

The models are built with :class:`mujoco.MjSpec` (:mod:`loadtwin.twin.spec`,
:mod:`loadtwin.twin.loader_spec`), compiled, then balanced (:mod:`loadtwin.twin.statics`).

**Companion model** (for ``true_tau_*``): a free-floating chassis carrying only arm, implement
and payload (no cylinders, no wheels, no contacts); fed the main model's chassis pose, velocity
and acceleration and the two joint states, ``mj_inverse`` gives the ideal joint torques.
"""

from __future__ import annotations

import copy
from typing import Any

import mujoco
import numpy as np

from loadtwin.dynamics.com import attitude_matrix
from loadtwin.machine import Machine
from loadtwin.twin.drive import add_drive_actuators, add_drive_joints, add_rut
from loadtwin.twin.effects import Effects
from loadtwin.twin.loader_spec import add_loader, companion_spec
from loadtwin.twin.spec import (
    BOX,
    CONTACT_SOLIMP,
    CONTACT_SOLREF,
    EQ_SOLIMP,
    EQ_SOLREF,
    F64,
    FRICTION,
    FRONT_WHEELS,
    HINGE,
    PLANE,
    SENSORS,
    SLIDE,
    SPHERE,
    WHEELS,
    InitialState,
    TwinModel,
    add_sensors,
    body,
    floats,
    ground_geom,
    heap_inertia,
    joint,
    new_spec,
    quat_from_matrix,
    site,
    visual,
)
from loadtwin.twin.statics import balance, full_inertia, remove_points, static_support
from loadtwin.twin.tyres import TyreLaw, progressive, tyre_of

__all__ = [
    "SENSORS",
    "WHEELS",
    "InitialState",
    "TwinModel",
    "batched_companion",
    "build_model",
    "heap_inertia",
    "remove_points",
    "static_support",
]

WHEEL_MASS_FRACTION = {"rear": 0.03, "front": 0.04}
"""Mass of each wheel body as a fraction of its parent (chassis or front axle): it is taken out
of the parent, so the machine's total mass and COG are the machine file's."""
WHEEL_MASS_FRACTION_PROGRESSIVE = {"rear": 0.05, "front": 0.2}
"""The same for the progressive tyres (:mod:`loadtwin.twin.tyres`): a wheel and tyre's real
share (*assumed*: a 650/65R38 rear wheel about 265 kg of the 5300 kg body, a 540/65R28 front
wheel about 140 kg of the 700 kg axle). Needed, not only realistic: with the first twin's
lighter wheel bodies (28 kg in front) on their tyre joints the arm loop diverged within 0.5 s
of the tip test on the 10° nose-down slope (measured); with these the level and nose-down tip
tests run to the lift-off. What still diverges on these tyres: docs/twin.md *Tyres*."""
CARRIER_FRACTION = 0.01
CONTACT_IMPRATIO = 60.0
"""Tyre-ground contact (explicit contact pairs): time constant 30 ms, critically damped;
impedance 0.5 at first touch rising to 0.99 at 2 mm penetration; friction 60 times stiffer
than the normal direction (MuJoCo's ``impratio``, elliptic cones). The tyre's radial stiffness
is the wheel's slide joint; the contact adds 1-2 mm of penetration (the tyres deflect 2-8 cm),
which the static balance includes (:mod:`loadtwin.twin.statics`). Why: the earlier stiff contact
(``0.002 1``, ``0.999 0.999``) chattered: a lightly loaded tyre that slips (the braked rear tyres
when the chassis pitches, on slopes) is pushed off the ground by MuJoCo's convex friction model
for one step, then lands with twice its load (single-sample zero loads at 500 Hz, ±30 kN). A
soft contact alone crept: the braked machine slid down a 10° slope at ~4 mm/s, because MuJoCo's
friction is as soft as the normal direction; ``impratio`` 60 brings that to < 0.1 mm/s
(3 mm over a 35 s work cycle on the slope)."""


DRIVE_IMPRATIO = 1.0
"""``impratio`` of a driving twin (:mod:`loadtwin.twin.drive`; MuJoCo's default): with
:data:`CONTACT_IMPRATIO`'s friction 60 times stiffer than the normal direction, a lightly
loaded tyre that slides sideways in a turn chattered (its force zero on most steps) and lost
its load early: on the side-slope turn its mean load vanished where with ``impratio`` 1 the
tyre stayed on the ground (measured). The price is the standing creep of the soft friction
(:data:`CONTACT_IMPRATIO`), while the driving twin stands in its first phase."""
ROLL_STOP_SOLREF = (0.05, 1.0)
"""The front axle's roll stops on the progressive tyres (:mod:`loadtwin.twin.tyres`): a rubber
bump stop, 50 ms time constant, critically damped (*assumed*). MuJoCo's default limit
(20 ms) struck the loader's explicit hydraulic coupling hard enough to diverge when the axle
reached its stop in the roll-slope tip test (measured; the first twin never reached it)."""
LS_ITERATIONS = 50
"""The Newton solver's line-search iterations (MuJoCo's default). Fewer were enough for the
linear tyres (their logs are bitwise the same), but where a rear wheel lands on the progressive
tyres the line search ran out with the gradient still large, and the step after it opened the
arm's loop (``tests/test_twin_tyres.py`` keeps that case; docs/twin.md, *Tyres*)."""


def build_model(
    machine: Machine, effects: Effects, initial: InitialState, dt: float = 1e-3
) -> TwinModel:
    """Generate, compile and statically balance the twin for ``machine`` (already as built)."""
    s = machine.spec
    eff = effects
    R = attitude_matrix(initial.slope_roll, initial.slope_pitch)
    g = s.model.gravity
    chq = quat_from_matrix(R)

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
    drive = free and initial.drive
    if initial.drive and not free:
        raise ValueError("a driving twin needs the tyre compliance (the ideal mode stands)")
    # a rigid front axle (``front_axle.type = "rigid"``) has no roll joint: the axle body is then
    # fixed to its carrier; without a suspension the carrier is part of the chassis
    roll = free and not fa.rigid
    suspension = free and fa.suspended
    prog = free and progressive(machine)

    def tangential(n: str) -> tuple[str, ...]:
        """The progressive tyre's tangential slides of wheel ``n``: none on the linear tyres;
        a free-rolling wheel carries no longitudinal force, so it has no x slide."""
        if not prog:
            return ()
        return ("y",) if spin_front and n[0] == "f" else ("x", "y")

    wheel_parts: dict[str, tuple[float, F64, F64]] = {}
    share = WHEEL_MASS_FRACTION_PROGRESSIVE if prog else WHEEL_MASS_FRACTION
    for n in WHEELS:
        wh = getattr(s.wheels, n)
        parent_m = ch.mass if n[0] == "r" else fa.mass
        m_w = parent_m * share["rear" if n[0] == "r" else "front"]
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

    def wheel(n: str, parent: mujoco.MjsBody, origin: F64) -> None:
        wh = getattr(s.wheels, n)
        m_w, c_w, J = wheel_parts[n]
        b = body(parent, f"wheel_{n}", c_w - origin, mass=m_w, inertia=np.diag(J))
        if free:
            c_tyre = getattr(machine.twin.damping, n)
            if prog:
                # progressive tyre (loadtwin.twin.tyres): tangential springs, the radial
                # curve applied by the stepper
                ty = tyre_of(machine, n)
                c_t = ty.tangential_damping
                kx, ky = ty.longitudinal_stiffness, ty.lateral_stiffness
                for dim in tangential(n):
                    axis, k = ((1, 0, 0), kx) if dim == "x" else ((0, 1, 0), ky)
                    joint(b, f"tyre_{n}_{dim}", SLIDE, axis, stiffness=k, damping=c_t)
                joint(b, f"tyre_{n}", SLIDE, (0, 0, 1), stiffness=0.0, damping=c_tyre)
            else:
                joint(b, f"tyre_{n}", SLIDE, (0, 0, 1), stiffness=wh.stiffness, damping=c_tyre)
        if spin_front and n[0] == "f":
            joint(b, f"spin_{n}", HINGE, (0, 1, 0))  # free rolling
        if drive:
            add_drive_joints(b, n)
        # the tyre-ground contacts are explicit pairs
        tyre = visual(b, SPHERE, (0.1, 0.1, 0.1, 0.6), size=[wh.radius])
        tyre.name = f"tyre_{n}"
        tyre.condim = 3
        tyre.friction = [FRICTION, 0.005, 0.0001]
        tyre.solref = floats(CONTACT_SOLREF)
        tyre.solimp = floats(CONTACT_SOLIMP)

    spec = new_spec(f"loadtwin-{machine.name}", dt, g)
    o = spec.option
    o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    o.impratio = DRIVE_IMPRATIO if drive else CONTACT_IMPRATIO
    o.solver = mujoco.mjtSolver.mjSOL_NEWTON
    o.iterations = 30
    o.ls_iterations = LS_ITERATIONS
    o.tolerance = 1e-10
    o.disableflags = int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    spec.memory = 4 * 1024 * 1024
    ground = ground_geom(spec, "ground", PLANE, chq, (0.5, 0.6, 0.4, 1.0))
    ground.size = [30.0, 30.0, 0.1]
    bc = body(
        spec.worldbody,
        "chassis",
        [0, 0, 0],
        chq,
        ipos=ch_c,
        mass=ch_m,
        fullinertia=full_inertia(ch_I2),
    )
    if free:
        bc.add_freejoint(name="chassis")
    else:
        pj = s.model.pitch_joint
        joint(bc, "pitch", HINGE, (0, 1, 0), pos=[pj[0], 0, pj[1]], stiffness=1, damping=1)
    visual(bc, BOX, (0.1, 0.5, 0.2, 1), pos=[ch.cog[0], 0, ch.cog[2]], size=[1.6, 0.5, 0.4])
    site(bc, "imu_chassis", 0.05, s.sensors.imu_chassis.position)
    wheel("rl", bc, np.zeros(3))
    wheel("rr", bc, np.zeros(3))
    for i, bl in enumerate(s.ballast):
        bb = body(bc, f"ballast_{i}", bl.cog, mass=bl.mass, inertia=[bl.mass * 0.05] * 3)
        visual(bb, BOX, (0.3, 0.3, 0.3, 1), size=[0.25, 0.4, 0.25])
    carrier = body(
        bc,
        "axle_carrier",
        P,
        ipos=np.array(fa.cog) - P,
        mass=carrier_m,
        inertia=CARRIER_FRACTION * np.array(fa.inertia),
    )
    if suspension and fa.suspension_stiffness is not None and fa.suspension_travel is not None:
        joint(
            carrier,
            "suspension",
            SLIDE,
            (0, 0, 1),
            stiffness=fa.suspension_stiffness,
            damping=machine.twin.damping.suspension,
            range_=[-fa.suspension_travel, fa.suspension_travel],
        )
    axle = body(
        carrier, "axle", [0, 0, 0], ipos=fa_c - P, mass=fa_m, fullinertia=full_inertia(fa_I2)
    )
    if roll and fa.roll_stop is not None:
        stop = joint(axle, "axle_roll", HINGE, (1, 0, 0), range_=[-fa.roll_stop, fa.roll_stop])
        if prog:
            stop.solref_limit = floats(ROLL_STOP_SOLREF)
    visual(axle, BOX, (0.3, 0.3, 0.3, 1), pos=np.array(fa.cog) - P, size=[0.15, 0.8, 0.1])
    site(axle, "imu_axle", 0.05, np.array(s.sensors.imu_axle.position) - P)
    wheel("fl", axle, P)
    wheel("fr", axle, P)
    add_loader(bc, machine, eff, initial, cylinders=True)
    grounds = {n: "ground" for n in WHEELS}
    if drive:
        add_drive_actuators(spec)
        if initial.rut is not None:
            wr = getattr(s.wheels, initial.rut[0])
            contact = np.array(wr.center) - np.array([0.0, 0.0, wr.radius])
            grounds[initial.rut[0]] = add_rut(spec, initial.rut, contact, chq, R)
    for n in WHEELS if free else ():
        pr = spec.add_pair(name=f"tyre_{n}", geomname1=grounds[n], geomname2=f"tyre_{n}")
        pr.condim = 3
        pr.friction = [FRICTION, FRICTION, 0.005, 0.0001, 0.0001]
        pr.solref = floats(CONTACT_SOLREF)
        pr.solimp = floats(CONTACT_SOLIMP)
    for loop, s1, s2 in (
        ("arm_loop", "arm_cyl_pin_rod", "arm_cyl_pin_arm"),
        ("imp_loop", "imp_cyl_pin_rod", "imp_cyl_pin_imp"),
    ):
        eq = spec.add_equality(name=loop, type=mujoco.mjtEq.mjEQ_CONNECT)
        eq.objtype = mujoco.mjtObj.mjOBJ_SITE
        eq.name1, eq.name2 = s1, s2
        eq.solref, eq.solimp = floats(EQ_SOLREF), floats(EQ_SOLIMP)
    # joint equality: q − q0 = polycoef[0] (the default polycoef 0 1 0 0 0), off until locked
    lock = spec.add_equality(name="arm_lock", type=mujoco.mjtEq.mjEQ_JOINT, name1="arm")
    lock.active = False
    lock.solref, lock.solimp = floats(EQ_SOLREF), floats(EQ_SOLIMP)
    add_sensors(spec, grounds)
    model = spec.compile()
    cspec = companion_spec(machine, eff, initial, dt, g)

    tm = TwinModel(
        spec=spec,
        model=model,
        companion_spec=cspec,
        companion=cspec.compile(),
        machine=machine,
        effects=eff,
        initial=initial,
        slope_rot=R,
        dt=dt,
        gravity=g,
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
            *(["suspension"] if suspension else []),
            *(["axle_roll"] if roll else []),
            *(f"tyre_{n}" for n in WHEELS),
            *(f"tyre_{n}_{dim}" for n in WHEELS for dim in tangential(n)),
        ]
        if free
        else ["pitch"]
    )
    if spin_front:
        joints += ["spin_fl", "spin_fr"]
    if drive:
        joints += ["steer_fl", "steer_fr", *(f"spin_{n}" for n in WHEELS)]
    for j in joints:
        jid = name(J, j)
        tm.qadr[j] = int(m.jnt_qposadr[jid])
        tm.dadr[j] = int(m.jnt_dofadr[jid])
    for i in range(m.nsensor):
        sn = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i)
        tm.sensors[sn] = (int(m.sensor_adr[i]), int(m.sensor_dim[i]))
    if prog:
        tm.tyres = TyreLaw.of(machine, tm.qadr, tm.dadr)
    balance(tm)
    return tm


_BATCHED: dict[tuple[Any, ...], mujoco.MjModel] = {}


def batched_companion(tm: TwinModel, copies: int) -> mujoco.MjModel:
    """A fresh copy of the compiled companion ``copies`` times in one model
    (:func:`~loadtwin.twin.loader_spec.companion_spec`; compiled once per companion)."""
    key = (tm.machine.hash, tm.effects, tm.initial, tm.dt, tm.gravity, copies)
    if key not in _BATCHED:
        if len(_BATCHED) >= 8:
            _BATCHED.pop(next(iter(_BATCHED)))
        spec = companion_spec(tm.machine, tm.effects, tm.initial, tm.dt, tm.gravity, copies)
        _BATCHED[key] = spec.compile()
    return copy.copy(_BATCHED[key])
