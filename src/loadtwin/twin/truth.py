"""The log rows of a recorded block: the sensor models and the ground-truth channels.

After a block of steps (:mod:`loadtwin.twin.stepper`): the sensor models (sample-and-hold,
latency, noise, quantization; :class:`~loadtwin.twin.sensors.SensorSuite`) and the truth
channels, vectorized, all from MuJoCo: attitude from the frame axes, the loader angles, the
whole-model COM, the tyre contact forces, the rod forces (the loop connects' constraint forces
along the slides plus the rods' limit rows) and the ideal joint torques of the **companion**
model (``mj_inverse`` at each sample's chassis and loader state, with the payload the main
model had at that sample; :class:`Companion`, :class:`BatchedCompanion`).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from loadtwin.errors import SimulationDivergedError
from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.twin.divergence import DivergenceChecks
from loadtwin.twin.layout import COLUMN, COLUMNS, Layout, ancestors
from loadtwin.twin.mjcf import TwinModel, batched_companion
from loadtwin.twin.sensors import SensorSuite
from loadtwin.twin.stepper import Record

COMPANION_BATCH = 100
"""Samples per ``mj_inverse`` of the batched companion (that many copies in one model)."""
COMPANION_MIN_BATCH = 16
"""Shorter blocks use the single companion, sample by sample."""


class Companion:
    """The open-chain companion (:func:`~loadtwin.twin.loader_spec.companion_spec`), per sample.

    Args:
        model: The compiled companion.
        layout: The twin's indices.
        payload_inertia: The payload's principal moments per kg [m²].
    """

    def __init__(
        self, model: mujoco.MjModel, layout: Layout, payload_inertia: Sequence[float]
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.layout = layout
        self.payload_inertia = tuple(payload_inertia)
        b, anc = layout.companion_payload, layout.companion_payload_ancestors
        # the subtree masses without the payload (the payload is set per sample)
        self.sub0 = model.body_subtreemass[anc] - model.body_mass[b]
        self.mass = float(model.body_mass[b])
        """The payload mass the companion has now [kg]."""

    def set_payload(self, mass: float) -> None:
        """The companion's payload [kg] (mass, inertia, ancestors' subtree masses)."""
        cm, b = self.model, self.layout.companion_payload
        cm.body_mass[b] = mass
        cm.body_inertia[b] = [mass * v for v in self.payload_inertia]
        cm.body_subtreemass[self.layout.companion_payload_ancestors] = self.sub0 + mass
        self.mass = mass

    def at_rest(self, qpos: np.ndarray) -> tuple[float, float]:
        """Joint torques (arm, implement) [N·m] holding the main model's pose at rest."""
        cm, cd, lay = self.model, self.data, self.layout
        cd.qpos[:] = qpos[lay.companion_qpos]
        cd.qvel[:] = 0.0
        cd.qacc[:] = 0.0
        mujoco.mj_inverse(cm, cd)
        inv = cd.qfrc_inverse
        return float(inv[lay.companion_tau_arm]), float(inv[lay.companion_tau_imp])

    def inverse(
        self, cq: np.ndarray, cv: np.ndarray, ca: np.ndarray, pm: np.ndarray, tau: np.ndarray
    ) -> None:
        """``qfrc_inverse`` of each sample into ``tau`` (samples × companion nv)."""
        cm, cd = self.model, self.data
        cqpos, cqvel, cqacc, cinv = cd.qpos, cd.qvel, cd.qacc, cd.qfrc_inverse
        inverse = mujoco.mj_inverse
        for i in range(len(cq)):
            if pm[i] != self.mass:
                self.set_payload(float(pm[i]))
            cqpos[:] = cq[i]
            cqvel[:] = cv[i]
            cqacc[:] = ca[i]
            inverse(cm, cd)
            tau[i] = cinv


