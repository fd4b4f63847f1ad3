"""The twin's hydraulics: one proportional valve + double-acting cylinder per function.

Integrated in Python once per MuJoCo step (plain floats and :mod:`math`; no NumPy per step).

Per function (arm, implement):

* **Valve spool** ``u`` follows the lever command (−1..1, positive extends the cylinder) with a
  first-order lag, ``τ = 50 ms``; closed centre (``u = 0`` blocks both chambers).
* **Meter-in** edge (supply → the inflow chamber) is pressure compensated, as in load-sensing
  tractor valves: ``Q = |u|·Q_max·φ(p_s − p)``, ``φ = sqrt(Δp/Δp_c)`` below the compensator
  margin ``Δp_c = 15 bar`` and 1 above; a load check valve blocks back-flow (``p > p_s``).
* **Meter-out** edge (outflow chamber → tank) is a plain orifice, ``Q = |u|·K_out·√(p − p_t)``,
  ``K_out`` passing the matching return flow at 30 bar, **in series with the load-holding
  valve** (a pilot-operated check in each work port, piloted open by the shifted spool): it
  is closed with the lever in neutral (no leakage, the trapped oil keeps the pressure) and
  opens smoothly between spool openings 0.01 and 0.05. An overrunning load (lowering) is
  metered by the meter-out edge; if the inflow side cannot follow, the make-up check keeps it
  at tank pressure (no cavitation). A counterbalance valve piloted by the inflow-side pressure
  was tried first and dropped: without damping (ideal mode) its pressure feedback makes the
  loop chatter at the hydraulic resonance.
* **Relief** valve on each chamber: ``Q = K_r·(p − p_relief)`` above ``p_relief`` (full flow at
  10 bar override); a **make-up** check lets tank oil in below ``p_t`` (no cavitation).
* **Chambers**: ``dp/dt = B/V·(Q − A·ẋ)`` (cap; ``+A_rod·ẋ`` for the rod side),
  ``V = dead_volume + A·x``. Stiff at small volume (``B/V`` up to 1e12 Pa/m³, relief and orifice
  slopes near zero flow): each chamber is advanced by one **linearly implicit Euler** step
  ``p⁺ = p + dt·f/(1 − dt·∂f/∂p)`` (``∂f/∂p ≤ 0``, unconditionally stable for the valve
  terms; the other chamber's pilot pressure is taken from the previous step). The mechanics
  are coupled in symplectic-Euler order: MuJoCo integrates with the force from ``p_k``, then
  the pressures advance with the new velocity.
* **Rod force** ``F = A_cap·p_cap − A_rod·p_rod − C·ẋ − F_f``: viscous damping ``C`` (the
  machine file's ``twin.damping`` = Table 1 C_HC) and seal friction
  ``F_f = (F_s0 + k_p·(p_cap + p_rod)/2)·tanh(ẋ/v_s)``, ``v_s = 5 mm/s``, act between the
  hydraulic force and the rod force. ``F`` is applied on the cylinder's slide joint.
* **Sensor port** pressures: ``p_port = p + k_L·Q|Q|`` (``Q`` into the chamber through the
  line), higher than the chamber on the inflow side, lower on the outflow side, equal at rest.
"""

from __future__ import annotations

import math

from loadtwin.machine.model import Cylinder, Hydraulics

BAR = 1.0e5
SPOOL_TAU = 0.05  # [s]
COMP_MARGIN = 15.0 * BAR  # [Pa] compensator margin of the meter-in edge
OUT_DP_REF = 30.0 * BAR  # [Pa] meter-out edge passes the return flow at this drop
P_LAM = 0.5 * BAR  # [Pa] laminar regularization of the orifices
PILOT_CRACK = 0.01  # load-holding valve starts to open at this spool opening |u| ...
PILOT_SPAN = 0.04  # ... and is fully open this much further
RELIEF_OVERRIDE = 10.0 * BAR  # [Pa] relief passes max_flow at this override
MAKEUP_DP = 1.0 * BAR  # [Pa] make-up check passes max_flow at this depression
V_STRIBECK = 0.005  # [m/s] smoothing speed of the seal friction


def _root(x: float) -> tuple[float, float]:
    """Regularized √x for x ≥ 0 (0 below) and its derivative."""
    if x <= 0.0:
        return 0.0, 0.0
    s = math.sqrt(x + P_LAM)
    return x / s, (x + 2.0 * P_LAM) / (2.0 * s * s * s)


_K_COMP = 1.0 / _root(COMP_MARGIN)[0]


