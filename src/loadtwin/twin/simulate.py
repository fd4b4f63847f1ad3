"""The twin's run loop: MuJoCo + hydraulics + sensors + ground truth, assembled into a log.

One MuJoCo step (``dt`` = 1 ms) per log sample. The run goes in **blocks** of steps (100 ms of
simulated time for the streaming :meth:`Twin.samples`, 1 s for :meth:`Twin.run`, one step when
``run`` has an ``on_sample`` callback): a tight loop steps the physics and records the raw
simulated state into preallocated NumPy arrays, then the block's log rows are computed from
that record, vectorized. Order inside a step ``k`` (time ``t_k``):

1. the scenario sets the levers and payload for ``t_k`` (every 10th step);
2. ``mj_step1`` (positions, velocities, contacts, constraint rows at ``q_k, v_k``);
3. the cylinder rod forces from the pressures ``p_k`` and speeds ``v_k`` go into
   ``qfrc_applied`` of the two slide joints;
4. ``mj_step2`` (accelerations ``a_k``, constraint forces, sensors; integrates to ``k+1``);
5. recorded: ``mj_getState`` (time, ``q_{k+1}``, ``v_{k+1}`` and ``qacc_warmstart = a_k``),
   ``sensordata`` (the IMU and everything the truth needs at ``q_k, v_k, a_k``: see
   :data:`loadtwin.twin.mjcf.SENSORS`), ``qfrc_constraint`` (the rod forces), the hydraulic
   state ``p_k`` and line flows, the payload;
6. the hydraulics advance to ``p_{k+1}`` with ``v_{k+1}`` (symplectic coupling).

After a block: the sensor models (sample-and-hold, latency, noise, quantization) and the truth
channels, vectorized; the companion ``mj_inverse`` once per sample (its payload following the
run's); the divergence checks. The rows do not depend on the block length (tested): the same
seed gives the same log for ``run()``, ``run(on_sample=...)`` and ``samples()``.

Divergence (NaN, |qvel| runaway, loop error > 5 mm, MuJoCo's bad-acceleration warning,
non-finite pressures) raises :class:`~loadtwin.errors.SimulationDivergedError` with the time and
the quantity of the first bad step; no log is written (logs are written only after a complete
run, atomically).
"""

from __future__ import annotations

import copy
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
from loadtwin.twin.mjcf import (
    WHEELS,
    InitialState,
    TwinModel,
    batched_companion,
    build_model,
    heap_inertia,
)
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
STREAM_BLOCK = 100
"""Steps per block of :meth:`Twin.samples` (100 ms at 1 ms: the latency a streaming consumer sees
between the simulation and a row; a payload change or arm lock made between samples takes effect
at the next block)."""
RUN_BLOCK = 1000
"""Steps per block of :meth:`Twin.run` without a callback."""
COMPANION_BATCH = 100
"""Samples per ``mj_inverse`` of the batched companion (that many copies in one model)."""
COMPANION_MIN_BATCH = 16
"""Shorter blocks use the single companion, sample by sample."""