class BatchedCompanion:
    """:data:`COMPANION_BATCH` copies of the companion in one model (see
    :func:`loadtwin.twin.mjcf.batched_companion`), each with its own payload."""

    def __init__(self, tm: TwinModel, companion: Companion) -> None:
        n = COMPANION_BATCH
        cm = companion.model
        self.m = batched_companion(tm, n)
        self.d = mujoco.MjData(self.m)
        m = self.m
        self.nq, self.nv = cm.nq, cm.nv
        assert m.nq == n * cm.nq and m.nv == n * cm.nv, (m.nq, m.nv)
        B, J = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT
        arm = int(cm.jnt_qposadr[mujoco.mj_name2id(cm, J, "arm")])
        for c in (0, n - 1):  # copy after copy, each in the companion's layout
            j = mujoco.mj_name2id(m, J, f"arm_{c}")
            assert int(m.jnt_qposadr[j]) == c * cm.nq + arm
        self.pid = np.array([mujoco.mj_name2id(m, B, f"payload_{c}") for c in range(n)])
        anc = [ancestors(m, int(b))[:-1] for b in self.pid]  # without the world body
        self.anc = np.array(anc)
        self.pm = m.body_mass[self.pid].copy()
        self.sub0 = m.body_subtreemass[self.anc] - self.pm[:, None]
        self.world0 = float(m.body_subtreemass[0] - self.pm.sum())
        self.per = np.array(companion.payload_inertia, dtype=float)

    def inverse(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, pm: np.ndarray) -> np.ndarray:
        """``qfrc_inverse`` (k, companion nv) of k ≤ COMPANION_BATCH samples."""
        m, d = self.m, self.d
        k = len(q)
        if not np.array_equal(self.pm[:k], pm):
            m.body_mass[self.pid[:k]] = pm
            m.body_inertia[self.pid[:k]] = pm[:, None] * self.per
            m.body_subtreemass[self.anc[:k]] = self.sub0[:k] + pm[:, None]
            self.pm[:k] = pm
            m.body_subtreemass[0] = self.world0 + float(self.pm.sum())
        nq, nv = self.nq, self.nv
        d.qpos[: k * nq] = q.ravel()
        d.qvel[: k * nv] = v.ravel()
        d.qacc[: k * nv] = a.ravel()
        mujoco.mj_inverse(m, d)
        return d.qfrc_inverse[: k * nv].reshape(k, nv)


