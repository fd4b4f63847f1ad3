"""The twin's stepper: the physics hot loop (MuJoCo + hydraulics), settling, the raw record.

One MuJoCo step (``dt``) per log sample. :meth:`Stepper.simulate` steps a block and records
the raw simulated state into preallocated arrays (:class:`Record`); the log rows are made from
that record afterwards (:mod:`loadtwin.twin.truth`). Order inside a step ``k`` (time ``t_k``):

1. the scenario controller sets the levers and payload for ``t_k`` (every
   :data:`CONTROL_EVERY` steps);
2. ``mj_step1`` (positions, velocities, contacts, constraint rows at ``q_k, v_k``);
3. the cylinder rod forces from the pressures ``p_k`` and speeds ``v_k`` go into
   ``qfrc_applied`` of the two slide joints;
4. ``mj_step2`` (accelerations ``a_k``, constraint forces, sensors; integrates to ``k+1``);
5. recorded: ``mj_getState`` (time, ``q_{k+1}``, ``v_{k+1}`` and ``qacc_warmstart = a_k``),
   ``sensordata`` (see :data:`loadtwin.twin.mjcf.SENSORS`), the port pressures of ``p_k`` and
   the rods' ``qfrc_constraint``; payload changes as (row, mass) events;
6. the hydraulics advance to ``p_{k+1}`` with ``v_{k+1}`` (symplectic coupling).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from loadtwin.errors import SimulationDivergedError
from loadtwin.twin.controller import ScenarioController
from loadtwin.twin.divergence import PRESSURE_DIVERGED, DivergenceChecks
from loadtwin.twin.hydraulics import CylinderHydraulics
from loadtwin.twin.layout import STATE_SPEC, Layout
from loadtwin.twin.spec import WHEELS
from loadtwin.twin.tyres import TyreLaw

LIFTOFF_FORCE = 1.0  # [N] a rear tyre below this has lost contact
LIFTOFF_STEPS = 20
LIFTOFF_MEAN_STEPS = 100
LIFTOFF_MEAN_FORCE = 200.0
"""``until = "wheel_liftoff"`` (a driving scenario): a tyre has lifted off when its load
averaged over the last 100 steps (0.1 s) is below 200 N (about 1 % of a wheel's static load);
the lift-off instant is the start of that window (the earliest the load can have vanished:
a lead time measured from it is not overstated). The mean, not the instant force: MuJoCo's
soft contact makes a lightly loaded tyre that slides sideways chatter (force zero on most
steps, a few kN on the others) while it still carries load on average (measured in the turn
on the side slope: the rear tyre's mean load fell for seconds, chattering, before it stayed
at zero)."""
CONTROL_EVERY = 10
"""The operator's levers (the scenario's position controller) update every 10 steps (100 Hz,
a CAN joystick's rate); the valve spool lag (50 ms) smooths the steps."""


class Record:
    """Preallocated record of a block of up to ``capacity`` steps (grown on demand).

    Attributes:
        state: ``mj_getState`` rows (capacity + 1, the state before the first step first).
        sensordata: ``sensordata`` after each step (capacity, nsensordata).
        flat: Per step: the 4 port pressures (arm cap, rod, implement cap, rod) [Pa] the step
            ran with, then the 2 rod slides' ``qfrc_constraint`` [N] (a flat list).
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.capacity = 0
        self.state = np.zeros((1, mujoco.mj_stateSize(model, STATE_SPEC)))
        self.sensordata = np.zeros((0, model.nsensordata))
        self.state_rows: list[np.ndarray] = []
        self.flat: list[float] = []

    def reserve(self, n: int) -> None:
        """Room for blocks of up to n steps."""
        if n <= self.capacity:
            return
        m = self.model
        self.capacity = n
        self.state = np.zeros((n + 1, mujoco.mj_stateSize(m, STATE_SPEC)))
        self.sensordata = np.zeros((n, m.nsensordata))
        self.state_rows = list(self.state)
        self.flat = [0.0] * (6 * n)


class Stepper:
    """Steps the main model with the two hydraulic circuits and records each step.

    Args:
        model, data: The main model and its data.
        layout: Its indices.
        hyd_arm, hyd_imp: The circuits.
        checks: The divergence checks.
        dt: Time step [s].
        payload_inertia: The payload's principal moments per kg [m²] (0 for a point mass).
        payload_mass: The payload at the start [kg].
        tyres: The progressive tyres' radial law (:class:`loadtwin.twin.tyres.TyreLaw`), applied
            every step after ``mj_step1``; None for MuJoCo's linear joint springs.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        layout: Layout,
        hyd_arm: CylinderHydraulics,
        hyd_imp: CylinderHydraulics,
        checks: DivergenceChecks,
        dt: float,
        payload_inertia: Sequence[float],
        payload_mass: float,
        tyres: TyreLaw | None = None,
    ) -> None:
        self.model, self.data, self.layout = model, data, layout
        self.hyd_arm, self.hyd_imp = hyd_arm, hyd_imp
        self.checks = checks
        self.dt = dt
        self.payload_inertia = tuple(payload_inertia)
        self.payload_mass = payload_mass
        self.payload_events: list[tuple[int, float]] = [(0, payload_mass)]
        """Payload changes of the current block: (row from which it holds, mass [kg])."""
        self.row = 0
        """Row of the current block the next payload change acts from."""
        self.record = Record(model)
        self.k = 0
        """Index of the last step done."""
        self.k_next = 0
        """Index of the next step."""
        self.levers = (0.0, 0.0)
        self.liftoff_time: float | None = None
        """When the watched lift-off happened [s] (the phase's ``until``), or None."""
        self.liftoff_wheel = ""
        """Which tyre lifted for ``until = "wheel_liftoff"`` (the last one seen off)."""
        self._rings = {n: [1e9] * LIFTOFF_MEAN_STEPS for n in WHEELS}
        self._sums = dict.fromkeys(WHEELS, 1e9 * LIFTOFF_MEAN_STEPS)
        self._ring_i = 0
        self.watched = [(n, layout.sensor[f"contact_{n}"]) for n in WHEELS]
        """``(wheel, sensordata address)`` of the tyres ``"wheel_liftoff"`` watches (all; a
        rut's wheel is taken out by the twin)."""
        self._scratch = mujoco.MjData(model)
        self.tyres = tyres
        self._blend: tuple[float, Sequence[tuple[int, float]]] | None = None

    # --- payload and arm lock ------------------------------------------------------------------
    def set_payload(self, mass: float, *, exact: bool = True) -> None:
        """Change the payload mass [kg]: ``body_mass`` and ``body_inertia`` of the payload
        body; the derived ``body_subtreemass`` of its ancestors by ``mj_setConst`` on a scratch
        MjData (``exact``, also refreshing the solver's inverse weights) or incrementally."""
        mass = max(float(mass), 0.0)
        dm = mass - self.payload_mass
        if dm == 0.0:
            return
        m, b = self.model, self.layout.body_payload
        m.body_mass[b] = mass
        m.body_inertia[b] = [mass * v for v in self.payload_inertia]
        if exact:
            mujoco.mj_setConst(m, self._scratch)
        else:
            m.body_subtreemass[self.layout.payload_ancestors] += dm
        self.payload_mass = mass
        self.payload_events.append((self.row, mass))

    def lock_arm(self, on: bool) -> None:
        """Hold the arm joint rigidly at its current angle (joint equality) or release it."""
        d, m, lay = self.data, self.model, self.layout
        if on:
            # joint equality: q − q0 = polycoef[0] (no second joint); q0 is qpos0
            m.eq_data[lay.eq_arm_lock, 0] = d.qpos[lay.qpos_arm] - m.qpos0[lay.qpos_arm]
        d.eq_active[lay.eq_arm_lock] = 1 if on else 0

    # --- settling ---------------------------------------------------------------------------------
    def settle(self, n: int) -> None:
        """n steps with the levers neutral, nothing recorded; then the clock starts at 0."""
        for _ in range(n):
            self._settle_step()
        self.data.time = 0.0
        self.k = 0
        self.k_next = 0
        self.levers = (0.0, 0.0)

    def settle_tyres(
        self, n: int, hold: Sequence[tuple[int, float]], support: Sequence[int]
    ) -> None:
        """n settle steps that find the progressive tyres' rest state (nothing recorded).

        For the first half the tyre joints' forces blend from ``hold`` (``(dof, force [N])``:
        the joint forces holding the drawing pose) into the tyres' own; kinetic damping up to
        three quarters (the ``support`` dofs' velocities, chassis, tyres, axle, suspension,
        zeroed whenever their ``|q̇|²`` passes a peak; not the loader's, whose hydraulics a
        reset jolts); then free settling (:mod:`loadtwin.twin.tyres`)."""
        if self.tyres is None:
            return
        qv = self.data.qvel
        sup = np.asarray(support, dtype=int)
        ramp, relax = max(n // 2, 1), (3 * n) // 4
        prev, rising = 0.0, False
        for k in range(n):
            x = min(k / ramp, 1.0)
            self._blend = (x * x * (3.0 - 2.0 * x), hold) if x < 1.0 else None
            self._settle_step()
            if k < relax:
                v = qv[sup]
                e = float(v @ v)
                if rising and e < prev:
                    qv[sup] = 0.0
                    e = 0.0
                rising, prev = e > prev, e
        self._blend = None
        for j, _ in hold:  # only the tyres' own forces from here on
            self.data.qfrc_applied[j] = 0.0
        self.tyres.apply(self.data.qpos, self.data.qfrc_applied)

    def _settle_step(self) -> None:
        m, d, lay = self.model, self.data, self.layout
        ha, hi = self.hyd_arm, self.hyd_imp
        mujoco.mj_step1(m, d)
        qv = d.qvel
        qfrc = d.qfrc_applied
        if self.tyres is not None:
            if self._blend is not None:
                self.tyres.apply_blend(d.qpos, qfrc, *self._blend)
            else:
                self.tyres.apply(d.qpos, qfrc)
        qfrc[lay.dof_arm_rod] = ha.force(qv.item(lay.dof_arm_rod))
        qfrc[lay.dof_imp_rod] = hi.force(qv.item(lay.dof_imp_rod))
        mujoco.mj_step2(m, d)
        qp = d.qpos
        ha.step(self.dt, 0.0, qp.item(lay.qpos_arm_rod), qv.item(lay.dof_arm_rod))
        hi.step(self.dt, 0.0, qp.item(lay.qpos_imp_rod), qv.item(lay.dof_imp_rod))
        self.checks.settle_step(d.efc_pos, qv)

    # --- the block loop -----------------------------------------------------------------------
    def simulate(self, n: int, controller: ScenarioController) -> tuple[int, int | None]:
        """Step the physics up to n steps from :attr:`k_next`, recording the raw state.

        Returns:
            (steps done, index of a step whose pressures diverged or None). Fewer than n steps
            when the scenario stops (rear lift-off) or the hydraulics diverge.
        """
        rec = self.record
        rec.reserve(n)
        m, d, lay = self.model, self.data, self.layout
        r_st, sdb, fl = rec.state_rows, rec.sensordata, rec.flat
        step1, step2, get_state = mujoco.mj_step1, mujoco.mj_step2, mujoco.mj_getState
        spec = STATE_SPEC
        sd, qc = d.sensordata, d.qfrc_constraint
        qp, qv, qfrc = d.qpos, d.qvel, d.qfrc_applied
        q_la, q_li = lay.qpos_arm_rod, lay.qpos_imp_rod
        v_la, v_li = lay.dof_arm_rod, lay.dof_imp_rod
        ha, hi = self.hyd_arm, self.hyd_imp
        sa_, si_ = ha.step_force, hi.step_force
        every = CONTROL_EVERY
        dt = self.dt
        lim = PRESSURE_DIVERGED
        s_rl, s_rr = lay.contact_rl, lay.contact_rr
        any_of = self.watched
        k0 = self.k_next
        la, li = self.levers
        watch = controller.watch
        tyre = self.tyres.apply if self.tyres is not None else None
        self.payload_events = [(0, self.payload_mass)]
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
            raise SimulationDivergedError(k0 * dt, *self.checks.pressures())
        cnt = k0 % every
        cnt = 0 if cnt == 0 else every - cnt  # steps to the next control step
        done = 0
        fail = None
        for i in range(n):
            if cnt == 0:
                cnt = every
                self.row = i
                la, li, stop = controller.control((k0 + i) * dt, every * dt)
                if stop:
                    break
                watch = controller.watch
            cnt -= 1
            step1(m, d)
            qfrc[v_la] = fa
            qfrc[v_li] = fi
            if tyre is not None:
                tyre(qp, qfrc)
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
                if watch == "rear_liftoff":
                    lifted = sd.item(s_rl) < LIFTOFF_FORCE and sd.item(s_rr) < LIFTOFF_FORCE
                else:  # any tyre whose load over the last LIFTOFF_MEAN_STEPS is ~0
                    lifted = False
                    j = self._ring_i
                    self._ring_i = (j + 1) % LIFTOFF_MEAN_STEPS
                    for w, a in any_of:
                        ring = self._rings[w]
                        f = sd.item(a)
                        self._sums[w] += f - ring[j]
                        ring[j] = f
                        if self._sums[w] < LIFTOFF_MEAN_FORCE * LIFTOFF_MEAN_STEPS:
                            lifted = True
                            self.liftoff_wheel = w
                    if lifted:
                        self.liftoff_time = (k0 + i + 1 - LIFTOFF_MEAN_STEPS) * dt
                        controller.stop = True
                        break
                    continue
                if lifted:
                    controller.lift_count += 1
                    if controller.lift_count >= LIFTOFF_STEPS and self.liftoff_time is None:
                        self.liftoff_time = (k0 + i) * dt - (LIFTOFF_STEPS - 1) * dt
                        controller.stop = True
                        break
                else:
                    controller.lift_count = 0
        self.row = done
        self.k_next = k0 + done
        self.levers = (la, li)
        if done:
            self.k = k0 + done - 1
        return done, fail
