"""The twin's divergence checks: which quantity went bad first, at what time.

A run diverges on a NaN, a ``|qvel|`` runaway (:data:`QVEL_DIVERGED`), a cylinder loop opening
by more than :data:`LOOP_ERROR_DIVERGED`, MuJoCo's reset after a bad acceleration (its clock
falls behind) or non-finite / runaway chamber pressures (:data:`PRESSURE_DIVERGED`); the error
(:class:`~loadtwin.errors.SimulationDivergedError`) names the quantity and the time of the first
bad step.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from loadtwin.errors import SimulationDivergedError
from loadtwin.twin.hydraulics import CylinderHydraulics
from loadtwin.twin.layout import Layout

LOOP_ERROR_DIVERGED = 5e-3  # [m]
QVEL_DIVERGED = 200.0  # [m/s or rad/s]
PRESSURE_DIVERGED = 1e9  # [Pa]

Where = tuple[str, str]
"""(what went bad, how): ``("equality arm_loop", "loop error 6.1 mm")``."""


class DivergenceChecks:
    """The checks of one twin, and the largest loop errors seen (since :meth:`reset`).

    Args:
        model: The main model (joint names).
        layout: Its indices.
        hyd_arm, hyd_imp: The two circuits (their current pressures).
        dt: Time step [s].
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        layout: Layout,
        hyd_arm: CylinderHydraulics,
        hyd_imp: CylinderHydraulics,
        dt: float,
    ) -> None:
        self.model = model
        self.layout = layout
        self.hyd_arm = hyd_arm
        self.hyd_imp = hyd_imp
        self.dt = dt
        self.max_loop_error = [0.0, 0.0]
        """Largest loop error [m] of the arm and implement cylinders."""

    def reset(self) -> None:
        """Forget the loop errors seen (the run's clock starts)."""
        self.max_loop_error = [0.0, 0.0]

    def scalar(self, e_a: float, e_i: float) -> Where | None:
        """The first bad one of the two loop errors [m] and the four chamber pressures."""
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

    def pressures(self) -> Where:
        """The circuit whose pressures went bad."""
        return self.scalar(0.0, 0.0) or ("hydraulics", "pressures")

    def joint(self, qv: np.ndarray) -> Where:
        """The joint with the largest ``|qvel|`` (or the first non-finite one)."""
        vmax = float(np.max(np.abs(qv))) if np.all(np.isfinite(qv)) else math.nan
        j = int(np.argmax(np.abs(np.nan_to_num(qv, nan=np.inf))))
        jid = int(self.model.dof_jntid[j])
        jn = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, jid)
        return f"joint {jn}", f"|qvel| = {vmax:.3g}"

    def settle_step(self, efc_pos: np.ndarray, qv: np.ndarray) -> None:
        """After a settling step: raise on a bad loop, pressure or velocity (at time 0)."""
        ep = efc_pos[:6]
        e_a, e_i = float(np.linalg.norm(ep[:3])), float(np.linalg.norm(ep[3:6]))
        where = self.scalar(e_a, e_i)
        vmax = float(np.max(np.abs(qv)))
        if where is None and not (vmax < QVEL_DIVERGED):
            where = self.joint(qv)
        if where is not None:
            raise SimulationDivergedError(0.0, *where)

    def block(
        self, k0: int, n: int, fail: int | None, st: np.ndarray, sd: np.ndarray
    ) -> tuple[int, SimulationDivergedError] | None:
        """The first bad step of a recorded block (loop error, pressures, |qvel|, MuJoCo's
        reset on a bad state), as (row, exception), or None; updates :attr:`max_loop_error`.

        Args:
            k0: Step index of the block's first step. n: Steps recorded.
            fail: The step whose pressures diverged (from the stepper), or None.
            st: The recorded states (n + 1 rows). sd: The recorded ``sensordata`` (n rows).
        """
        if n == 0:
            return None
        lay = self.layout
        pins = sd[:, lay.row_pins]
        d = pins[:, :6] - pins[:, 6:]
        e2 = (d * d).reshape(n, 2, 3).sum(axis=2)  # squared loop errors (n, 2) = |efc_pos|²
        m_ok = n if fail is None else fail + 1
        emax = np.fmax.reduce(e2[:m_ok], axis=0).tolist()
        mle = self.max_loop_error
        mle[0] = max(mle[0], math.sqrt(emax[0]))
        mle[1] = max(mle[1], math.sqrt(emax[1]))
        sv = lay.state_qvel
        v_after = st[1 : n + 1, sv]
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
            where = self.pressures()
        else:
            where = self.joint(st[i + 1, sv] if bad_v[i] else st[i, sv])
        return i, SimulationDivergedError(t, *where)
