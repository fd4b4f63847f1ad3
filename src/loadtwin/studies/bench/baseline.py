"""The streaming baseline: a straightforward per-sample NumPy implementation of what
:meth:`loadtwin.realtime.pipeline.AssessmentPipeline.process` computes with a calibrated
``dynamic`` estimator.

It is written from the mathematics and the project's general (NumPy) functions, not from the
fast path: every step works on small NumPy arrays, one sample at a time.

1. **Front-end**: bad-sample hold (a non-finite value or a pressure outside the schema's range
   keeps the channel's last good value), model angles from
   :func:`~loadtwin.kinematics.arm_phi_from_reading` and
   :func:`~loadtwin.kinematics.theta4_from_reading`,
   rod forces from :func:`~loadtwin.hydraulics.piston_force` (eq. 1-5, the calibration's η),
   integer delays from a NumPy ring buffer, and the estimator's state filter
   (:meth:`StateFilter.sections`, the calibration's cutoff, ζ, order and sample period) run by
   :func:`scipy.signal.lfilter` with ``zi`` on the 7 channels (pre-sections and the
   position/velocity/acceleration section), each section started at steady state for the first
   raw value; validity ``n − last_bad > settle``.
2. **Payload** (eq. 13 corrected, eq. 14-15 compensation): Jacobians from
   :meth:`CylinderGeometry.jacobian`, the friction model of the calibration
   (:func:`loadtwin.estimation.model.friction` on 1-element arrays), τ34 of the unloaded model
   from :func:`~loadtwin.dynamics.loader_regressor` ``· π``, the denominator from
   :func:`~loadtwin.dynamics.payload_denominator`; validity: calibrated angle range,
   ``|denominator| ≥ min_denominator``, optional acceleration gate, finite payload; σ from the
   residual model, the seals' band at rest (:func:`~loadtwin.estimation.model.stiction_variance`)
   and the load term. With the estimator's ``chassis_accel``, the IMU's ``acc_x``, ``acc_z`` and
   ``roll`` held, delayed as the pitch and low-passed as the angles (``lfilter`` again), then
   :func:`~loadtwin.estimation.frontend.apparent_gravity`: the regressor and the denominator
   take θ2 turned and ``g`` scaled to the apparent gravity.
3. **Moving window** (eq. 17): a NumPy ring buffer of the last W payloads and validity flags;
   mean and RMS by ``numpy.sum`` over the whole buffer each sample.
4. **Stability**: :meth:`loadtwin.stability.VehicleStability.evaluate` (the general NumPy path)
   with the pipeline's payload rule (the larger of the per-sample estimate plus its rise lead,
   recomputed from a plain history of the last 2h estimates, and the moving RMS, when valid;
   the last valid one held for ``hold_s``), and :class:`~loadtwin.stability.StatusMonitor` for
   the status. With the machine's compliance (``compliance=True``, the pipeline's default) the
   rigid numbers come from ``VehicleStability(..., compliance=False).evaluate`` and the tipping
   payload is scaled by the
   stability package's decimated correction (:class:`loadtwin.stability.compliance.CompliantTipping`
   with the sample time, refreshed by the same rule on the same samples as the pipeline's
   helper), as :class:`~loadtwin.stability.FastVehicleStability` does: a solve on every sample
   (``VehicleStability.evaluate`` with the compliance on) would be another algorithm with other
   numbers, not a slower implementation of this one.

Not supported (raises): ``payload_point="estimate"`` and methods other than ``dynamic``.
``tests/test_bench_baseline.py`` checks it gives the pipeline's numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import lfilter

from loadtwin.dynamics import loader_regressor, payload_denominator
from loadtwin.estimation.base import GAP_FACTOR, PayloadEstimator
from loadtwin.estimation.frontend import ACC_INPUTS, INPUTS, apparent_gravity, at_pitch_joint
from loadtwin.estimation.model import VECTOR, friction, stiction_variance
from loadtwin.hydraulics import piston_force
from loadtwin.io.schema import CHANNELS_BY_NAME
from loadtwin.kinematics import arm_phi_from_reading, cylinder_geometry, theta4_from_reading
from loadtwin.machine import Machine
from loadtwin.realtime.pipeline import make_rule
from loadtwin.signals import StateFilter
from loadtwin.stability import (
    RatedCapacityRule,
    RearAxleShareRule,
    StatusMonitor,
    StatusThresholds,
    VehicleStability,
)
from loadtwin.stability.compliance import CompliantTipping
from loadtwin.stability.dynamic import ACC_COLUMNS

_NAN = math.nan
_P_LO = CHANNELS_BY_NAME["p_arm_cap"].lo
_P_HI = CHANNELS_BY_NAME["p_arm_cap"].hi


@dataclass(frozen=True)
class BaselineResult:
    """One sample's numbers (the fields of ``PipelineResult`` the comparison uses)."""

    payload_mass: float
    payload_mvrms: float
    payload_sigma: float
    valid: bool
    min_margin: float
    allowable_kg: float
    load_ratio: float
    cog: tuple[float, float, float]
    status: str

    @property
    def allowable_static_kg(self) -> float:
        """The static allowable weight [kg]: the baseline leaves the pipeline's dynamic
        measure out, so it is ``allowable_kg``."""
        return self.allowable_kg


