"""Where the twin's run loop finds each quantity in its compiled models: indices only.

:class:`Layout` is built once per :class:`~loadtwin.twin.mjcf.TwinModel` (:meth:`Layout.of`) and
never changes: addresses in ``qpos``/``qvel``, body and equality ids, the rows of
``mj_getState(TIME | QPOS | QVEL | WARMSTART)``, the addresses in ``sensordata`` of the sensors
of :data:`loadtwin.twin.mjcf.SENSORS`, the companion's layout (which main-model coordinates it
is fed, where its joint torques are), and the index arrays of the vectorized log-row assembly.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import mujoco
import numpy as np

from loadtwin.io.schema import SENSOR_NAMES, TRUTH_NAMES
from loadtwin.twin.mjcf import WHEELS, TwinModel

COLUMNS: tuple[str, ...] = ("t", *SENSOR_NAMES, *TRUTH_NAMES)
"""The log's columns, in order."""

COLUMN: Mapping[str, int] = MappingProxyType({name: i for i, name in enumerate(COLUMNS)})
"""Column name → index in a log row."""

STATE_SPEC = (
    mujoco.mjtState.mjSTATE_TIME
    | mujoco.mjtState.mjSTATE_QPOS
    | mujoco.mjtState.mjSTATE_QVEL
    | mujoco.mjtState.mjSTATE_WARMSTART
)
"""What the run loop records after each step (``qacc_warmstart`` = that step's acceleration)."""


def _frozen(values: list[int]) -> np.ndarray:
    a = np.array(values)
    a.flags.writeable = False
    return a


def ancestors(m: mujoco.MjModel, body: int) -> list[int]:
    """``body`` and its ancestors up to the world body (last)."""
    out = []
    while True:
        out.append(body)
        if body == 0:
            return out
        body = int(m.body_parentid[body])


