"""The twin's statics: the wheel bodies taken out of their parents, the static tyre loads, the
spring rest positions that make the initial pose the static equilibrium."""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from loadtwin.machine import Machine
from loadtwin.twin.spec import F64, WHEELS

if TYPE_CHECKING:
    from loadtwin.twin.spec import TwinModel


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


def full_inertia(I: F64) -> list[float]:
    """``fullinertia`` (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) of a 3×3 inertia."""
    return [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]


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


def balance(tm: TwinModel) -> None:
    """Set spring rest positions so that the initial (drawing) pose is the static equilibrium
    (the linear tyres and the suspension; the progressive tyres are not balanced: the twin
    settles on them, :mod:`loadtwin.twin.tyres`)."""
    m = tm.model
    g = tm.gravity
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
        hold: list[tuple[int, float]] = []
        for n in WHEELS:
            m_w = float(m.body_mass[tm.ids[f"wheel_{n}"]])
            f_j = -(N[n] + m_w * g_c[2])  # the radial joint force holding the drawing pose
            if tm.tyres is None:
                k = getattr(tm.machine.spec.wheels, n).stiffness
                m.qpos_spring[tm.qadr[f"tyre_{n}"]] = f_j / k
                continue
            # progressive tyres (loadtwin.twin.tyres): no rest positions solved for them, the
            # twin settles; the joint forces that would hold the drawing pose are only the
            # settle's starting point (its homotopy, Stepper.settle_tyres). Tangential: the
            # friction shares of static_support (proportional to the normal loads).
            hold.append((tm.dadr[f"tyre_{n}"], f_j))
            for c, dim in ((0, "x"), (1, "y")):
                if f"tyre_{n}_{dim}" in tm.dadr:
                    hold.append(
                        (tm.dadr[f"tyre_{n}_{dim}"], N[n] * g_c[c] / -g_c[2] - m_w * g_c[c])
                    )
        if tm.tyres is not None:
            tm.static["tyre_hold_qfrc"] = hold
        # the suspension's pre-load: balanced (on the progressive tyres too: a hydro-pneumatic
        # suspension levels itself to mid travel under the static load)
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
        td = tm.machine.twin.damping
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
