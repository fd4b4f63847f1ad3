"""The twin's run loop: MuJoCo + hydraulics + sensors + ground truth, assembled into a log.

One MuJoCo step (``dt`` = 1 ms) per log sample. Order inside a step ``k`` (time ``t_k``):

1. the scenario sets the levers and payload for ``t_k``;
2. ``mj_step1`` (positions, velocities, contacts, constraint rows at ``q_k, v_k``);
3. the cylinder rod forces from the pressures ``p_k`` and speeds ``v_k`` go into
   ``qfrc_applied`` of the two slide joints;
4. ``mj_step2`` (accelerations ``a_k``, constraint forces, IMU sensors; integrates to ``k+1``);
5. the sample at ``t_k`` is assembled: sensors (from ``p_k``, the joint angles at ``q_k``,
   the IMU), ground truth (``mj_inverse`` of the companion model at ``q_k, v_k, a_k``,
   ``subtree_com``, contact forces, constraint forces), loop errors (``efc_pos`` of the two
   ``connect`` rows, computed at ``q_k``);
6. the hydraulics advance to ``p_{k+1}`` with ``v_{k+1}`` (symplectic coupling).

Divergence (NaN, |qvel| runaway, loop error > 5 mm, MuJoCo's bad-acceleration warning,
non-finite pressures) raises :class:`~loadtwin.errors.SimulationDivergedError` with the time and
the quantity; no log is written (logs are written only after a complete run, atomically).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pandas as pd

import loadtwin
from loadtwin.errors import SimulationDivergedError
from loadtwin.io.logs import write_log
from loadtwin.io.schema import SCHEMA_VERSION, SENSOR_NAMES, TRUTH_NAMES
from loadtwin.kinematics.cylinders import cylinder_geometry
from loadtwin.machine import Machine, load_machine
from loadtwin.twin.effects import Effects
from loadtwin.twin.hydraulics import CylinderHydraulics
from loadtwin.twin.mjcf import WHEELS, InitialState, TwinModel, build_model, heap_inertia
from loadtwin.twin.perturb import perturb_with_deltas
from loadtwin.twin.scenario import Phase, Scenario, load_scenario
from loadtwin.twin.sensors import SensorSuite

COLUMNS: tuple[str, ...] = ("t", *SENSOR_NAMES, *TRUTH_NAMES)
LOOP_ERROR_DIVERGED = 5e-3  # [m]
QVEL_DIVERGED = 200.0  # [m/s or rad/s]
PRESSURE_DIVERGED = 1e9  # [Pa]
SETTLE_TIME = 0.3  # [s] levers neutral before t = 0 (pressures meet the load)
LIFTOFF_FORCE = 1.0  # [N] a rear tyre below this has lost contact
LIFTOFF_STEPS = 20
CONTROL_EVERY = 10
"""The operator's levers (the scenario's position controller) update every 10 steps (100 Hz,
a CAN joystick's rate); the valve spool lag (50 ms) smooths the steps."""


@dataclass
class SimResult:
    """A finished run: the log table and its metadata (JSON-serializable)."""

    df: pd.DataFrame
    metadata: dict[str, Any]
    path: Path | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    def write(self, path: str | Path, csv: bool | None = None) -> Path:
        """Write the log (atomically; Parquet unless ``csv`` or a ``.csv`` suffix)."""
        self.path = write_log(self.df, path, self.metadata, csv=csv)
        return self.path


def _with_ballast(machine: Machine, sc: Scenario) -> Machine:
    if sc.rear_ballast <= 0.0:
        return machine
    d = machine.to_dict()
    d["ballast"] = [
        *d.get("ballast", []),
        {"name": "scenario-rear", "mass": sc.rear_ballast, "cog": list(sc.rear_ballast_cog)},
    ]
    return Machine.from_dict(d, source=f"{machine.source}+ballast({sc.rear_ballast:g} kg)")


class _Geo:
    """Plain-float cylinder Jacobian dl/dθ for the operator's controller (nominal kinematics)."""

    def __init__(self, machine: Machine, which: str) -> None:
        g = cylinder_geometry(machine, which)  # type: ignore[arg-type]
        self.uu, self.K, self.delta = g.uu, g.K, g.delta
        self.off = g.phi_offset

    def jac_phi(self, phi_like: float) -> float:
        """dl/dφ at the angle φ (arm: chord angle; implement: θ4) [m/rad]."""
        x = phi_like - self.delta
        return -self.K * math.sin(x) / math.sqrt(self.uu + 2.0 * self.K * math.cos(x))


class Twin:
    """The digital twin of one machine running one scenario.

    Args:
        machine: ``"reference"``, a machine file path or a `Machine` (the nominal drawing).
        scenario: A built-in name, a scenario file path or a `Scenario`.
        payload: Overrides the scenario's ``payload`` [kg].
        seed: Seed of the perturbation and the sensor noise (same seed ⇒ identical log).
        ideal: The 3R model's assumptions (``Effects.ideal()``).
        perturb: Simulate the machine as built (within ``[tolerances]``); off: the drawing.
        effects: Fine-grained switches (overrides ``ideal``; ``perturb=False`` still applies).
        dt: MuJoCo time step [s] (the log is sampled every step).
        payload_point: Payload COG (x, z) in the implement frame [m]; default the scenario's,
            else the machine's ``loader.implement.payload_point``.
        overrides: Top-level scenario fields to change (``{"slope_pitch": 0.1}``).
    """

    def __init__(
        self,
        machine: str | Path | Machine = "reference",
        scenario: str | Path | Scenario = "hold",
        *,
        payload: float | None = None,
        seed: int = 0,
        ideal: bool = False,
        perturb: bool = True,
        effects: Effects | None = None,
        dt: float = 1e-3,
        payload_point: tuple[float, float] | None = None,
        overrides: dict[str, Any] | None = None,
    ) -> None:
        self.nominal = load_machine(machine)
        sc = load_scenario(scenario)
        ov = dict(overrides or {})
        if payload is not None:
            ov["payload"] = float(payload)
        if payload_point is not None:
            ov["payload_point"] = list(payload_point)
        self.scenario = sc.with_overrides(**ov) if ov else sc
        sc = self.scenario
        eff = effects if effects is not None else (Effects.ideal() if ideal else Effects())
        if not perturb:
            eff = eff.with_(perturbation=False)
        self.effects = eff
        self.seed = int(seed)
        self.dt = float(dt)
        self.machine_nominal = _with_ballast(self.nominal, sc)
        if eff.perturbation:
            self.machine, self.deltas = perturb_with_deltas(self.machine_nominal, self.seed)
        else:
            self.machine, self.deltas = self.machine_nominal, {}
        imp = self.machine.spec.loader.implement
        pp = tuple(sc.payload_point) if sc.payload_point is not None else tuple(imp.payload_point)
        self.payload_point = (float(pp[0]), float(pp[1]))
        self.payload_mass = sc.payload if sc.start_loaded else 0.0
        self.initial = InitialState(
            arm_phi=sc.initial_arm,
            theta4=sc.initial_implement,
            payload_mass=self.payload_mass,
            payload_point=self.payload_point,
            payload_inertia=heap_inertia(imp.width),
            slope_pitch=sc.slope_pitch,
            slope_roll=sc.slope_roll,
        )
        self.tm: TwinModel = build_model(self.machine, eff, self.initial, self.dt)
        self.model = self.tm.model
        self.data = self.tm.new_data()
        self.cmodel = self.tm.companion
        self.cdata = mujoco.MjData(self.cmodel)
        self._scratch = mujoco.MjData(self.model)
        self._cscratch = mujoco.MjData(self.cmodel)
        hyd = self.machine.spec.hydraulics
        ld = self.machine.spec.loader
        self.hyd_arm = CylinderHydraulics(
            ld.arm_cylinder,
            hyd,
            damping=eff.damping,
            friction=eff.friction,
            line_loss=eff.line_loss,
        )
        self.hyd_imp = CylinderHydraulics(
            ld.implement_cylinder,
            hyd,
            damping=eff.damping,
            friction=eff.friction,
            line_loss=eff.line_loss,
        )
        self.sensors = SensorSuite(
            self.nominal, self.dt, self.seed, noise=eff.sensor_noise, timing=eff.sensor_timing
        )
        self._geo_arm = _Geo(self.nominal, "arm")
        self._geo_imp = _Geo(self.nominal, "implement")
        # fixed geometry of the 3R link 2 in the as-built machine (from MuJoCo's model)
        s = self.machine.spec
        P = s.model.pitch_joint
        A = s.loader.arm_pivot
        self.beta_true = math.atan2(A[1] - P[1], A[0] - P[0])
        self._setup_indices()
        self._views()
        self.max_loop_error = [0.0, 0.0]
        self.k = 0
        self.t = 0.0
        self._started = False
        self.phase_log: list[dict[str, Any]] = []
        self.liftoff_time: float | None = None

    # ---------------------------------------------------------------------------------------
    def _setup_indices(self) -> None:
        tm = self.tm
        self.q_arm = tm.qadr["arm"]
        self.q_imp = tm.qadr["implement"]
        self.q_la = tm.qadr["arm_cyl_rod"]
        self.q_li = tm.qadr["imp_cyl_rod"]
        self.v_arm = tm.dadr["arm"]
        self.v_imp = tm.dadr["implement"]
        self.v_la = tm.dadr["arm_cyl_rod"]
        self.v_li = tm.dadr["imp_cyl_rod"]
        self.b_ch = tm.ids["chassis"]
        self.b_axle = tm.ids["axle"]
        self.b_bar_a = tm.ids["arm_cyl_barrel"]
        self.b_bar_i = tm.ids["imp_cyl_barrel"]
        self.b_pl = tm.ids["payload"]
        self.eq_lock = tm.ids["eq_arm_lock"]
        self.geom_wheel = {tm.ids["geom_" + n]: i for i, n in enumerate(WHEELS)}
        self._geom_to_wheel = [self.geom_wheel.get(g, -1) for g in range(self.model.ngeom)]
        # contacts are ground (geom 0, a plane) against a tyre: MuJoCo orders plane first
        assert tm.ids.get("geom_fl", 1) != 0
        cm = self.cmodel
        J = mujoco.mjtObj.mjOBJ_JOINT
        if self.effects.tyre_compliance:
            main_base = list(range(tm.qadr["chassis"], tm.qadr["chassis"] + 7))
            main_base_v = list(range(tm.dadr["chassis"], tm.dadr["chassis"] + 6))
        else:
            main_base = [tm.qadr["pitch"]]
            main_base_v = [tm.dadr["pitch"]]
        jc = [mujoco.mj_name2id(cm, J, n) for n in ("arm", "implement")]
        cq = [int(cm.jnt_qposadr[j]) for j in jc]
        cv = [int(cm.jnt_dofadr[j]) for j in jc]
        nb = len(main_base)
        nbv = len(main_base_v)
        # companion layout: base first, then arm, implement (checked)
        assert cq == [nb, nb + 1] and cv == [nbv, nbv + 1], (cq, cv)
        self._cq_idx = np.array([*main_base, self.q_arm, self.q_imp])
        self._cv_idx = np.array([*main_base_v, self.v_arm, self.v_imp])
        self._c_tau = (nbv, nbv + 1)
        self.cb_pl = mujoco.mj_name2id(cm, mujoco.mjtObj.mjOBJ_BODY, "payload")
        # ancestors of the payload (for the cheap subtree-mass update)
        self._anc = self._ancestors(self.model, self.b_pl)
        self._canc = self._ancestors(cm, self.cb_pl)

    @staticmethod
    def _ancestors(m: mujoco.MjModel, b: int) -> list[int]:
        out = []
        while True:
            out.append(b)
            if b == 0:
                return out
            b = int(m.body_parentid[b])

    # --- payload --------------------------------------------------------------------------
    def set_payload(self, mass: float, *, exact: bool = True) -> None:
        """Change the payload mass [kg] during a run (fill, dump, growth).

        The payload body's ``body_mass`` and ``body_inertia`` are edited in both models; the
        derived ``body_subtreemass`` of its ancestors is updated (``exact``: by
        ``mj_setConst`` on a scratch MjData, which also refreshes the constraint solver's
        inverse weights; otherwise incrementally, for gradual growth).
        """
        mass = max(float(mass), 0.0)
        dm = mass - self.payload_mass
        if dm == 0.0:
            return
        per = self.initial.payload_inertia if self.effects.payload_offset else (0.0, 0.0, 0.0)
        for m, b, anc, scratch in (
            (self.model, self.b_pl, self._anc, self._scratch),
            (self.cmodel, self.cb_pl, self._canc, self._cscratch),
        ):
            m.body_mass[b] = mass
            m.body_inertia[b] = [mass * v for v in per]
            if exact:
                mujoco.mj_setConst(m, scratch)
            else:
                m.body_subtreemass[anc] += dm
        self.payload_mass = mass

    def lock_arm(self, on: bool) -> None:
        """Hold the arm joint rigidly at its current angle (joint equality) or release it."""
        d = self.data
        if on:
            # joint equality: q − q0 = polycoef[0] (no second joint); q0 is qpos0
            self.model.eq_data[self.eq_lock, 0] = d.qpos[self.q_arm] - self.model.qpos0[self.q_arm]
        d.eq_active[self.eq_lock] = 1 if on else 0

    # --- start ------------------------------------------------------------------------------
    def _static_forces(self) -> tuple[float, float]:
        """Rod forces holding the initial pose (companion mj_inverse at rest / dl/dθ)."""
        cm, cd = self.cmodel, self.cdata
        d = self.data
        cd.qpos[:] = d.qpos[self._cq_idx]
        cd.qvel[:] = 0.0
        cd.qacc[:] = 0.0
        mujoco.mj_inverse(cm, cd)
        t3, t4 = float(cd.qfrc_inverse[self._c_tau[0]]), float(cd.qfrc_inverse[self._c_tau[1]])
        ga, gi = _Geo(self.machine, "arm"), _Geo(self.machine, "implement")
        ja = ga.jac_phi(float(d.qpos[self.q_arm]))
        ji = gi.jac_phi(float(d.qpos[self.q_imp]))
        return t3 / ja, t4 / ji

    def start(self) -> None:
        """Set holding pressures, let the machine settle (levers neutral), start the sensors."""
        if self._started:
            return
        fa, fi = self._static_forces()
        self.hyd_arm.set_holding(fa)
        self.hyd_imp.set_holding(fi)
        self.runner = _Runner(self)
        n_settle = round(SETTLE_TIME / self.dt)
        for _ in range(n_settle):
            self._step(0.0, 0.0, record=False)
        self.data.time = 0.0
        self.k = 0
        self.max_loop_error = [0.0, 0.0]
        self._started = True
        self._first = True
        self._k_next = 0
        self._levers = (0.0, 0.0)

    # --- one step ---------------------------------------------------------------------------
    def _views(self) -> None:
        """Cache the fixed-size MjData arrays (views into MjData's own buffers)."""
        d, cd = self.data, self.cdata
        self._qpos, self._qvel, self._qacc = d.qpos, d.qvel, d.qacc
        self._qfrc = d.qfrc_applied
        self._xmat = d.xmat.reshape(-1)
        self._sd = d.sensordata
        self._scom = d.subtree_com.reshape(-1)
        self._cqpos, self._cqvel, self._cqacc = cd.qpos, cd.qvel, cd.qacc
        self._cinv = cd.qfrc_inverse
        self._x_ch = 9 * self.b_ch
        self._x_ax = 9 * self.b_axle
        self._x_ba = 9 * self.b_bar_a
        self._x_bi = 9 * self.b_bar_i

    def _step(self, lever_a: float, lever_i: float, record: bool = True) -> list[float] | None:
        m, d = self.model, self.data
        mujoco.mj_step1(m, d)
        qv = self._qvel
        va, vi = qv.item(self.v_la), qv.item(self.v_li)
        qa = self._qfrc
        qa[self.v_la] = self.hyd_arm.force(va)
        qa[self.v_li] = self.hyd_imp.force(vi)
        if record:
            qpos = self._qpos.copy()
            qvel = qv.copy()
            ports_a = self.hyd_arm.port_pressures()
            ports_i = self.hyd_imp.port_pressures()
        mujoco.mj_step2(m, d)
        ep = d.efc_pos[:6].tolist()
        e_a = math.sqrt(ep[0] * ep[0] + ep[1] * ep[1] + ep[2] * ep[2])
        e_i = math.sqrt(ep[3] * ep[3] + ep[4] * ep[4] + ep[5] * ep[5])
        t = self.k * self.dt
        mle = self.max_loop_error
        if e_a > mle[0]:
            mle[0] = e_a
        if e_i > mle[1]:
            mle[1] = e_i
        q2 = self._qpos
        self.hyd_arm.step(self.dt, lever_a, q2.item(self.q_la), qv.item(self.v_la))
        self.hyd_imp.step(self.dt, lever_i, q2.item(self.q_li), qv.item(self.v_li))
        self._check(t, e_a, e_i)
        if not record:
            return None
        return self._sample(t, qpos, qvel, ports_a, ports_i)

    def _check(self, t: float, e_a: float, e_i: float) -> None:
        ha, hi = self.hyd_arm, self.hyd_imp
        lim = PRESSURE_DIVERGED
        if (
            e_a < LOOP_ERROR_DIVERGED
            and e_i < LOOP_ERROR_DIVERGED
            and abs(ha.p_cap) < lim
            and abs(ha.p_rod) < lim
            and abs(hi.p_cap) < lim
            and abs(hi.p_rod) < lim
            and self.k % 10
        ):
            return
        if not (e_a < LOOP_ERROR_DIVERGED):
            raise SimulationDivergedError(t, "equality arm_loop", f"loop error {e_a * 1e3:.3g} mm")
        if not (e_i < LOOP_ERROR_DIVERGED):
            raise SimulationDivergedError(t, "equality imp_loop", f"loop error {e_i * 1e3:.3g} mm")
        for name, h in (("hydraulics arm", ha), ("hydraulics implement", hi)):
            pc, pr = h.p_cap, h.p_rod
            if not (abs(pc) < lim and abs(pr) < lim):
                raise SimulationDivergedError(t, name, f"pressures {pc:.3g}, {pr:.3g} Pa")
        if self.k % 10 == 0:
            d = self.data
            qv = self._qvel
            vmax = float(np.max(np.abs(qv)))
            if not (vmax < QVEL_DIVERGED) or d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0:
                j = int(np.argmax(np.abs(np.nan_to_num(qv, nan=np.inf))))
                jid = int(self.model.dof_jntid[j])
                jn = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, jid)
                raise SimulationDivergedError(t, f"joint {jn}", f"|qvel| = {vmax:.3g}")

    def _sample(
        self,
        t: float,
        qpos: np.ndarray,
        qvel: np.ndarray,
        ports_a: tuple[float, float],
        ports_i: tuple[float, float],
    ) -> list[float]:
        d = self.data
        phi, th4 = qpos.item(self.q_arm), qpos.item(self.q_imp)
        xm = self._xmat
        c = self._x_ch
        pitch = math.asin(max(-1.0, min(1.0, -xm.item(c + 6))))
        roll = math.atan2(xm.item(c + 7), xm.item(c + 8))
        c = self._x_ax
        axle_roll = math.atan2(xm.item(c + 7), xm.item(c + 8))
        sd = self._sd.tolist()
        imu = (pitch, roll, sd[0], sd[1], sd[2], sd[3], sd[4], sd[5])
        press = (ports_a[0], ports_a[1], ports_i[0], ports_i[1])
        sens = self.sensors
        if self._first:
            sens.start(press, phi, th4, imu, axle_roll)
            readings = sens.held()
            self._first = False
        else:
            readings = sens.update(self.k, press, phi, th4, imu, axle_roll)
        # --- ground truth, all from MuJoCo ---
        self._cqpos[:] = qpos[self._cq_idx]
        self._cqvel[:] = qvel[self._cv_idx]
        self._cqacc[:] = self._qacc[self._cv_idx]
        mujoco.mj_inverse(self.cmodel, self.cdata)
        ci = self._cinv
        tau_a = ci.item(self._c_tau[0])
        tau_i = ci.item(self._c_tau[1])
        ef = d.efc_force[:6].tolist()
        a, b = self._x_ba, self._x_bi
        # efc_force of a connect is the constraint force on body1's site (the rod pin on the
        # rod), world axes; the rod pushes the child with its opposite, whose component along
        # the barrel → rod axis (barrel x axis) is the rod force (pushing positive).
        f_arm = -(ef[0] * xm.item(a) + ef[1] * xm.item(a + 3) + ef[2] * xm.item(a + 6))
        f_imp = -(ef[3] * xm.item(b) + ef[4] * xm.item(b + 3) + ef[5] * xm.item(b + 6))
        fz = [0.0, 0.0, 0.0, 0.0]
        nc = d.ncon
        if nc:
            con = d.contact
            adr = con.efc_address.tolist()
            g2 = con.geom2.tolist()  # plane-sphere: geom1 is the ground, geom2 the tyre
            efc = d.efc_force
            gw = self._geom_to_wheel
            for i in range(nc):
                w = gw[g2[i]]
                if w >= 0 and adr[i] >= 0:
                    fz[w] += efc.item(adr[i])
        self.fz = fz
        sc = self._scom
        bt = self.beta_true
        return [
            t,
            *readings,
            self.payload_mass,
            bt - pitch,
            phi - bt,
            th4,
            pitch,
            roll,
            f_arm,
            f_imp,
            tau_a,
            tau_i,
            sc.item(0),
            sc.item(1),
            sc.item(2),
            fz[0],
            fz[1],
            fz[2],
            fz[3],
        ]

    # --- running ------------------------------------------------------------------------------
    def samples(self, duration: float | None = None) -> Iterator[list[float]]:
        """Run the scenario and yield each sample as a row in :data:`COLUMNS` order.

        ``duration`` [s] defaults to the scenario's. A later call continues where the previous
        one stopped (the demo can pull the run in pieces); after the last phase the levers are
        neutral and the machine holds. A run that met its phase's ``until`` stops for good.
        """
        self.start()
        dur = self.scenario.duration if duration is None else float(duration)
        n = round(dur / self.dt)
        runner = self.runner
        every = CONTROL_EVERY
        la, li = self._levers
        stop = runner.stop
        k0 = self._k_next
        for k in range(k0, k0 + n):
            if stop:
                break
            self.k = k
            self._k_next = k + 1
            t = k * self.dt
            if k % every == 0:
                la, li, stop = runner.control(t, every * self.dt)
                self._levers = (la, li)
            row = self._step(la, li)
            assert row is not None
            runner.after_sample(t, self.fz)
            stop = stop or runner.stop
            yield row
        runner.finish(self.k * self.dt)

    def run(
        self,
        duration: float | None = None,
        *,
        on_sample: Callable[[dict[str, float]], Any] | None = None,
        realtime: bool = False,
        progress: bool = False,
    ) -> SimResult:
        """Run the whole scenario; return the log table and metadata.

        Args:
            duration: Override the scenario's total duration [s] (the last phase is held).
            on_sample: Called with each sample as ``{column: value}`` while the run goes on.
            realtime: Pace the loop at wall-clock speed.
            progress: tqdm progress bar on stderr.
        """
        dur = self.scenario.duration if duration is None else float(duration)
        n = round(dur / self.dt)
        rows: list[list[float]] = []
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=n,
                unit="step",
                unit_scale=True,
                desc=f"simulate {self.scenario.name}",
                mininterval=0.5,
            )
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        for i, row in enumerate(self.samples(dur)):
            rows.append(row)
            if on_sample is not None:
                on_sample(dict(zip(COLUMNS, row, strict=True)))
            if realtime and i % 10 == 0:
                lag = row[0] - (time.perf_counter() - wall0)
                if lag > 0:
                    time.sleep(lag)
            if bar is not None and i % 500 == 499:
                bar.update(500)
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        if bar is not None:
            bar.update(len(rows) - bar.n)
            bar.close()
        df = pd.DataFrame(np.asarray(rows, dtype=float), columns=list(COLUMNS))
        sim_time = len(rows) * self.dt
        meta = self.metadata()
        meta["wall_time_s"] = wall
        meta["rtf"] = sim_time / wall if wall > 0 else None
        meta["rtf_cpu"] = sim_time / cpu if cpu > 0 else None
        return SimResult(df=df, metadata=meta)

    def metadata(self) -> dict[str, Any]:
        """What the log carries about this run (JSON-serializable)."""
        st = self.tm.static
        return {
            "loadtwin_schema": SCHEMA_VERSION,
            "loadtwin_version": loadtwin.__version__,
            "machine_name": self.nominal.name,
            "machine_hash": self.nominal.hash,
            "machine_source": self.nominal.source,
            "machine_simulated_nominal_hash": self.machine_nominal.hash,
            "machine_as_built_hash": self.machine.hash,
            "perturbation": (
                {
                    "seed": self.seed,
                    "tolerances": self.machine_nominal.spec.tolerances.model_dump(),
                    "deltas": self.deltas,
                }
                if self.effects.perturbation
                else None
            ),
            "scenario": self.scenario.name,
            "scenario_content": self.scenario.to_dict(),
            "seed": self.seed,
            "ideal": self.effects.is_ideal,
            "effects": self.effects.to_dict(),
            "dt": self.dt,
            "payload_point": list(self.payload_point),
            "max_loop_error_m": max(self.max_loop_error),
            "max_loop_error_arm_m": self.max_loop_error[0],
            "max_loop_error_implement_m": self.max_loop_error[1],
            "pressure_offsets_pa": self.sensors.pressure_offsets,
            "static_wheel_loads_n": {k: float(v) for k, v in st.get("wheel_loads", {}).items()},
            "total_mass_kg": float(st.get("mass", 0.0)),
            "phases": self.phase_log,
            "rear_liftoff_time": self.liftoff_time,
            "payload_final_kg": self.payload_mass,
        }