@dataclass(frozen=True)
class Layout:
    """Indices into the main model, its state record, ``sensordata`` and the companion.

    Attributes:
        qpos_arm, qpos_implement, qpos_arm_rod, qpos_imp_rod: ``qpos`` addresses of the arm and
            implement hinges and the two rod slides (q = pin-to-pin length [m]).
        dof_arm, dof_implement, dof_arm_rod, dof_imp_rod: Their ``qvel`` addresses.
        body_chassis, body_arm_barrel, body_imp_barrel, body_payload: Body ids.
        eq_arm_lock: Id of the joint equality that locks the arm.
        payload_ancestors: The payload body and its ancestors (main model).
        state_qpos, state_qvel, state_qacc: Columns of a recorded state row.
        sensor: Sensor name → its first address in ``sensordata``.
        contact_rl, contact_rr: Addresses of the rear tyres' normal contact forces.
        rod_mid_arm, rod_mid_imp: Mid-stroke of the rod slides [m] (which limit is active).
        companion_qpos, companion_qvel: Main-model ``qpos``/``qvel`` addresses the companion is
            fed, in the companion's order (its base, then arm and implement).
        companion_tau_arm, companion_tau_imp: The companion's arm and implement dof addresses.
        companion_payload: Payload body id in the companion.
        companion_payload_ancestors: It and its ancestors (companion).
        row_dst, row_src: Log columns copied straight from ``sensordata`` addresses.
        row_pins: ``sensordata`` addresses of the loop pins: the rod pins (arm x, y, z,
            implement x, y, z), then the matching pins on the arm and implement.
        row_angles: The arm and implement joint angles in ``sensordata``.
        row_attitude: The z components of the chassis x, y, z and the axle y, z frame axes.
        row_rod_limit: The rod slides' limit forces.
        row_rod_mid: ``(rod_mid_arm, rod_mid_imp)``.
        row_rod_qpos: ``(qpos_arm_rod, qpos_imp_rod)``.
    """

    qpos_arm: int
    qpos_implement: int
    qpos_arm_rod: int
    qpos_imp_rod: int
    dof_arm: int
    dof_implement: int
    dof_arm_rod: int
    dof_imp_rod: int
    body_chassis: int
    body_arm_barrel: int
    body_imp_barrel: int
    body_payload: int
    eq_arm_lock: int
    payload_ancestors: np.ndarray
    state_qpos: slice
    state_qvel: slice
    state_qacc: slice
    sensor: Mapping[str, int]
    contact_rl: int
    contact_rr: int
    rod_mid_arm: float
    rod_mid_imp: float
    companion_qpos: np.ndarray
    companion_qvel: np.ndarray
    companion_tau_arm: int
    companion_tau_imp: int
    companion_payload: int
    companion_payload_ancestors: np.ndarray
    row_dst: np.ndarray
    row_src: np.ndarray
    row_pins: np.ndarray
    row_angles: np.ndarray
    row_attitude: np.ndarray
    row_rod_limit: np.ndarray
    row_rod_mid: np.ndarray
    row_rod_qpos: np.ndarray

    @classmethod
    def of(cls, tm: TwinModel) -> Layout:
        """The layout of a compiled twin (checks the companion's joint order)."""
        m, cm = tm.model, tm.companion
        qa, da, ids = tm.qadr, tm.dadr, tm.ids
        if tm.effects.tyre_compliance:
            base_q = list(range(qa["chassis"], qa["chassis"] + 7))
            base_v = list(range(da["chassis"], da["chassis"] + 6))
        else:
            base_q, base_v = [qa["pitch"]], [da["pitch"]]
        J = mujoco.mjtObj.mjOBJ_JOINT
        jc = [mujoco.mj_name2id(cm, J, n) for n in ("arm", "implement")]
        cq = [int(cm.jnt_qposadr[j]) for j in jc]
        cv = [int(cm.jnt_dofadr[j]) for j in jc]
        nb, nbv = len(base_q), len(base_v)
        # companion layout: base first, then arm, implement
        assert cq == [nb, nb + 1] and cv == [nbv, nbv + 1], (cq, cv)
        assert cm.nq == nb + 2 and cm.nv == nbv + 2, (cm.nq, cm.nv)
        nq, nv = m.nq, m.nv
        assert mujoco.mj_stateSize(m, STATE_SPEC) == 1 + nq + 2 * nv
        s = {k: v[0] for k, v in tm.sensors.items()}
        assert s["imu_gyro"] == s["imu_acc"] + 3
        # rod slide limits: MuJoCo's limit row pushes +f at the lower limit, −f at the upper
        mid_a = 0.5 * float(sum(m.jnt_range[m.dof_jntid[da["arm_cyl_rod"]]]))
        mid_i = 0.5 * float(sum(m.jnt_range[m.dof_jntid[da["imp_cyl_rod"]]]))
        direct = {"true_theta4": s["q_implement"]}
        for j, ax in enumerate("xyz"):
            direct[f"true_cog_{ax}"] = s["com"] + j
            direct[f"true_chassis_{ax}"] = s["chassis_pos"] + j
        for w in WHEELS:
            direct[f"true_fz_{w}"] = s[f"contact_{w}"]  # the normal component
        rods, pins = [], []
        for rod, pin in (("arm_pin_rod", "arm_pin_arm"), ("imp_pin_rod", "imp_pin_imp")):
            rods += [s[rod] + j for j in range(3)]
            pins += [s[pin] + j for j in range(3)]
        axes = ("chassis_xaxis", "chassis_yaxis", "chassis_zaxis", "axle_yaxis", "axle_zaxis")
        cpl = mujoco.mj_name2id(cm, mujoco.mjtObj.mjOBJ_BODY, "payload")
        return cls(
            qpos_arm=qa["arm"],
            qpos_implement=qa["implement"],
            qpos_arm_rod=qa["arm_cyl_rod"],
            qpos_imp_rod=qa["imp_cyl_rod"],
            dof_arm=da["arm"],
            dof_implement=da["implement"],
            dof_arm_rod=da["arm_cyl_rod"],
            dof_imp_rod=da["imp_cyl_rod"],
            body_chassis=ids["chassis"],
            body_arm_barrel=ids["arm_cyl_barrel"],
            body_imp_barrel=ids["imp_cyl_barrel"],
            body_payload=ids["payload"],
            eq_arm_lock=ids["eq_arm_lock"],
            payload_ancestors=_frozen(ancestors(m, ids["payload"])),
            state_qpos=slice(1, 1 + nq),
            state_qvel=slice(1 + nq, 1 + nq + nv),
            state_qacc=slice(1 + nq + nv, 1 + nq + 2 * nv),
            sensor=MappingProxyType(s),
            contact_rl=s["contact_rl"],  # normal force (contact frame, first component)
            contact_rr=s["contact_rr"],
            rod_mid_arm=mid_a,
            rod_mid_imp=mid_i,
            companion_qpos=_frozen([*base_q, qa["arm"], qa["implement"]]),
            companion_qvel=_frozen([*base_v, da["arm"], da["implement"]]),
            companion_tau_arm=nbv,
            companion_tau_imp=nbv + 1,
            companion_payload=cpl,
            companion_payload_ancestors=_frozen(ancestors(cm, cpl)),
            row_dst=_frozen([COLUMN[k] for k in direct]),
            row_src=_frozen(list(direct.values())),
            row_pins=_frozen(rods + pins),
            row_angles=_frozen([s["q_arm"], s["q_implement"]]),
            row_attitude=_frozen([s[a] + 2 for a in axes]),  # the z components
            row_rod_limit=_frozen([s["arm_rod_limit"], s["imp_rod_limit"]]),
            row_rod_mid=np.array([mid_a, mid_i]),
            row_rod_qpos=_frozen([qa["arm_cyl_rod"], qa["imp_cyl_rod"]]),
        )