class CylinderHydraulics:
    """Valve + cylinder of one function (see the module docstring). Plain-float state.

    Args:
        cyl: The cylinder (areas include ``count``).
        hyd: The supply and line data (the machine's ``twin.hydraulics``).
        c_hc: Viscous damping C_HC of the function [N·s/m] (``twin.damping``).
        damping, friction, line_loss: Which effects are on.
    """

    def __init__(
        self,
        cyl: Cylinder,
        hyd: Hydraulics,
        *,
        c_hc: float,
        damping: bool = True,
        friction: bool = True,
        line_loss: bool = True,
    ) -> None:
        n = cyl.count
        self.a_cap = math.pi / 4.0 * cyl.bore**2 * n
        self.a_rod = math.pi / 4.0 * (cyl.bore**2 - cyl.rod_diameter**2) * n
        self.l_min, self.l_max = cyl.l_min, cyl.l_max
        self.v0 = hyd.dead_volume * n
        self.B = hyd.bulk_modulus
        self.p_s, self.p_t, self.p_relief = (
            hyd.supply_pressure,
            hyd.tank_pressure,
            hyd.relief_pressure,
        )
        self.q_max = hyd.max_flow
        self.k_out_rod = self.q_max * (self.a_rod / self.a_cap) / _root(OUT_DP_REF)[0]
        self.k_out_cap = self.q_max * (self.a_cap / self.a_rod) / _root(OUT_DP_REF)[0]
        self.k_relief = self.q_max / RELIEF_OVERRIDE
        self.k_makeup = self.q_max / MAKEUP_DP
        self.c = c_hc if damping else 0.0
        self.f_s0 = hyd.seal_friction * n if friction else 0.0
        self.f_sp = hyd.seal_friction_per_pa * n if friction else 0.0
        self.k_loss = hyd.line_loss if line_loss else 0.0
        self.u = 0.0
        self.p_cap = self.p_t
        self.p_rod = self.p_t
        self.q_cap = 0.0
        self.q_rod = 0.0
        self.f_hyd = 0.0
        self.f_net = 0.0
        self._lag_dt = math.nan
        self._lag = 0.0
        self._k = self._pack()

    # ----------------------------------------------------------------------------------
    def set_holding(self, force: float, p_low: float = 20.0 * BAR) -> None:
        """Initial pressures that hold a static rod force [N] (pushing positive)."""
        if force >= 0.0:
            self.p_rod = p_low
            self.p_cap = (force + self.a_rod * p_low) / self.a_cap
        else:
            self.p_cap = p_low
            self.p_rod = (self.a_cap * p_low - force) / self.a_rod
        self.f_hyd = self.a_cap * self.p_cap - self.a_rod * self.p_rod

    def force(self, v: float) -> float:
        """Rod force on the slide joint [N] at cylinder speed v [m/s] with the current pressures."""
        fh = self.a_cap * self.p_cap - self.a_rod * self.p_rod
        f = fh - self.c * v
        if self.f_s0 or self.f_sp:
            f -= (self.f_s0 + self.f_sp * 0.5 * (self.p_cap + self.p_rod)) * math.tanh(
                v / V_STRIBECK
            )
        self.f_hyd = fh
        self.f_net = f
        return f

    def step(self, dt: float, lever: float, l: float, v: float) -> None:
        """Advance spool and pressures by dt [s] at length l [m] and speed v [m/s]."""
        self.step_force(dt, lever, l, v)

    def _pack(self) -> tuple[float, ...]:
        """The constants of :meth:`step_force`, in one tuple (read once per call)."""
        return (
            self.a_cap,
            self.a_rod,
            self.B,
            self.v0,
            self.l_min,
            self.l_max,
            self.p_t,
            self.p_s,
            self.p_relief,
            self.q_max,
            self.k_out_cap,
            self.k_out_rod,
            self.k_relief,
            self.k_makeup,
            self.c,
            self.f_s0,
            self.f_sp,
            self.k_loss,
        )

    def step_force(self, dt: float, lever: float, l: float, v: float) -> tuple[float, float, float]:
        """:meth:`step`, then the rod force for the next step (at the speed v the next step
        starts with) and the new sensor-port pressures: ``(force, p_port_cap, p_port_rod)``.

        The arithmetic of ``step(); force(v); port_pressures()`` in one call, both chambers'
        flows written out (the module docstring's valve model; ``tests/test_twin.py`` checks it
        against an oracle that writes each flow term as its own function): this runs twice per
        step of the twin.
        The machine constants are taken as they were at construction; ``f_hyd``, ``f_net``
        are only updated by :meth:`force`.
        """
        (
            a_cap,
            a_rod,
            B,
            v0,
            l_min,
            l_max,
            p_t,
            p_s,
            p_rel,
            q_max,
            k_out_cap,
            k_out_rod,
            k_rel,
            k_mk,
            c,
            f_s0,
            f_sp,
            k_loss,
        ) = self._k
        lever = -1.0 if lever < -1.0 else (1.0 if lever > 1.0 else lever)
        if dt != self._lag_dt:
            self._lag_dt = dt
            self._lag = 1.0 - math.exp(-dt / SPOOL_TAU)
        u = self.u + (lever - self.u) * self._lag
        self.u = u
        au = -u if u < 0.0 else u
        x = l - l_min
        if x < 0.0:
            x = 0.0
        xr = l_max - l
        if xr < 0.0:
            xr = 0.0
        bc = B / (v0 + a_cap * x)
        br = B / (v0 + a_rod * xr)
        pc, pr = self.p_cap, self.p_rod
        # the inflow chamber: compensated meter-in, Q = |u|·Q_max·φ(p_s − p)
        # the outflow chamber: meter-out orifice in series with the load-holding valve
        aq = au * q_max
        xp = (au - PILOT_CRACK) / PILOT_SPAN
        h = 0.0 if xp <= 0.0 else (1.0 if xp >= 1.0 else xp * xp * (3.0 - 2.0 * xp))
        if u >= 0.0:
            p_in, p_out, c_out = pc, pr, au * k_out_rod * h
        else:
            p_in, p_out, c_out = pr, pc, au * k_out_cap * h
        dp = p_s - p_in
        if dp <= 0.0:
            q_in = 0.0
            dq_in = 0.0
        elif dp >= COMP_MARGIN:
            q_in = aq * 1.0
            dq_in = -aq * 0.0
        else:
            sq = math.sqrt(dp + P_LAM)
            phi = dp / sq * _K_COMP
            if phi > 1.0:
                phi = 1.0
            q_in = aq * phi
            dq_in = -aq * ((dp + 2.0 * P_LAM) / (2.0 * sq * sq * sq) * _K_COMP)
        dp = p_out - p_t
        if dp <= 0.0:
            q_out = 0.0
            dq_out = 0.0
        else:
            sq = math.sqrt(dp + P_LAM)
            q_out = -c_out * (dp / sq)
            dq_out = -c_out * ((dp + 2.0 * P_LAM) / (2.0 * sq * sq * sq))
        if u >= 0.0:
            qc, dqc, qr, dqr = q_in, dq_in, q_out, dq_out
        else:
            qc, dqc, qr, dqr = q_out, dq_out, q_in, dq_in
        # relief and make-up checks
        if pc > p_rel:
            qc -= k_rel * (pc - p_rel)
            dqc -= k_rel
        if pc < p_t:
            qc += k_mk * (p_t - pc)
            dqc -= k_mk
        if pr > p_rel:
            qr -= k_rel * (pr - p_rel)
            dqr -= k_rel
        if pr < p_t:
            qr += k_mk * (p_t - pr)
            dqr -= k_mk
        # linearly implicit Euler per chamber
        fc = bc * (qc - a_cap * v)
        fr = br * (qr + a_rod * v)
        pc2 = pc + dt * fc / (1.0 - dt * bc * dqc)
        pr2 = pr + dt * fr / (1.0 - dt * br * dqr)
        self.p_cap = pc2
        self.p_rod = pr2
        # line flows at the new pressures (first order)
        qc2 = qc + dqc * (pc2 - pc)
        qr2 = qr + dqr * (pr2 - pr)
        self.q_cap = qc2
        self.q_rod = qr2
        # the rod force the next step starts with, the sensor-port pressures
        f = a_cap * pc2 - a_rod * pr2 - c * v
        if f_s0 or f_sp:
            f -= (f_s0 + f_sp * 0.5 * (pc2 + pr2)) * math.tanh(v / V_STRIBECK)
        return f, pc2 + k_loss * qc2 * abs(qc2), pr2 + k_loss * qr2 * abs(qr2)

    def port_pressures(self) -> tuple[float, float]:
        """Pressures at the sensor ports (cap, rod) [Pa]."""
        k = self.k_loss
        return (
            self.p_cap + k * self.q_cap * abs(self.q_cap),
            self.p_rod + k * self.q_rod * abs(self.q_rod),
        )