class _Runner:
    """Executes a scenario's phases: levers from the position controller, payload actions."""

    def __init__(self, twin: Twin) -> None:
        self.tw = twin
        self.sc = twin.scenario
        self.phases = list(self.sc.phases)
        self.i = -1
        self.t0 = 0.0
        self.t_end = 0.0
        self.ph: Phase | None = None
        hyd = twin.machine.spec.hydraulics
        self.v_ext = (hyd.max_flow / twin.hyd_arm.a_cap, hyd.max_flow / twin.hyd_imp.a_cap)
        self.v_ret = (hyd.max_flow / twin.hyd_arm.a_rod, hyd.max_flow / twin.hyd_imp.a_rod)
        self.lift_count = 0
        self.stop = False
        self.gain = (self.sc.controller.arm_gain, self.sc.controller.implement_gain)

    def _enter(self, i: int, t: float) -> None:
        tw = self.tw
        if self.ph is not None:
            tw.phase_log[-1]["t_end"] = t
            if self.ph.lock_arm:
                tw.lock_arm(False)
        self.i = i
        if i >= len(self.phases):
            self.ph = None
            return
        ph = self.phases[i]
        self.ph = ph
        self.t0 = t
        self.t_end = t + ph.duration
        self.lift_count = 0
        if ph.fill:
            tw.set_payload(self.sc.payload)
        if ph.dump:
            tw.set_payload(0.0)
        if ph.lock_arm:
            tw.lock_arm(True)
        tw.phase_log.append({"name": ph.name or f"phase{i}", "t_start": t, "t_end": None})

    def _lever(
        self,
        j: int,
        t: float,
        angle: float,
        target: float | None,
        speed: float,
        sine: Any,
        lever: float | None,
        lever_end: float | None,
    ) -> float:
        ph = self.ph
        assert ph is not None
        if lever is not None:
            if lever_end is None:
                return lever
            f = min(max((t - self.t0) / ph.duration, 0.0), 1.0)
            return lever + (lever_end - lever) * f
        if sine is not None:
            w = 2.0 * math.pi / sine.period
            arg = w * (t - self.t0) + sine.phase
            tgt = sine.center + sine.amplitude * math.sin(arg)
            rate = sine.amplitude * w * math.cos(arg) + self.gain[j] * (tgt - angle)
        elif target is not None:
            rate = self.gain[j] * (target - angle)
            rate = max(-speed, min(speed, rate))
        else:
            return 0.0
        geo = self.tw._geo_arm if j == 0 else self.tw._geo_imp
        v = geo.jac_phi(angle) * rate
        u = v / self.v_ext[j] if v >= 0.0 else v / self.v_ret[j]
        return max(-1.0, min(1.0, u))

    def control(self, t: float, dt: float) -> tuple[float, float, bool]:
        """Levers (arm, implement) from time t for dt [s]; True when the run should stop."""
        if self.i < 0:
            self._enter(0, t)
        while self.ph is not None and t >= self.t_end - 1e-12:
            self._enter(self.i + 1, t)
        ph = self.ph
        if ph is None:
            return 0.0, 0.0, False
        tw = self.tw
        d = tw.data
        phi = float(d.qpos[tw.q_arm])
        th4 = float(d.qpos[tw.q_imp])
        if ph.payload_rate > 0.0:
            top = ph.payload_max if ph.payload_max is not None else math.inf
            if tw.payload_mass < top:
                tw.set_payload(min(tw.payload_mass + ph.payload_rate * dt, top), exact=False)
        la = self._lever(
            0, t, phi, ph.arm, ph.arm_speed, ph.arm_sine, ph.arm_lever, ph.arm_lever_end
        )
        li = self._lever(
            1,
            t,
            th4,
            ph.implement,
            ph.implement_speed,
            ph.implement_sine,
            ph.implement_lever,
            ph.implement_lever_end,
        )
        return la, li, self.stop

    def after_sample(self, t: float, fz: list[float]) -> None:
        ph = self.ph
        if ph is None or ph.until != "rear_liftoff":
            return
        if fz[2] < LIFTOFF_FORCE and fz[3] < LIFTOFF_FORCE:
            self.lift_count += 1
            if self.lift_count >= LIFTOFF_STEPS and self.tw.liftoff_time is None:
                self.tw.liftoff_time = t - (LIFTOFF_STEPS - 1) * self.tw.dt
                self.stop = True
        else:
            self.lift_count = 0

    def finish(self, t: float) -> None:
        if self.tw.phase_log and self.tw.phase_log[-1]["t_end"] is None:
            self.tw.phase_log[-1]["t_end"] = t


