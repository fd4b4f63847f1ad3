"""The loader's bodies (arm, implement, payload, the two cylinders) and the companion models, as
:class:`mujoco.MjSpec` (see :mod:`loadtwin.twin.mjcf` for the layout)."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from loadtwin.dynamics.com import attitude_matrix
from loadtwin.machine import Machine
from loadtwin.twin.effects import Effects
from loadtwin.twin.spec import (
    BOX,
    CAPSULE,
    F64,
    HINGE,
    SLIDE,
    InitialState,
    body,
    joint,
    new_spec,
    quat_from_matrix,
    quat_y,
    site,
    visual,
)

IDEAL_CYL_MASS = 1.0
"""[kg] barrel and rod mass in ideal mode (gravity cancelled by gravcomp; a finite mass keeps
the closed loop well conditioned)."""


def _cylinder(
    parent: mujoco.MjsBody,
    prefix: str,
    cyl: Any,
    eff: Effects,
    barrel_xz: F64,
    rod_xz: F64,
    sfx: str,
    visuals: bool,
) -> None:
    """Barrel/rod bodies of one cylinder: barrel pin and rod pin (at the initial pose) in the
    parent's frame."""
    dvec = rod_xz - barrel_xz
    l0 = float(np.hypot(*dvec))
    psi0 = math.atan2(dvec[1], dvec[0])
    if eff.cylinder_mass:
        mb, mr = cyl.count * cyl.mass_barrel, cyl.count * cyl.mass_rod
        grav = 0.0
    else:
        mb = mr = IDEAL_CYL_MASS
        grav = 1.0
    mb, mr = max(mb, 1e-3), max(mr, 1e-3)
    L = cyl.l_min
    ib = [0.5 * mb * (cyl.bore / 2) ** 2 + 1e-6, mb * L * L / 12 + 1e-6, mb * L * L / 12 + 1e-6]
    ir = [
        0.5 * mr * (cyl.rod_diameter / 2) ** 2 + 1e-6,
        mr * L * L / 12 + 1e-6,
        mr * L * L / 12 + 1e-6,
    ]
    bb = body(
        parent,
        f"{prefix}_barrel{sfx}",
        [barrel_xz[0], 0, barrel_xz[1]],
        quat_y(psi0),
        ipos=[L / 2, 0, 0],
        mass=mb,
        inertia=ib,
        gravcomp=grav,
    )
    joint(bb, f"{prefix}_barrel{sfx}", HINGE, (0, -1, 0), ref=psi0)
    if visuals:
        visual(
            bb, CAPSULE, (0.9, 0.7, 0.1, 1), fromto=[0, 0, 0, L, 0, 0], size=[cyl.bore / 2 + 0.02]
        )
    br = body(
        bb,
        f"{prefix}_rod{sfx}",
        [l0, 0, 0],
        ipos=[-L / 2, 0, 0],
        mass=mr,
        inertia=ir,
        gravcomp=grav,
    )
    joint(br, f"{prefix}_rod{sfx}", SLIDE, (1, 0, 0), ref=l0, range_=[cyl.l_min, cyl.l_max])
    if visuals:
        visual(
            br,
            CAPSULE,
            (0.8, 0.8, 0.8, 1),
            fromto=[0, 0, 0, -L, 0, 0],
            size=[cyl.rod_diameter / 2 + 0.01],
        )
        site(br, f"{prefix}_pin_rod{sfx}", 0.03, [0, 0, 0])