class TruthChannels:
    """Makes the log rows of a recorded block.

    Args:
        layout: The twin's indices.
        sensors: The sensor models.
        companion: The single companion.
        tm: The compiled twin (for the batched companion, built on first use).
        checks: The divergence checks (run on the record first).
        dt: Time step [s].
        beta: The as-built angle of the 3R link 2 (pitch joint to arm pivot) [rad].
    """

    def __init__(
        self,
        layout: Layout,
        sensors: SensorSuite,
        companion: Companion,
        tm: TwinModel,
        checks: DivergenceChecks,
        dt: float,
        beta: float,
    ) -> None:
        self.layout = layout
        self.sensors = sensors
        self.companion = companion
        self.tm = tm
        self.checks = checks
        self.dt = dt
        self.beta = beta
        self.batched: BatchedCompanion | None = None
        self._tau = np.zeros((0, companion.model.nv))

    def batch(self) -> BatchedCompanion:
        """The batched companion (built once)."""
        if self.batched is None:
            self.batched = BatchedCompanion(self.tm, self.companion)
        return self.batched

    def rows(
        self, k0: int, n: int, fail: int | None, rec: Record, events: list[tuple[int, float]]
    ) -> tuple[np.ndarray, SimulationDivergedError | None]:
        """The log rows of steps ``k0 … k0+n−1`` from the record (and a divergence, if any:
        the rows before the first bad step are returned with it); ``events`` are the block's
        payload changes (row, mass)."""
        lay = self.layout
        s = lay.sensor
        st = rec.state[: n + 1]
        sd = rec.sensordata[:n]
        err = self.checks.block(k0, n, fail, st, sd)
        exc = None
        if err is not None:
            n, exc = err
            st, sd = st[: n + 1], sd[:n]
        out = np.empty((n, len(COLUMNS)))
        if n == 0:
            return out, exc
        q = st[:n, lay.state_qpos]
        v = st[:n, lay.state_qvel]
        a = st[1 : n + 1, lay.state_qacc]
        flat = np.array(rec.flat[: 6 * n]).reshape(n, 6)
        # the IMUs' truth: attitude from the frame axes (xmat: R20 = x axis z, R21 = y axis z,
        # R22 = z axis z), the IMU sensors, the axle's roll
        att = sd[:, lay.row_attitude]
        imu = np.empty((n, 9))
        pitch = np.arcsin(np.maximum(np.minimum(-att[:, 0], 1.0), -1.0), out=imu[:, 0])
        roll = np.arctan2(att[:, 1], att[:, 2], out=imu[:, 1])
        imu[:, 2:8] = sd[:, s["imu_acc"] : s["imu_acc"] + 6]
        np.arctan2(att[:, 3], att[:, 4], out=imu[:, 8])
        ang = sd[:, lay.row_angles]
        phi = ang[:, 0]
        out[:, 0] = np.arange(k0, k0 + n) * self.dt
        out[:, 1 : 1 + len(SENSOR_NAMES)] = self.sensors.process(k0, flat[:, :4], ang, imu)
        # --- ground truth, all from MuJoCo ---
        pm = np.empty(n)
        for (i, mass), nxt in zip(events, [*events[1:], (n, 0.0)], strict=True):
            pm[i : nxt[0]] = mass
        bt = self.beta
        C = COLUMN
        out[:, lay.row_dst] = sd[:, lay.row_src]
        rut = self.tm.initial.rut
        if rut is not None:  # a rut lane's sensor sums its contacts in world axes
            adr = self.tm.sensors[f"contact_{rut[0]}"][0]
            out[:, C[f"true_fz_{rut[0]}"]] = sd[:, adr : adr + 3] @ self.tm.slope_rot[:, 2]
        out[:, C["true_payload_mass"]] = pm
        out[:, C["true_theta2"]] = bt - pitch
        out[:, C["true_theta3"]] = phi - bt
        out[:, C["true_pitch"]] = pitch
        out[:, C["true_roll"]] = roll
        # rod force = the connect's force on the rod pin along the barrel axis (pushing +):
        # qfrc_constraint of the rod's slide = (connect, projected on the slide axis) + the
        # slide's own limit row (+f at the lower limit, −f at the upper)
        f = -flat[:, 4:6]
        lim = sd[:, lay.row_rod_limit]
        if lim.any():  # a rod at its stroke end
            f += np.where(q[:, lay.row_rod_qpos] < lay.row_rod_mid, 1.0, -1.0) * lim
        out[:, C["true_f_arm"] : C["true_f_imp"] + 1] = f
        tau = self._ideal_torques(q, v, a, pm)
        out[:, C["true_tau_arm"]] = tau[:, lay.companion_tau_arm]
        out[:, C["true_tau_imp"]] = tau[:, lay.companion_tau_imp]
        return out, exc

    def _ideal_torques(
        self, q: np.ndarray, v: np.ndarray, a: np.ndarray, pm: np.ndarray
    ) -> np.ndarray:
        """The companion's ``qfrc_inverse`` per sample: batches of :data:`COMPANION_BATCH`
        samples through one ``mj_inverse`` of the batched companion; short blocks through the
        single companion."""
        n = len(q)
        if len(self._tau) < n:
            self._tau = np.zeros((n, self._tau.shape[1]))
        tau = self._tau[:n]
        lay = self.layout
        cq = q[:, lay.companion_qpos]
        cv = v[:, lay.companion_qvel]
        ca = a[:, lay.companion_qvel]
        if n < COMPANION_MIN_BATCH:
            self.companion.inverse(cq, cv, ca, pm, tau)
            return tau
        cb = self.batch()
        for i0 in range(0, n, COMPANION_BATCH):
            i1 = min(i0 + COMPANION_BATCH, n)
            tau[i0:i1] = cb.inverse(cq[i0:i1], cv[i0:i1], ca[i0:i1], pm[i0:i1])
        return tau