def simulate(
    scenario: str | Path | Scenario,
    machine: str | Path | Machine = "reference",
    *,
    payload: float | None = None,
    seed: int = 0,
    duration: float | None = None,
    ideal: bool = False,
    perturb: bool = True,
    effects: Effects | None = None,
    out: str | Path | None = None,
    csv: bool | None = None,
    realtime: bool = False,
    progress: bool = False,
    on_sample: Callable[[dict[str, float]], Any] | None = None,
    overrides: dict[str, Any] | None = None,
    payload_point: tuple[float, float] | None = None,
) -> SimResult:
    """Run a scenario on the twin and (optionally) write the log.

    Raises:
        SimulationDivergedError: the run diverged (no log is written).
        ScenarioFileError, MachineFileError: bad input files (naming the field).
    """
    tw = Twin(
        machine,
        scenario,
        payload=payload,
        seed=seed,
        ideal=ideal,
        perturb=perturb,
        effects=effects,
        overrides=overrides,
        payload_point=payload_point,
    )
    res = tw.run(duration, on_sample=on_sample, realtime=realtime, progress=progress)
    if out is not None:
        res.write(out, csv=csv)
    return res


def measure_rtf(
    duration_s: float = 10.0, scenario: str = "work-cycle", seed: int = 0, clock: str = "cpu"
) -> float:
    """Real-time factor of the realistic twin at a 1 ms step on one core.

    Simulated seconds per second of ``clock`` over ``duration_s`` of ``scenario`` (model build
    and the 0.3 s settling excluded). ``clock="cpu"`` (default) uses this process's CPU time,
    which on a shared machine measures what one core does regardless of the other load;
    ``"wall"`` uses wall-clock time.
    """
    tw = Twin("reference", scenario, seed=seed)
    tw.start()
    timer = time.process_time if clock == "cpu" else time.perf_counter
    w0 = timer()
    count = 0
    for _ in tw.samples(duration_s):
        count += 1
    wall = timer() - w0
    return count * tw.dt / wall if wall > 0 else math.inf