def add_loader(
    chassis: mujoco.MjsBody,
    machine: Machine,
    eff: Effects,
    ini: InitialState,
    *,
    cylinders: bool,
    sfx: str = "",
    visuals: bool = True,
) -> None:
    """The arm/implement/payload (and cylinder) bodies, as children of the chassis body.

    Args:
        cylinders: Add the two cylinders (the main model; the companion has none).
        sfx: Suffix of every name (the batched companion's copies).
        visuals: Add the geoms and sites (the batched companion has none).
    """
    ld = machine.spec.loader
    arm, imp = ld.arm, ld.implement
    A = np.array(ld.arm_pivot)
    phi0, th40 = ini.arm_phi, ini.theta4
    ac, ic = ld.arm_cylinder, ld.implement_cylinder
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
    ba = body(
        chassis, f"arm{sfx}", [A[0], 0, A[1]], quat_y(phi0), ipos=acog, mass=arm.mass, inertia=ai
    )
    joint(ba, f"arm{sfx}", HINGE, (0, -1, 0), ref=phi0)
    if visuals:
        visual(ba, CAPSULE, (0.2, 0.4, 0.8, 1), fromto=[0, 0, 0, arm.length, 0, 0], size=[0.08])
        site(ba, f"arm_cyl_pin_arm{sfx}", 0.03, [ac.rod[0], 0, ac.rod[1]])
    if cylinders:
        # implement cylinder, in the arm frame: rod pin on the implement
        c4, s4 = math.cos(th40), math.sin(th40)
        rod_imp = np.array(
            [arm.length + c4 * ic.rod[0] - s4 * ic.rod[1], s4 * ic.rod[0] + c4 * ic.rod[1]]
        )
        _cylinder(ba, "imp_cyl", ic, eff, np.array(ic.barrel), rod_imp, sfx, visuals)
    bi = body(
        ba,
        f"implement{sfx}",
        [arm.length, 0, 0],
        quat_y(th40),
        ipos=icog,
        mass=imp.mass,
        inertia=ii,
    )
    joint(bi, f"implement{sfx}", HINGE, (0, -1, 0), ref=th40)
    if visuals:
        visual(bi, BOX, (0.8, 0.2, 0.2, 1), pos=[0.4, 0, 0.1], size=[0.45, imp.width / 2, 0.05])
        site(bi, f"imp_cyl_pin_imp{sfx}", 0.03, [ic.rod[0], 0, ic.rod[1]])
    bp = body(bi, f"payload{sfx}", ppos, mass=max(ini.payload_mass, 0.0), inertia=pin)
    if visuals:
        site(bp, f"payload{sfx}", 0.05)
    if cylinders:
        # arm cylinder: parent = chassis, rod pin on the arm
        c0, s0 = math.cos(phi0), math.sin(phi0)
        rod_arm = A + np.array([c0 * ac.rod[0] - s0 * ac.rod[1], s0 * ac.rod[0] + c0 * ac.rod[1]])
        _cylinder(chassis, "arm_cyl", ac, eff, np.array(ac.barrel), rod_arm, sfx, visuals)


def companion_spec(
    machine: Machine, eff: Effects, ini: InitialState, dt: float, g: float, copies: int = 0
) -> mujoco.MjSpec:
    """The open-chain companion: a floating chassis (0.01 kg, its own torques are not used),
    arm, implement and payload, no cylinders, no contacts. ``copies > 0``: that many
    independent copies in one model (names suffixed ``_i``; no geoms or sites: one
    ``mj_inverse`` gives the ideal torques of ``copies`` samples at once; every copy's
    ``qpos``/``qvel``/``qacc`` is contiguous, in the companion's own layout)."""
    spec = new_spec("loadtwin-companion", dt, g)
    spec.option.disableflags = int(
        mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    )
    quat = quat_from_matrix(attitude_matrix(ini.slope_roll, ini.slope_pitch))
    pj = machine.spec.model.pitch_joint
    for sfx in [f"_{c}" for c in range(copies)] if copies else [""]:
        ch = body(
            spec.worldbody,
            f"chassis{sfx}",
            quat=quat,
            mass=0.01,
            inertia=[0.01, 0.01, 0.01],
        )
        if eff.tyre_compliance:
            ch.add_freejoint(name=f"chassis{sfx}")
        else:
            joint(ch, f"pitch{sfx}", HINGE, (0, 1, 0), pos=[pj[0], 0, pj[1]])
        add_loader(ch, machine, eff, ini, cylinders=False, sfx=sfx, visuals=not copies)
    return spec
