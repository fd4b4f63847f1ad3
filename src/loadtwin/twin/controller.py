"""The scenario controller: a scenario's phases turned into lever commands and payload actions.

Each phase drives a joint to a target angle (a proportional position controller, rate limited
by the phase's speed), along a sine, or holds a lever position (or a linear ramp of it); the
joint rate goes to a cylinder speed through the nominal cylinder Jacobian, then to a lever
position through the flow the valve passes (full flow at lever ±1). Phase entries fill, dump or
grow the payload and lock or release the arm.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any, Protocol

import mujoco

from loadtwin.kinematics.cylinders import SCALAR_OPS, cylinder_geometry
from loadtwin.machine import Machine
from loadtwin.twin.drive import Driver
from loadtwin.twin.hydraulics import CylinderHydraulics
from loadtwin.twin.layout import Layout
from loadtwin.twin.scenario import Phase, Scenario


def jacobian_phi(machine: Machine, which: str) -> Callable[[float], float]:
    """Plain-float dl/dφ [m/rad] at the loop angle φ (arm: chord angle; implement: θ4)."""
    return partial(cylinder_geometry(machine, which).dl_dphi, SCALAR_OPS)  # type: ignore[arg-type]


class Plant(Protocol):
    """What the controller acts on (the :class:`~loadtwin.twin.simulate.Twin`)."""

    data: mujoco.MjData
    layout: Layout

    @property
    def payload_mass(self) -> float: ...

    def set_payload(self, mass: float, *, exact: bool = True) -> None: ...

    def lock_arm(self, on: bool) -> None: ...


class ScenarioController:
    """Executes a scenario's phases: levers from the position controller, payload actions.

    Args:
        plant: The twin it drives.
        scenario: The scenario.
        nominal: The machine as drawn (the operator's view: its cylinder Jacobians).
        hyd_arm, hyd_imp: The circuits (their chamber areas: the lever for a rod speed).
        max_flow: The valve's full flow [m³/s].
        driver: The driver of a driving scenario (:class:`loadtwin.twin.drive.Driver`), or
            None for a machine that stands.
    """

    def __init__(
        self,
        plant: Plant,
        scenario: Scenario,
        nominal: Machine,
        hyd_arm: CylinderHydraulics,
        hyd_imp: CylinderHydraulics,
        max_flow: float,
        driver: Driver | None = None,
    ) -> None:
        self.plant = plant
        self.driver = driver
        self.sc = scenario
        self.phases = list(scenario.phases)
        self.i = -1
        self.t0 = 0.0
        self.t_end = 0.0
        self.ph: Phase | None = None
        self.jac = (jacobian_phi(nominal, "arm"), jacobian_phi(nominal, "implement"))
        self.v_ext = (max_flow / hyd_arm.a_cap, max_flow / hyd_imp.a_cap)
        self.v_ret = (max_flow / hyd_arm.a_rod, max_flow / hyd_imp.a_rod)
        self.lift_count = 0
        """Steps in a row with both rear tyres below the lift-off force (the stepper counts)."""
        self.stop = False
        self.gain = (scenario.controller.arm_gain, scenario.controller.implement_gain)
        self.phase_log: list[dict[str, Any]] = []

    def _enter(self, i: int, t: float) -> None:
        pl = self.plant
        if self.ph is not None:
            self.phase_log[-1]["t_end"] = t
            if self.ph.lock_arm:
                pl.lock_arm(False)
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
            pl.set_payload(self.sc.payload)
        if ph.dump:
            pl.set_payload(0.0)
        if ph.lock_arm:
            pl.lock_arm(True)
        self.phase_log.append({"name": ph.name or f"phase{i}", "t_start": t, "t_end": None})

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
        v = self.jac[j](angle) * rate
        u = v / self.v_ext[j] if v >= 0.0 else v / self.v_ret[j]
        return max(-1.0, min(1.0, u))

    def control(self, t: float, dt: float) -> tuple[float, float, bool]:
        """Levers (arm, implement) from time t for dt [s]; True when the run should stop."""
        if self.i < 0:
            self._enter(0, t)
        while self.ph is not None and t >= self.t_end - 1e-12:
            self._enter(self.i + 1, t)
        ph = self.ph
        if self.driver is not None:
            self.driver.control(self.plant.data, ph, dt)
        if ph is None:
            return 0.0, 0.0, False
        pl = self.plant
        qpos = pl.data.qpos
        phi = float(qpos[pl.layout.qpos_arm])
        th4 = float(qpos[pl.layout.qpos_implement])
        if ph.payload_rate > 0.0:
            top = ph.payload_max if ph.payload_max is not None else math.inf
            if pl.payload_mass < top:
                pl.set_payload(min(pl.payload_mass + ph.payload_rate * dt, top), exact=False)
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
    def watch(self) -> str | None:
        """What lift-off the run loop must watch for (the phase's ``until``: ``"rear_liftoff"``,
        both rear tyres; ``"wheel_liftoff"``, any tyre but a rut's; None: none). The loop
        counts the steps with the tyres below the lift-off force in :attr:`lift_count`."""
        ph = self.ph
        return None if ph is None else ph.until

    def finish(self, t: float) -> None:
        """The run stopped at time t [s]: close the open phase's log entry."""
        if self.phase_log and self.phase_log[-1]["t_end"] is None:
            self.phase_log[-1]["t_end"] = t