_C = {name: i for i, name in enumerate(COLUMNS)}
_STATE_SPEC = (
    mujoco.mjtState.mjSTATE_TIME
    | mujoco.mjtState.mjSTATE_QPOS
    | mujoco.mjtState.mjSTATE_QVEL
    | mujoco.mjtState.mjSTATE_WARMSTART
)
_CSTATE_SPEC = mujoco.mjtState.mjSTATE_QPOS | mujoco.mjtState.mjSTATE_QVEL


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
        seed: Seed of the sensor noise and, unless ``build_seed`` is given, of the perturbation
            (same seeds ⇒ identical log).
        build_seed: Seed of the machine as built (the perturbation from the drawing); default
            ``seed``. Logs of one tractor share it, whatever their noise seed.
        ideal: The 3R model's assumptions (``Effects.ideal()``).
        perturb: Simulate the machine as built (within ``[twin.tolerances]``); off: the drawing.
        effects: Fine-grained switches (overrides ``ideal``; ``perturb=False`` still applies).
        dt: MuJoCo time step [s] (the log is sampled every step).
        payload_point: Payload COG (x, z) in the implement frame [m]; default the scenario's,
            else the machine's ``loader.implement.payload_point``.
        overrides: Top-level scenario fields to change (``{"slope_pitch": 0.1}``).

    Attributes:
        stream_block: Steps per block of :meth:`samples` (default :data:`STREAM_BLOCK`; 1 makes
            a :meth:`set_payload` or :meth:`lock_arm` between two samples act on the very next
            step, at the cost of speed).
    """

    def __init__(
        self,
        machine: str | Path | Machine = "reference",
        scenario: str | Path | Scenario = "hold",
        *,
        payload: float | None = None,
        seed: int = 0,
        build_seed: int | None = None,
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
        self.build_seed = self.seed if build_seed is None else int(build_seed)
        self.dt = float(dt)
        self.machine_nominal = _with_ballast(self.nominal, sc)
        if eff.perturbation:
            self.machine, self.deltas = perturb_with_deltas(self.machine_nominal, self.build_seed)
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
            front_wheels=sc.front_wheels,
        )
        self.tm: TwinModel = build_model(self.machine, eff, self.initial, self.dt)
        self.model = self.tm.model
        self.data = self.tm.new_data()
        self.cmodel = self.tm.companion
        self.cdata = mujoco.MjData(self.cmodel)
        self._scratch = mujoco.MjData(self.model)
        hyd = self.machine.twin.hydraulics
        ld = self.machine.spec.loader
        self.hyd_arm = CylinderHydraulics(
            ld.arm_cylinder,
            hyd,
            c_hc=self.machine.twin.damping.arm_cylinder,
            damping=eff.damping,
            friction=eff.friction,
            line_loss=eff.line_loss,
        )
        self.hyd_imp = CylinderHydraulics(
            ld.implement_cylinder,
            hyd,
            c_hc=self.machine.twin.damping.implement_cylinder,
            damping=eff.damping,
            friction=eff.friction,
            line_loss=eff.line_loss,
        )
        self.sensors = SensorSuite(
            self.nominal,
            self.dt,
            self.seed,
            build_seed=self.build_seed,
            noise=eff.sensor_noise,
            timing=eff.sensor_timing,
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
        self.fz = [0.0, 0.0, 0.0, 0.0]
        self.stream_block = STREAM_BLOCK
        self._cap = 0
        self._cb: _BatchedCompanion | None = None
        self._pm_events: list[tuple[int, float]] = [(0, self.payload_mass)]
        self._row = 0

    # ---------------------------------------------------------------------------------------
    def _setup_indices(self) -> None:
        tm = self.tm
        m = self.model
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
        self._geom_to_wheel = [self.geom_wheel.get(g, -1) for g in range(m.ngeom)]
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
        assert cm.nq == nb + 2 and cm.nv == nbv + 2, (cm.nq, cm.nv)
        self._cq_idx = np.array([*main_base, self.q_arm, self.q_imp])
        self._cv_idx = np.array([*main_base_v, self.v_arm, self.v_imp])
        self._c_tau = (nbv, nbv + 1)
        self.cb_pl = mujoco.mj_name2id(cm, mujoco.mjtObj.mjOBJ_BODY, "payload")
        # ancestors of the payload (for the cheap subtree-mass update)
        self._anc = self._ancestors(m, self.b_pl)
        self._canc = self._ancestors(cm, self.cb_pl)
        # the companion's subtree masses without the payload (its payload is set per sample)
        self._c_sub0 = cm.body_subtreemass[self._canc] - cm.body_mass[self.cb_pl]
        self._c_mass = float(cm.body_mass[self.cb_pl])
        # state rows of mj_getState(TIME | QPOS | QVEL | WARMSTART)
        nq, nv = m.nq, m.nv
        assert mujoco.mj_stateSize(m, _STATE_SPEC) == 1 + nq + 2 * nv
        self._sq = slice(1, 1 + nq)
        self._sv = slice(1 + nq, 1 + nq + nv)
        self._sa = slice(1 + nq + nv, 1 + nq + 2 * nv)
        sa = tm.sensors
        self._s = {k: v[0] for k, v in sa.items()}
        self._s_rl = sa["contact_rl"][0]  # normal force (contact frame, first component)
        self._s_rr = sa["contact_rr"][0]
        # rod slide limits: MuJoCo's limit row pushes +f at the lower limit, −f at the upper
        self._mid_la = 0.5 * float(sum(m.jnt_range[m.dof_jntid[self.v_la]]))
        self._mid_li = 0.5 * float(sum(m.jnt_range[m.dof_jntid[self.v_li]]))
        self._row_maps()

    @staticmethod
    def _ancestors(m: mujoco.MjModel, b: int) -> list[int]:
        out = []
        while True:
            out.append(b)
            if b == 0:
                return out
            b = int(m.body_parentid[b])

    # --- payload --------------------------------------------------------------------------
    def _payload_inertia(self, mass: float) -> list[float]:
        per = self.initial.payload_inertia if self.effects.payload_offset else (0.0, 0.0, 0.0)
        return [mass * v for v in per]

    def set_payload(self, mass: float, *, exact: bool = True) -> None:
        """Change the payload mass [kg] during a run (fill, dump, growth).

        The payload body's ``body_mass`` and ``body_inertia`` are edited in the main model
        (and, sample by sample as the log rows are made, in the companion); the derived
        ``body_subtreemass`` of its ancestors is updated (``exact``: by ``mj_setConst`` on a
        scratch MjData, which also refreshes the constraint solver's inverse weights;
        otherwise incrementally, for gradual growth).
        """
        mass = max(float(mass), 0.0)
        dm = mass - self.payload_mass
        if dm == 0.0:
            return
        m, b = self.model, self.b_pl
        m.body_mass[b] = mass
        m.body_inertia[b] = self._payload_inertia(mass)
        if exact:
            mujoco.mj_setConst(m, self._scratch)
        else:
            m.body_subtreemass[self._anc] += dm
        self.payload_mass = mass
        self._pm_events.append((self._row, mass))

    def _companion_payload(self, mass: float) -> None:
        cm, b = self.cmodel, self.cb_pl
        cm.body_mass[b] = mass
        cm.body_inertia[b] = self._payload_inertia(mass)
        cm.body_subtreemass[self._canc] = self._c_sub0 + mass
        self._c_mass = mass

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
        if self.payload_mass != self._c_mass:
            self._companion_payload(self.payload_mass)
        fa, fi = self._static_forces()
        self.hyd_arm.set_holding(fa)
        self.hyd_imp.set_holding(fi)
        self.runner = _Runner(self)
        n_settle = round(SETTLE_TIME / self.dt)
        for _ in range(n_settle):
            self._settle_step()
        self.data.time = 0.0
        self.k = 0
        self.max_loop_error = [0.0, 0.0]
        if self._cb is None:
            self._cb = _BatchedCompanion(self)
        self._started = True
        self._k_next = 0
        self._levers = (0.0, 0.0)

    def _settle_step(self) -> None:
        """One step with the levers neutral, nothing recorded (before t = 0)."""
        m, d = self.model, self.data
        ha, hi = self.hyd_arm, self.hyd_imp
        mujoco.mj_step1(m, d)
        qv = self._qvel
        self._qfrc[self.v_la] = ha.force(qv.item(self.v_la))
        self._qfrc[self.v_li] = hi.force(qv.item(self.v_li))
        mujoco.mj_step2(m, d)
        qp = self._qpos
        ha.step(self.dt, 0.0, qp.item(self.q_la), qv.item(self.v_la))
        hi.step(self.dt, 0.0, qp.item(self.q_li), qv.item(self.v_li))
        ep = d.efc_pos[:6]
        e_a, e_i = float(np.linalg.norm(ep[:3])), float(np.linalg.norm(ep[3:6]))
        where = self._first_failure_scalar(e_a, e_i)
        vmax = float(np.max(np.abs(qv)))
        if where is None and not (vmax < QVEL_DIVERGED):
            where = self._joint_failure(qv)
        if where is not None:
            raise SimulationDivergedError(0.0, *where)

    def _first_failure_scalar(self, e_a: float, e_i: float) -> tuple[str, str] | None:
        if not (e_a < LOOP_ERROR_DIVERGED):
            return "equality arm_loop", f"loop error {e_a * 1e3:.3g} mm"
        if not (e_i < LOOP_ERROR_DIVERGED):
            return "equality imp_loop", f"loop error {e_i * 1e3:.3g} mm"
        lim = PRESSURE_DIVERGED
        for name, h in (("hydraulics arm", self.hyd_arm), ("hydraulics implement", self.hyd_imp)):
            pc, pr = h.p_cap, h.p_rod
            if not (abs(pc) < lim and abs(pr) < lim):
                return name, f"pressures {pc:.3g}, {pr:.3g} Pa"
        return None

    def _joint_failure(self, qv: np.ndarray) -> tuple[str, str]:
        vmax = float(np.max(np.abs(qv))) if np.all(np.isfinite(qv)) else math.nan
        j = int(np.argmax(np.abs(np.nan_to_num(qv, nan=np.inf))))
        jid = int(self.model.dof_jntid[j])
        jn = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, jid)
        return f"joint {jn}", f"|qvel| = {vmax:.3g}"

    # --- the block loop ---------------------------------------------------------------------
    def _views(self) -> None:
        """Cache the fixed-size MjData arrays (views into MjData's own buffers)."""
        d = self.data
        self._qpos, self._qvel = d.qpos, d.qvel
        self._qfrc = d.qfrc_applied

    def _buffers(self, n: int) -> None:
        """Preallocated record arrays for blocks of up to n steps (and views of their rows)."""
        if n <= self._cap:
            return
        m, cm = self.model, self.cmodel
        self._cap = n
        self._b_state = np.zeros((n + 1, mujoco.mj_stateSize(m, _STATE_SPEC)))
        self._b_sd = np.zeros((n, m.nsensordata))
        self._b_tau = np.zeros((n, cm.nv))
        self._r_state = list(self._b_state)
        self._b_flat = [0.0] * (6 * n)  # per step: 4 port pressures, 2 rod constraint forces

    def _simulate(self, n: int) -> tuple[int, int | None]:
        """Step the physics up to n steps from ``_k_next``, recording the raw state.

        Returns:
            (steps done, index of a step whose pressures diverged or None). Fewer than n steps
            when the scenario stops (rear lift-off) or the hydraulics diverge.
        """
        self._buffers(n)
        m, d = self.model, self.data
        r_st, sdb, fl = self._r_state, self._b_sd, self._b_flat
        step1, step2, get_state = mujoco.mj_step1, mujoco.mj_step2, mujoco.mj_getState
        spec = _STATE_SPEC
        sd, qc = d.sensordata, d.qfrc_constraint
        qp, qv, qfrc = self._qpos, self._qvel, self._qfrc
        q_la, q_li, v_la, v_li = self.q_la, self.q_li, self.v_la, self.v_li
        ha, hi = self.hyd_arm, self.hyd_imp
        sa_, si_ = ha.step_force, hi.step_force
        runner = self.runner
        every = CONTROL_EVERY
        dt = self.dt
        lim = PRESSURE_DIVERGED
        s_rl, s_rr = self._s_rl, self._s_rr
        k0 = self._k_next
        la, li = self._levers
        watch = runner.watch
        self._pm_events = [(0, self.payload_mass)]
        get_state(m, d, r_st[0], spec)  # the state before the first step
        # rod forces and port pressures at the first step (from the current state)
        fa = ha.force(qv.item(v_la))
        fi = hi.force(qv.item(v_li))
        pca, pra = ha.port_pressures()
        pci, pri = hi.port_pressures()
        # A circuit whose state went bad between blocks (a callback, a restored state) is named
        # before its force enters MuJoCo: once a non-finite force is applied, the bad state
        # spreads through the multibody to every joint and the other circuit within the same
        # step (MuJoCo >= 4.1 no longer resets on it), and the cause could not be told apart.
        if not (-lim < pca < lim and -lim < pra < lim and -lim < pci < lim and -lim < pri < lim):
            where = self._first_failure_scalar(0.0, 0.0) or ("hydraulics", "pressures")
            raise SimulationDivergedError(k0 * dt, *where)
        cnt = k0 % every
        cnt = 0 if cnt == 0 else every - cnt  # steps to the next control step
        done = 0
        fail = None
        for i in range(n):
            if cnt == 0:
                cnt = every
                self._row = i
                la, li, stop = runner.control((k0 + i) * dt, every * dt)
                if stop:
                    break
                watch = runner.watch
            cnt -= 1
            step1(m, d)
            qfrc[v_la] = fa
            qfrc[v_li] = fi
            step2(m, d)
            get_state(m, d, r_st[i + 1], spec)
            sdb[i] = sd
            j = 6 * i
            fl[j] = pca
            fl[j + 1] = pra
            fl[j + 2] = pci
            fl[j + 3] = pri
            fl[j + 4] = qc.item(v_la)
            fl[j + 5] = qc.item(v_li)
            fa, pca, pra = sa_(dt, la, qp.item(q_la), qv.item(v_la))
            fi, pci, pri = si_(dt, li, qp.item(q_li), qv.item(v_li))
            done = i + 1
            if not (
                -lim < pca < lim and -lim < pra < lim and -lim < pci < lim and -lim < pri < lim
            ):
                fail = i
                break
            if watch:
                if sd.item(s_rl) < LIFTOFF_FORCE and sd.item(s_rr) < LIFTOFF_FORCE:
                    runner.lift_count += 1
                    if runner.lift_count >= LIFTOFF_STEPS and self.liftoff_time is None:
                        self.liftoff_time = (k0 + i) * dt - (LIFTOFF_STEPS - 1) * dt
                        runner.stop = True
                        break
                else:
                    runner.lift_count = 0
        self._row = done
        self._k_next = k0 + done
        self._levers = (la, li)
        if done:
            self.k = k0 + done - 1
        return done, fail

    # --- rows from the record -----------------------------------------------------------------
    def _row_maps(self) -> None:
        """Index arrays for the vectorized row assembly."""
        s = self._s
        direct = {"true_theta4": s["q_implement"]}
        for j, ax in enumerate("xyz"):
            direct[f"true_cog_{ax}"] = s["com"] + j
            direct[f"true_chassis_{ax}"] = s["chassis_pos"] + j
        for w in WHEELS:
            direct[f"true_fz_{w}"] = s[f"contact_{w}"]  # the normal component
        self._dst = np.array([_C[k] for k in direct])
        self._src = np.array(list(direct.values()))
        a, b = [], []
        for rod, pin in (("arm_pin_rod", "arm_pin_arm"), ("imp_pin_rod", "imp_pin_imp")):
            a += [s[rod] + j for j in range(3)]
            b += [s[pin] + j for j in range(3)]
        self._pins = np.array(a + b)
        self._ang_src = np.array([s["q_arm"], s["q_implement"]])
        axes = ("chassis_xaxis", "chassis_yaxis", "chassis_zaxis", "axle_yaxis", "axle_zaxis")
        self._att = np.array([s[a] + 2 for a in axes])  # the z components
        self._lim = np.array([s["arm_rod_limit"], s["imp_rod_limit"]])
        self._mid = np.array([self._mid_la, self._mid_li])
        self._qrod = np.array([self.q_la, self.q_li])
        assert s["imu_gyro"] == s["imu_acc"] + 3

    def _rows(self, k0: int, n: int, fail: int | None) -> tuple[np.ndarray, Exception | None]:
        """The log rows of steps ``k0 … k0+n−1`` from the record (and a divergence, if any:
        the rows before the first bad step are returned with it)."""
        s = self._s
        st = self._b_state[: n + 1]
        sd = self._b_sd[:n]
        err = self._divergence(k0, n, fail, st, sd)
        exc = None
        if err is not None:
            n, exc = err
            st, sd = st[: n + 1], sd[:n]
        out = np.empty((n, len(COLUMNS)))
        if n == 0:
            return out, exc
        q = st[:n, self._sq]
        v = st[:n, self._sv]
        a = st[1 : n + 1, self._sa]
        flat = np.array(self._b_flat[: 6 * n]).reshape(n, 6)
        # the IMUs' truth: attitude from the frame axes (xmat: R20 = x axis z, R21 = y axis z,
        # R22 = z axis z), the IMU sensors, the axle's roll
        att = sd[:, self._att]
        imu = np.empty((n, 9))
        pitch = np.arcsin(np.maximum(np.minimum(-att[:, 0], 1.0), -1.0), out=imu[:, 0])
        roll = np.arctan2(att[:, 1], att[:, 2], out=imu[:, 1])
        imu[:, 2:8] = sd[:, s["imu_acc"] : s["imu_acc"] + 6]
        np.arctan2(att[:, 3], att[:, 4], out=imu[:, 8])
        ang = sd[:, self._ang_src]
        phi = ang[:, 0]
        out[:, 0] = np.arange(k0, k0 + n) * self.dt
        out[:, 1 : 1 + len(SENSOR_NAMES)] = self.sensors.process(k0, flat[:, :4], ang, imu)
        # --- ground truth, all from MuJoCo ---
        pm = np.empty(n)
        ev = self._pm_events
        for (i, mass), nxt in zip(ev, [*ev[1:], (n, 0.0)], strict=True):
            pm[i : nxt[0]] = mass
        bt = self.beta_true
        out[:, self._dst] = sd[:, self._src]
        out[:, _C["true_payload_mass"]] = pm
        out[:, _C["true_theta2"]] = bt - pitch
        out[:, _C["true_theta3"]] = phi - bt
        out[:, _C["true_pitch"]] = pitch
        out[:, _C["true_roll"]] = roll
        # rod force = the connect's force on the rod pin along the barrel axis (pushing +):
        # qfrc_constraint of the rod's slide = (connect, projected on the slide axis) + the
        # slide's own limit row (+f at the lower limit, −f at the upper)
        f = -flat[:, 4:6]
        lim = sd[:, self._lim]
        if lim.any():  # a rod at its stroke end
            f += np.where(q[:, self._qrod] < self._mid, 1.0, -1.0) * lim
        out[:, _C["true_f_arm"] : _C["true_f_imp"] + 1] = f
        tau = self._companion(q, v, a, pm)
        out[:, _C["true_tau_arm"]] = tau[:, self._c_tau[0]]
        out[:, _C["true_tau_imp"]] = tau[:, self._c_tau[1]]
        self.fz = out[-1, _C["true_fz_fl"] : _C["true_fz_rr"] + 1].tolist()
        return out, exc

    def _companion(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, pm: np.ndarray) -> np.ndarray:
        """Ideal joint torques: the companion's ``mj_inverse`` at each sample's chassis and
        loader state, with the payload the main model had at that sample. Batches of
        :data:`COMPANION_BATCH` samples go through one ``mj_inverse`` of the batched companion
        (that many independent copies); short blocks through the single companion."""
        n = len(q)
        tau = self._b_tau[:n]
        cq = q[:, self._cq_idx]
        cv = v[:, self._cv_idx]
        ca = a[:, self._cv_idx]
        if n < COMPANION_MIN_BATCH:
            cm, cd = self.cmodel, self.cdata
            cqpos, cqvel, cqacc, cinv = cd.qpos, cd.qvel, cd.qacc, cd.qfrc_inverse
            inverse = mujoco.mj_inverse
            for i in range(n):
                if pm[i] != self._c_mass:
                    self._companion_payload(float(pm[i]))
                cqpos[:] = cq[i]
                cqvel[:] = cv[i]
                cqacc[:] = ca[i]
                inverse(cm, cd)
                tau[i] = cinv
            return tau
        if self._cb is None:
            self._cb = _BatchedCompanion(self)
        cb = self._cb
        for i0 in range(0, n, COMPANION_BATCH):
            i1 = min(i0 + COMPANION_BATCH, n)
            tau[i0:i1] = cb.inverse(cq[i0:i1], cv[i0:i1], ca[i0:i1], pm[i0:i1])
        return tau

    def _divergence(
        self, k0: int, n: int, fail: int | None, st: np.ndarray, sd: np.ndarray
    ) -> tuple[int, Exception] | None:
        """The first bad step of the block (loop error, pressures, |qvel|, MuJoCo's reset on a
        bad state), as (row, exception), or None."""
        if n == 0:
            return None
        pins = sd[:, self._pins]
        d = pins[:, :6] - pins[:, 6:]
        e2 = (d * d).reshape(n, 2, 3).sum(axis=2)  # squared loop errors (n, 2) = |efc_pos|²
        m_ok = n if fail is None else fail + 1
        emax = np.fmax.reduce(e2[:m_ok], axis=0).tolist()
        mle = self.max_loop_error
        mle[0] = max(mle[0], math.sqrt(emax[0]))
        mle[1] = max(mle[1], math.sqrt(emax[1]))
        v_after = st[1 : n + 1, self._sv]
        # MuJoCo resets the state (time 0) after a bad qpos/qvel/qacc: the clock falls behind
        reset = not (st[n, 0] > st[0, 0] + (n - 0.5) * self.dt)
        if (
            fail is None
            and not reset
            and float(e2.max()) < LOOP_ERROR_DIVERGED**2
            and float(v_after.max()) < QVEL_DIVERGED
            and float(v_after.min()) > -QVEL_DIVERGED
        ):
            return None
        e = np.sqrt(e2)
        with np.errstate(invalid="ignore"):
            bad_loop = ~np.all(e < LOOP_ERROR_DIVERGED, axis=1)
            bad_v = ~np.all(np.abs(v_after) < QVEL_DIVERGED, axis=1)
            bad_t = ~(st[1 : n + 1, 0] > st[:n, 0])
        cand = [int(np.flatnonzero(x)[0]) for x in (bad_loop, bad_v, bad_t) if x.any()]
        if fail is not None:
            cand.append(fail)
        if not cand:
            return None
        i = min(cand)
        t = (k0 + i) * self.dt
        if bad_loop[i]:
            if not (e[i, 0] < LOOP_ERROR_DIVERGED):
                where = ("equality arm_loop", f"loop error {e[i, 0] * 1e3:.3g} mm")
            else:
                where = ("equality imp_loop", f"loop error {e[i, 1] * 1e3:.3g} mm")
        elif i == fail:
            where = self._first_failure_scalar(0.0, 0.0) or ("hydraulics", "pressures")
        else:
            where = self._joint_failure(st[i + 1, self._sv] if bad_v[i] else st[i, self._sv])
        return i, SimulationDivergedError(t, *where)

    # --- running ------------------------------------------------------------------------------
    def _blocks(self, duration: float | None, block: int) -> Iterator[np.ndarray]:
        """Run the scenario in blocks of ``block`` steps; yield each block's rows (n, columns)."""
        self.start()
        dur = self.scenario.duration if duration is None else float(duration)
        n_total = round(dur / self.dt)
        runner = self.runner
        left = n_total
        while left > 0 and not runner.stop:
            k0 = self._k_next
            done, fail = self._simulate(min(block, left))
            rows, exc = self._rows(k0, done, fail)
            if len(rows):
                yield rows
            if exc is not None:
                raise exc
            if done == 0:
                break
            left -= done
        runner.finish(self.k * self.dt)

    def samples(self, duration: float | None = None) -> Iterator[list[float]]:
        """Run the scenario and yield each sample as a row in :data:`COLUMNS` order.

        ``duration`` [s] defaults to the scenario's. A later call continues where the previous
        one stopped (the demo can pull the run in pieces); after the last phase the levers are
        neutral and the machine holds. A run that met its phase's ``until`` stops for good.
        The rows are made in blocks of :attr:`stream_block` steps (100 ms): a row is at most one
        block behind the simulation.
        """
        for rows in self._blocks(duration, max(int(self.stream_block), 1)):
            yield from rows.tolist()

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
            on_sample: Called with each sample as ``{column: value}`` while the run goes on
                (the run then goes sample by sample, so that the callback may change the twin,
                e.g. :meth:`set_payload`, before the next step).
            realtime: Pace the loop at wall-clock speed.
            progress: tqdm progress bar on stderr.
        """
        dur = self.scenario.duration if duration is None else float(duration)
        n = round(dur / self.dt)
        blocks: list[np.ndarray] = []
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
        block = 1 if on_sample is not None else (10 if realtime else RUN_BLOCK)
        count = 0
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        for rows in self._blocks(dur, block):
            blocks.append(rows)
            if on_sample is not None:
                for row in rows.tolist():
                    on_sample(dict(zip(COLUMNS, row, strict=True)))
            count += len(rows)
            if realtime:
                lag = float(rows[-1, 0]) - (time.perf_counter() - wall0)
                if lag > 0:
                    time.sleep(lag)
            if bar is not None:
                bar.update(len(rows))
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        if bar is not None:
            bar.close()
        data = np.concatenate(blocks) if blocks else np.empty((0, len(COLUMNS)))
        df = pd.DataFrame(data, columns=list(COLUMNS))
        sim_time = count * self.dt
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
            "machine_twin": self.nominal.twin.model_dump(mode="json"),
            "perturbation": (
                {
                    "seed": self.build_seed,
                    "tolerances": self.machine_nominal.twin.tolerances.model_dump(),
                    "deltas": self.deltas,
                }
                if self.effects.perturbation
                else None
            ),
            "scenario": self.scenario.name,
            "scenario_content": self.scenario.to_dict(),
            "seed": self.seed,
            "build_seed": self.build_seed,
            "ideal": self.effects.is_ideal,
            "effects": self.effects.to_dict(),
            "dt": self.dt,
            "payload_point": list(self.payload_point),
            "max_loop_error_m": max(self.max_loop_error),
            "max_loop_error_arm_m": self.max_loop_error[0],
            "max_loop_error_implement_m": self.max_loop_error[1],
            "pressure_offsets_pa": self.sensors.pressure_offsets,
            "pressure_offsets_built_pa": self.sensors.pressure_offsets_built,
            "pressure_drift_pa": self.sensors.pressure_drift,
            "static_wheel_loads_n": {k: float(v) for k, v in st.get("wheel_loads", {}).items()},
            "total_mass_kg": float(st.get("mass", 0.0)),
            "phases": self.phase_log,
            "rear_liftoff_time": self.liftoff_time,
            "payload_final_kg": self.payload_mass,
        }


_BATCHED: dict[tuple[str, int], mujoco.MjModel] = {}


def _batched_model(companion_xml: str, n: int) -> mujoco.MjModel:
    """A fresh copy of the compiled batched companion (compiled once per companion)."""
    key = (companion_xml, n)
    if key not in _BATCHED:
        if len(_BATCHED) >= 8:
            _BATCHED.pop(next(iter(_BATCHED)))
        _BATCHED[key] = mujoco.MjModel.from_xml_string(batched_companion(companion_xml, n))
    return copy.copy(_BATCHED[key])


class _BatchedCompanion:
    """:data:`COMPANION_BATCH` copies of the companion in one model (see
    :func:`loadtwin.twin.mjcf.batched_companion`), each with its own payload."""

    def __init__(self, tw: Twin) -> None:
        n = COMPANION_BATCH
        cm = tw.cmodel
        self.m = _batched_model(tw.tm.companion_xml, n)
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
        anc = [tw._ancestors(m, int(b))[:-1] for b in self.pid]  # without the world body
        self.anc = np.array(anc)
        self.pm = m.body_mass[self.pid].copy()
        self.sub0 = m.body_subtreemass[self.anc] - self.pm[:, None]
        self.world0 = float(m.body_subtreemass[0] - self.pm.sum())
        per = tw.initial.payload_inertia if tw.effects.payload_offset else (0.0, 0.0, 0.0)
        self.per = np.array(per, dtype=float)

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
        hyd = twin.machine.twin.hydraulics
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

    @property
    def watch(self) -> bool:
        """Whether the run loop must watch for the rear lift-off (the phase's ``until``; the
        loop counts the steps with both rear tyres below LIFTOFF_FORCE in ``lift_count``)."""
        ph = self.ph
        return ph is not None and ph.until == "rear_liftoff"

    def finish(self, t: float) -> None:
        if self.tw.phase_log and self.tw.phase_log[-1]["t_end"] is None:
            self.tw.phase_log[-1]["t_end"] = t


def simulate(
    scenario: str | Path | Scenario,
    machine: str | Path | Machine = "reference",
    *,
    payload: float | None = None,
    seed: int = 0,
    build_seed: int | None = None,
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
        build_seed=build_seed,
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