class BaselinePipeline:
    """Per-sample NumPy implementation of the assessment pipeline (module docstring).

    Args:
        machine: The machine (nominal).
        estimator: A calibrated ``dynamic`` estimator: only its settings and learned values are
            read (its own streaming state is not used).
        rule, thresholds, k_sigma, payload, hold_s, compliance, refresh: As
            :class:`~loadtwin.realtime.pipeline.AssessmentPipeline`.
    """

    def __init__(
        self,
        machine: Machine,
        estimator: PayloadEstimator,
        rule: str = "tipping",
        thresholds: StatusThresholds | None = None,
        *,
        k_sigma: float = 2.0,
        payload: str = "conservative",
        hold_s: float = 1.0,
        compliance: bool = True,
        refresh: Any = None,
    ) -> None:
        est: Any = estimator
        if est.method != "dynamic":
            raise ValueError(f"the baseline implements the dynamic method, not {est.method!r}")
        if est.payload_point == "estimate":
            raise ValueError("the baseline does not implement payload_point='estimate'")
        self.machine = machine
        m = machine
        dt = float(est.dt_)
        self.dt = dt
        filt = StateFilter(est.cutoff_hz, est.zeta, dt, est.filter_order)
        pre, (bp, bv, ba) = filt.sections()
        self.pre = [(np.array(s.b), np.array(s.a), np.array(s.zi)) for s in pre]
        self.sec = [(np.array(s.b), np.array(s.a), np.array(s.zi)) for s in (bp, bv, ba)]
        settle_s = filt.settle if est.settle_s is None else est.settle_s
        self.settle = math.ceil(settle_s / dt)
        self.W = max(1, round(est.window_s / dt))
        d = est.delays_
        self.delays = np.array(
            [d["pitch"], d["arm"], d["implement"], *[d["pressure"]] * 4], dtype=int
        )
        self.eta = [float(e) for e in est.eta_]
        self.geo_arm = cylinder_geometry(m, "arm")
        self.geo_imp = cylinder_geometry(m, "implement")
        self.pi = np.asarray(est.pi_, dtype=float)
        self.fr_arm = tuple(float(v) for v in est.friction_arm_)
        self.fr_imp = tuple(float(v) for v in est.friction_imp_)
        self.s_res = np.asarray(est.s_res_, dtype=float)
        self.s_load = float(getattr(est, "s_load_", 0.0))
        self.range = np.asarray(est.range_, dtype=float)
        self.dmin = 0.3 * m.g * m.a3 if est.min_denominator is None else float(est.min_denominator)
        self.accel_gate = None if est.accel_gate is None else float(est.accel_gate)
        # the chassis's translational acceleration (the estimator's ``chassis_accel``)
        self.accel = bool(getattr(est, "chassis_accel", False))
        self.deadband = float(getattr(est, "accel_deadband", 0.0))
        off = getattr(est, "acc_offset_", (0.0, 0.0))
        self.acc_offset = (float(off[0]), float(off[1]))
        imu = m.spec.sensors.imu_chassis.position
        self.lever = (float(imu[0] - m.pitch_joint[0]), float(imu[2] - m.pitch_joint[1]))
        imp = m.spec.loader.implement
        if est.payload_point == "implement":
            self.r4, self.alpha4 = float(imp.r), float(imp.alpha)
        else:
            px, pz = (float(v) for v in imp.payload_point)
            self.r4, self.alpha4 = math.hypot(px, pz), math.atan2(pz, px)
        self.rule = make_rule(rule, m)
        self.k_sigma = float(k_sigma)
        # rigid numbers from the general path; the compliance correction decimated as the
        # pipeline's helper does it (module docstring, step 4)
        self.stability = VehicleStability(m, rule=self.rule, k_sigma=k_sigma, compliance=False)
        self.compliance: CompliantTipping | None = None
        if compliance:
            vs = VehicleStability(
                m, rule=self.rule, k_sigma=k_sigma, compliance=True, refresh=refresh
            )
            assert vs.compliance_model is not None
            self.compliance = CompliantTipping(vs.compliance_model, vs.refresh)
        self.monitor = StatusMonitor(thresholds if thresholds is not None else StatusThresholds())
        self.payload_mode = payload
        self.hold_s = float(hold_s)
        # the rise lead (AssessmentPipeline, step 2): τ·max(0, rate), the rate from the means
        # of the last and the previous h valid estimates, here recomputed from a plain history
        self.lag = float(est.estimate_lag)
        self.h = max(1, round(self.lag / dt))
        self.reset()

    # --- state -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything but the calibration."""
        self._reset_estimator()
        self.monitor.reset()
        if self.compliance is not None:
            self.compliance.reset()
        self._held: tuple[float, float, float] | None = None
        self._t_pipe = -math.inf
        self._lead_m = np.zeros(2 * self.h)  # the last 2h estimates, oldest first
        self._lead_v = np.zeros(2 * self.h, dtype=bool)
        self._lead_n = 0

    def _reset_estimator(self) -> None:
        self._last_t = -math.inf
        self._started = False
        self._n = 0
        self._last_bad = -1
        self._hold = np.full(7, _NAN)
        D = int(self.delays.max()) + 1
        self._hist = np.zeros((D, 7))
        self._hist_bad = np.zeros((D, 7), dtype=bool)
        self._zpre: list[np.ndarray] = []
        self._zsec: list[np.ndarray] = []
        self._wx = np.zeros(self.W)
        self._wv = np.zeros(self.W, dtype=bool)
        self._wi = 0
        self._acc_hold: np.ndarray | None = None
        self._acc_n = 0
        self._acc_hist = np.zeros((int(self.delays[0]) + 1, 3))
        self._acc_z: list[np.ndarray] = []

    # --- estimator ---------------------------------------------------------------------------
    def _channels(self, x: np.ndarray) -> np.ndarray:
        m = self.machine
        pitch, arm, imp, pac, par, pic, pir = x
        th2 = m.beta - pitch
        th3 = float(arm_phi_from_reading(m, arm)) - m.beta
        th4 = float(theta4_from_reading(m, imp))
        e = self.eta
        fa = float(piston_force(pac, par, m.arm_cylinder, e[0], e[1]))
        fi = float(piston_force(pic, pir, m.implement_cylinder, e[2], e[3]))
        return np.array([th2, th3, th4, fa, fi, 0.5 * (pac + par), 0.5 * (pic + pir)])

    def _frontend(self, raw: np.ndarray) -> tuple[np.ndarray, bool] | None:
        x = raw.copy()
        p = x[3:]
        x[3:] = np.where((p >= _P_LO) & (p <= _P_HI), p, _NAN)
        fin = np.isfinite(x)
        bad_p = not bool(fin[3:].all())
        bad = np.array([not fin[0], not fin[1], not fin[2], bad_p, bad_p, bad_p, bad_p])
        if not self._started:
            if bad.any():
                return None
            self._started = True
            self._hold = x.copy()
            v0 = self._channels(x)
            self._hist[:] = v0
            self._hist_bad[:] = False
            self._zpre = [zi[None, :] * v0[:, None] for _, _, zi in self.pre]
            self._zsec = [
                self.sec[0][2][None, :] * v0[:, None],
                self.sec[1][2][None, :] * v0[:3, None],
                self.sec[2][2][None, :] * v0[:3, None],
            ]
        else:
            self._hold = np.where(fin, x, self._hold)
        vals = self._channels(self._hold)
        n = self._n
        D = self._hist.shape[0]
        self._hist[n % D] = vals
        self._hist_bad[n % D] = bad
        rows = (n - self.delays) % D
        cols = np.arange(7)
        u = self._hist[rows, cols]
        if self._hist_bad[rows, cols].any():
            self._last_bad = n
        for k, (b, a, _) in enumerate(self.pre):
            y, self._zpre[k] = lfilter(b, a, u[:, None], axis=-1, zi=self._zpre[k])
            u = y[:, 0]
        (bp, ap, _), (bv, av, _), (bA, aA, _) = self.sec
        pos, self._zsec[0] = lfilter(bp, ap, u[:, None], axis=-1, zi=self._zsec[0])
        vel, self._zsec[1] = lfilter(bv, av, u[:3, None], axis=-1, zi=self._zsec[1])
        acc, self._zsec[2] = lfilter(bA, aA, u[:3, None], axis=-1, zi=self._zsec[2])
        ok = (n - self._last_bad) > self.settle
        self._n = n + 1
        return np.concatenate([pos[:, 0], vel[:, 0], acc[:, 0]]), ok

    def _gravity(self, x: np.ndarray, t2: float, w2: float, e2: float) -> tuple[float, float]:
        """The apparent gravity's (shift [rad], scale [-]) from the IMU's ``acc_x``, ``acc_z``
        and ``roll``: held where not finite, none until all three have been, delayed as the
        pitch channel, low-passed by the state filter's position output, moved to the pitch
        joint (:func:`~loadtwin.estimation.frontend.at_pitch_joint`), then
        :func:`~loadtwin.estimation.frontend.apparent_gravity`."""
        fin = np.isfinite(x)
        if self._acc_hold is None:
            if not fin.all():
                return 0.0, 1.0
            self._acc_hold = x.copy()
            self._acc_hist[:] = x
            self._acc_z = [zi[None, :] * x[:, None] for _, _, zi in (*self.pre, self.sec[0])]
        else:
            self._acc_hold = np.where(fin, x, self._acc_hold)
        n, D = self._acc_n, self._acc_hist.shape[0]
        self._acc_hist[n % D] = self._acc_hold
        u = self._acc_hist[(n - int(self.delays[0])) % D]
        for k, (b, a, _) in enumerate((*self.pre, self.sec[0])):
            y, self._acc_z[k] = lfilter(b, a, u[:, None], axis=-1, zi=self._acc_z[k])
            u = y[:, 0]
        self._acc_n = n + 1
        m = self.machine
        fx, fz = at_pitch_joint(u[0], u[1], w2, e2, *self.lever)
        shift, scale, _ = apparent_gravity(
            fx, fz, u[2], m.beta - t2, m.g, self.deadband, self.acc_offset
        )
        return float(shift), float(scale)

    def _payload(
        self, f: np.ndarray, ok: bool, shift: float = 0.0, scale: float = 1.0
    ) -> tuple[float, float, bool]:
        m = self.machine
        q, fa, fi, pa, pim = f[0:3], f[3:4], f[4:5], f[5:6], f[6:7]
        qd, qdd = f[7:10], f[10:13]
        qg = q - np.array([shift, 0.0, 0.0])  # θ2 of the apparent gravity
        g = m.g * scale
        j3 = self.geo_arm.jacobian(q[1:2])
        j4 = self.geo_imp.jacobian(q[2:3])
        v3 = j3 * qd[1:2]
        v4 = j4 * qd[2:3]
        tau4 = j4 * (fi - friction(VECTOR, self.fr_imp, v4, pim))
        tau34 = j3 * (fa - friction(VECTOR, self.fr_arm, v3, pa)) - tau4
        Y = loader_regressor(qg[None, :], qd[None, :], qdd[None, :], m.a2, m.a3, g)
        nl34 = Y[:, 1, :] @ self.pi
        den = payload_denominator(
            qg[None, :], qd[None, :], qdd[None, :], m.a2, m.a3, self.r4, self.alpha4, g
        )
        with np.errstate(all="ignore"):
            mass = (tau34 - nl34) / den
            e23 = qdd[0] + qdd[1]
            w23 = qd[0] + qd[1]
            var34 = (
                self.s_res[0]
                + self.s_res[1] * e23 * e23
                + self.s_res[2] * w23 * w23
                + j3 * j3 * stiction_variance(VECTOR, self.fr_arm, v3, pa)
                + j4 * j4 * stiction_variance(VECTOR, self.fr_imp, v4, pim)
            )
            sigma = np.sqrt(var34 / (den * den) + self.s_load * mass * mass)
        r = self.range
        inr = bool(np.all((q >= r[:, 0]) & (q <= r[:, 1])))
        valid = ok and inr and bool(np.abs(den[0]) >= self.dmin)
        if self.accel_gate is not None:
            e234 = e23 + qdd[2]
            valid = valid and abs(e23) <= self.accel_gate and abs(e234) <= self.accel_gate
        M = float(mass[0])
        return M, float(sigma[0]), valid and math.isfinite(M)

    def _window(self, mass: float, valid: bool) -> float:
        v = valid and math.isfinite(mass)
        j = self._wi % self.W
        self._wx[j] = mass if v else 0.0
        self._wv[j] = v
        self._wi += 1
        sn = int(np.count_nonzero(self._wv))
        if sn == 0:
            return _NAN
        return float(np.sqrt(max(float(np.sum(self._wx * self._wx)) / sn, 0.0)))

    def estimate(self, sample: Mapping[str, float]) -> tuple[float, float, float, bool]:
        """The estimator's part for one sample: ``(payload, moving RMS, sigma, valid)``."""
        t = float(sample.get("t", _NAN))
        if not (t > self._last_t):
            return _NAN, _NAN, _NAN, False
        gap = t - self._last_t > GAP_FACTOR * self.dt and math.isfinite(self._last_t)
        self._last_t = t
        raw = np.array([_NAN if gap else float(sample.get(k, _NAN)) for k in INPUTS])
        fe = self._frontend(raw)
        if fe is None:
            mass, sigma, valid = _NAN, _NAN, False
        else:
            shift, scale = 0.0, 1.0
            if self.accel:
                acc = np.array([_NAN if gap else float(sample.get(k, _NAN)) for k in ACC_INPUTS])
                f = fe[0]
                shift, scale = self._gravity(acc, float(f[0]), float(f[7]), float(f[10]))
            mass, sigma, valid = self._payload(*fe, shift, scale)
        mvrms = self._window(mass, valid)
        return mass, mvrms, sigma, valid

    def _rise_lead(self, mass: float, valid: bool) -> float:
        """τ·max(0, ṁ) over the last 2h samples (0 until there are 2h, or if a half holds no
        valid estimate): the pipeline's :class:`~loadtwin.signals.RiseLead`, written plainly."""
        h, m, v = self.h, self._lead_m, self._lead_v
        m[:-1], v[:-1] = m[1:], v[1:]
        v[-1] = bool(valid) and math.isfinite(mass)
        m[-1] = mass if v[-1] else 0.0
        self._lead_n += 1
        if self.lag == 0.0 or self._lead_n < 2 * h:
            return 0.0
        first, last = m[:h][v[:h]], m[h:][v[h:]]
        if first.size == 0 or last.size == 0:
            return 0.0
        rate = (last.mean() - first.mean()) / (h * self.dt)
        return self.lag * rate if rate > 0.0 else 0.0

    # --- the pipeline ------------------------------------------------------------------------
    def process(self, sample: Mapping[str, float]) -> BaselineResult:
        """One sample ``{'t': [s], channel: value [SI], ...}`` (as the pipeline takes it)."""
        t = float(sample["t"])
        if t < self._t_pipe:
            self.reset()
        self._t_pipe = t
        mass, mvrms, sigma, valid = self.estimate(sample)
        roll, pitch, axle_roll = sample["roll"], sample["pitch"], sample["axle_roll"]
        arm, imp = sample["arm_angle"], sample["implement_angle"]
        # the pipeline's dynamic measure (left out here) needs the IMU's specific force: a
        # sample without it is a sensor fault there, so here too
        acc = [sample.get(k, _NAN) for k in ACC_COLUMNS]
        sensor_ok = bool(np.all(np.isfinite([roll, pitch, axle_roll, arm, imp, *acc])))
        lead = self._rise_lead(mass, valid)
        mass_led = mass + lead
        if self.payload_mode == "conservative":  # the larger, NaN only if both are
            m_use = float(np.fmax(mass_led, mvrms))
        else:
            m_use = mvrms if self.payload_mode == "mvrms" else mass_led
        s_use = sigma
        if valid and math.isfinite(m_use) and math.isfinite(sigma) and sigma >= 0.0:
            self._held = (t, m_use, sigma)
        elif self._held is not None and t - self._held[0] <= self.hold_s:
            _, m_use, s_use = self._held
        else:
            m_use = _NAN
        if not (sensor_ok and math.isfinite(m_use)):
            status = self.monitor.update(None, None, False, t=t)
            return BaselineResult(
                mass, mvrms, sigma, valid, _NAN, _NAN, _NAN, (_NAN, _NAN, _NAN), str(status)
            )
        va = self.stability.evaluate(pitch, roll, axle_roll, arm, imp, m_use, s_use)
        mm = float(va.min_margin)
        aw = va.allowable
        allow, lr = float(aw.allowable), float(aw.load_ratio)
        if self.compliance is not None and not isinstance(self.rule, RearAxleShareRule):
            k = self.compliance.factor(t, pitch, roll, axle_roll, arm, imp, m_use)
            f = self.rule.factor if isinstance(self.rule, RatedCapacityRule) else 1.0
            cap = f * (k * float(aw.tipping_mass))
            m_cons = float(aw.payload_conservative)
            allow = float(cap - m_cons)
            lr = math.inf if cap == 0.0 else float(m_cons / cap)
        status = self.monitor.update(mm, lr, True, t=t)
        cog = np.asarray(va.cog, dtype=float).reshape(3)
        return BaselineResult(
            mass,
            mvrms,
            sigma,
            valid,
            mm,
            allow,
            lr,
            (float(cog[0]), float(cog[1]), float(cog[2])),
            str(status),
        )
