"""``dynamic``: Tuerlinckx et al. 2025 after Ferlibas & Ghabcheloo 2021.

Calibration:

1. π (6 parameters, eq. 9 corrected) by least squares from a no-payload log
   (:mod:`~loadtwin.estimation.identify`); the condition number is reported, a log that does not
   excite them is refused with the joint that needs more motion.
2. Damping compensation (eq. 14-15), ``damping=``:

   * ``"none"``: no compensation (the paper's initial model).
   * ``"ideal"`` (the paper, §3.1): ``C_HC`` per cylinder fitted so that the compensated torque
     matches the ideal torque that the rigid model gives along the *measured* joint states with
     the known payload — the project's regressor with the **nominal** machine's π plus the known
     payload (never the log's ``true_*``). Then π from the no-payload log, compensated.
   * ``"ls"``: π and the cylinder friction terms in one least-squares problem over all the
     calibration logs with their known payloads — from a known-payload log alone (the paper's
     (b) variant) or from the no-payload log alone. ``friction=`` picks the terms: ``viscous``
     (C_HC only), ``coulomb`` / ``coulomb_tanh`` (+ Coulomb friction sign(v) or
     tanh(v/v_ε)), ``line_loss`` (+ v·|v| extending and retracting separately), ``full`` /
     ``full_tanh`` (all three), ``full_seal`` (``full_tanh`` with the Coulomb force growing with
     the mean chamber pressure p̄, ``(F0 + Fp·p̄)·tanh(v/v_ε)``).
3. η_P (eq. 5): ``eta="machine"``, ``(η_arm, η_imp)``, or ``"identify"`` (with ``damping="ls"``
   and a log with a known non-zero payload); ``"auto"``: ``"identify"`` when the calibration
   has such a log, else ``"machine"``. ``friction="auto"``: ``full_seal`` with a known-payload
   log (the payload separates the pressure-dependent seal friction), else ``full``.

The defaults are the configuration that measured best out of sample on the twin
(``docs/estimators.md``); the paper's is the preset ``tuerlinckx2025``
(:data:`loadtwin.estimation.PRESETS`).

Per sample: the front-end's filtered states (:mod:`~loadtwin.estimation.frontend`, causal state
filter, delay ``order·ζ/ω``), the payload by eq. (13) corrected
(:func:`~loadtwin.estimation.model.payload_kernel`),
``valid`` false where ``|denominator|`` is small and (``accel_gate``) where accelerations are
too large to trust the model. Outside the calibrated angle range (``range_`` ± ``range_margin``)
a sample is flagged ``extrapolated`` and its ``payload_sigma`` widened by the factor
``1 + extrapolation_gain·d`` (``d`` [rad]: how far the arm or the implement lies outside its
range; the chassis pitch turns only gravity's direction, which the model holds at any pitch);
with ``extrapolate=False`` (the paper) such samples are invalid instead.

Beyond the paper (options): ``chassis_accel=True`` (default) gives the model the gravity in the
loader's plane from the chassis IMU: the roll's share of it (the planar model turns the whole
``g`` by the pitch) and the chassis's translational acceleration from the IMU's specific force
(:class:`~loadtwin.estimation.frontend.ApparentGravity`: θ2 turned and ``g`` scaled to the
apparent gravity ``e − a``); ``latency="machine"|"identify"`` aligns the channels;
``payload_point="nominal"`` puts the payload at the machine file's payload point instead of the
implement's COG, ``"estimate"`` solves both rows for the payload and its COG along the implement;
``median=True`` adds a moving median next to the moving mean and RMS; ``payload_sigma`` comes
from the calibration residuals (heteroscedastic in θ̈23, θ̇23) and the parameter covariance.
"""

from __future__ import annotations

import datetime
import math
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from loadtwin.dynamics import loader_regressor, physical_parameters
from loadtwin.errors import CalibrationError
from loadtwin.estimation.base import PayloadEstimator, as_log
from loadtwin.estimation.check import rated_payload
from loadtwin.estimation.frontend import ACC_INPUTS, ACCEL_DEADBAND, ApparentGravity
from loadtwin.estimation.identify import (
    Samples,
    build_problem,
    check_excitation,
    fit_against_ideal,
    fit_residual_variance,
    make_samples,
    solve_problem,
)
from loadtwin.estimation.model import (
    FRICTION_TERMS,
    SCALAR,
    VECTOR,
    Cyl,
    KernelParams,
    jacobian,
    payload_cog_kernel,
    payload_kernel,
)
from loadtwin.kinematics import cylinder_geometry
from loadtwin.machine import Machine
from loadtwin.signals import WindowStats

COG_CHUNK = 1 << 16
"""Samples per block of the payload-COG solve in batch (memory: its temporaries per block)."""

_COG_STATES = ("t2", "t3", "t4", "w2", "w3", "w4", "e2", "e3", "e4", "gs")

F64 = NDArray[np.float64]

FRICTION_MODELS: dict[str, tuple[str, ...]] = {
    "viscous": ("visc",),
    "coulomb": ("visc", "coul"),
    "coulomb_tanh": ("visc", "tanh"),
    "line_loss": ("visc", "ext", "ret"),
    "full": ("visc", "coul", "ext", "ret"),
    "full_tanh": ("visc", "tanh", "ext", "ret"),
    "full_seal": ("visc", "tanh", "tanh_p", "ext", "ret"),
}
"""Friction models: name → terms (:data:`~loadtwin.estimation.model.FRICTION_TERMS`)."""

DAMPING_MODES = ("none", "ideal", "ls")
PAYLOAD_POINTS = ("implement", "nominal", "estimate")
LATENCY_MODES = ("none", "machine", "identify")


class DynamicEstimator(PayloadEstimator):
    """Dynamic payload estimation (module docstring). Settings are those of
    :class:`~loadtwin.estimation.base.PayloadEstimator` and:

    Args:
        damping: ``"none"``, ``"ideal"`` (paper) or ``"ls"``.
        friction: Friction model of the ``ideal``/``ls`` fits (:data:`FRICTION_MODELS`).
        force_offset: Also identify a constant force offset per cylinder (sensor zero).
        eta: ``"machine"``, ``(η_arm, η_imp)`` or ``"identify"``.
        latency: ``"none"``, ``"machine"`` or ``"identify"`` (search the pressure/pitch delay
            that minimizes the calibration residual, 0 to ``max_latency_s``).
        payload_point: ``"implement"`` (eq. 13's assumption), ``"nominal"`` or ``"estimate"``.
        extrapolate: Keep estimating outside the calibrated range (flagged ``extrapolated``,
            σ widened); ``False``: invalid there.
        extrapolation_gain: σ widening per radian outside the calibrated range of the arm
            or the implement [1/rad] (the chassis pitch turns only gravity's direction, which
            the rigid-body model holds at any pitch: it flags a sample ``extrapolated`` but
            does not widen σ).
        chassis_accel: The roll's share of gravity in the loader's plane and the chassis's
            translational acceleration from the IMU's specific force enter the model's gravity
            (:class:`~loadtwin.estimation.frontend.ApparentGravity`, optional channels
            ``acc_x``, ``acc_z``, ``roll``; diagnostic column ``chassis_accel`` [m/s²]);
            ``False``: the pitch alone (the papers).
        accel_deadband: The part of that acceleration ignored [m/s²]
            (:data:`~loadtwin.estimation.frontend.ACCEL_DEADBAND`, *assumed*).
        accel_gate: Invalidate samples where ``|θ̈23|`` or ``|θ̈234|`` exceed this [rad/s²].
        min_denominator: Invalidate samples where ``|denominator|`` is below this [N·m/kg]
            (default ``0.3·g·a3``).
        range_margin: Margin around the calibrated angle range [rad].
        max_condition: Refuse a calibration whose column-normalized design is worse [-].
        max_latency_s: Search range of ``latency="identify"`` [s].
        gain_sigma: Relative standard uncertainty of the scale when no calibration log has a
            known non-zero payload [-] (*assumed* default; see :meth:`_fit_sigma`).
    """

    method = "dynamic"
    learned_names: ClassVar[tuple[str, ...]] = (
        "dt_",
        "delays_",
        "eta_",
        "pi_",
        "friction_arm_",
        "friction_imp_",
        "range_",
        "s_res_",
        "condition_number_",
        "residual_rms_",
        "latency_s_",
        "report_",
        "s_load_",
        "acc_offset_",
    )
    learned_shapes: ClassVar[dict[str, tuple[int, ...]]] = {
        "dt_": (),
        "eta_": (4,),
        "pi_": (6,),
        "friction_arm_": (len(FRICTION_TERMS),),
        "friction_imp_": (len(FRICTION_TERMS),),
        "range_": (3, 2),
        "s_res_": (3,),
        "condition_number_": (),
        "residual_rms_": (2,),
        "latency_s_": (),
        "s_load_": (),
        "acc_offset_": (2,),
    }
    learned_defaults: ClassVar[dict[str, Any]] = {"s_load_": 0.0, "acc_offset_": [0.0, 0.0]}
    diag_names: ClassVar[tuple[str, ...]] = (
        "denominator",
        "tau34_excess",
        "v_arm",
        "v_imp",
        "acc_arm",
        "acc_imp",
        "in_range",
        "extrapolated",
        "chassis_accel",
    )

    def __init__(
        self,
        machine: Machine | str | Path = "reference",
        *,
        damping: str = "ls",
        friction: str = "auto",
        force_offset: bool = False,
        eta: str | Sequence[float] = "auto",
        latency: str = "identify",
        payload_point: str = "implement",
        extrapolate: bool = True,
        extrapolation_gain: float = 10.0,
        chassis_accel: bool = True,
        accel_deadband: float = ACCEL_DEADBAND,
        accel_gate: float | None = None,
        min_denominator: float | None = None,
        range_margin: float = 0.05,
        max_condition: float = 1.0e4,
        max_latency_s: float = 0.25,
        gain_sigma: float = 0.05,
        cutoff_hz: float = 1.5,
        zeta: float = 1.0,
        filter_order: int = 4,
        window_s: float = 10.0,
        median: bool = False,
        settle_s: float | None = None,
    ) -> None:
        super().__init__(
            machine,
            cutoff_hz=cutoff_hz,
            zeta=zeta,
            filter_order=filter_order,
            window_s=window_s,
            median=median,
            settle_s=settle_s,
            eta=eta,
            latency=latency,
        )
        self.damping = damping
        self.friction = friction
        self.force_offset = force_offset
        self.payload_point = payload_point
        self.extrapolate = extrapolate
        self.extrapolation_gain = extrapolation_gain
        self.chassis_accel = bool(chassis_accel)
        if not (math.isfinite(accel_deadband) and accel_deadband >= 0.0):
            raise ValueError(f"accel_deadband must be finite and >= 0, got {accel_deadband}")
        self.accel_deadband = float(accel_deadband)
        self.accel_gate = accel_gate
        self.min_denominator = min_denominator
        self.range_margin = range_margin
        self.max_condition = max_condition
        self.max_latency_s = max_latency_s
        if not (math.isfinite(gain_sigma) and 0.0 <= gain_sigma <= 1.0):
            raise ValueError(f"gain_sigma must be in [0, 1], got {gain_sigma}")
        self.gain_sigma = gain_sigma

    # --- settings helpers --------------------------------------------------------------------
    def _diag_names(self) -> tuple[str, ...]:
        extra = ("payload_x",) if self.payload_point == "estimate" else ()
        return type(self).diag_names + extra

    def _optional_inputs(self) -> tuple[str, ...]:
        return ACC_INPUTS if self.chassis_accel else ()

    def _gravity(self) -> ApparentGravity:
        m = self.machine
        imu = m.spec.sensors.imu_chassis.position
        lever = (float(imu[0] - m.pitch_joint[0]), float(imu[2] - m.pitch_joint[1]))
        off = getattr(self, "acc_offset_", (0.0, 0.0))
        return ApparentGravity(
            self._frontend(), m.g, lever, self.accel_deadband, (float(off[0]), float(off[1]))
        )

    def _needs_pressures(self) -> bool:
        return any(t in ("coul_p", "tanh_p") for t in self._terms())

    def _friction_model(self) -> str:
        """The friction model in use (``"auto"`` resolved by the calibration)."""
        f = self.friction
        if f == "auto":
            f = getattr(self, "report_", {}).get("friction", "full")
        return str(f)

    def _terms(self) -> tuple[str, ...]:
        f = self._friction_model()
        if f not in FRICTION_MODELS:
            raise ValueError(
                f"friction must be 'auto' or one of {sorted(FRICTION_MODELS)}, not {f!r}"
            )
        return FRICTION_MODELS[f] + (("f0",) if self.force_offset else ())

    def _point(self) -> tuple[float, float]:
        if self.payload_point not in PAYLOAD_POINTS:
            raise ValueError(f"payload_point must be one of {PAYLOAD_POINTS}")
        imp = self.machine.spec.loader.implement
        if self.payload_point == "implement":
            return imp.r * math.cos(imp.alpha), imp.r * math.sin(imp.alpha)
        return float(imp.payload_point[0]), float(imp.payload_point[1])

    def _eta_setting(self) -> list[float]:
        if self.eta in ("identify", "auto"):
            s = self.machine.spec.sensors
            return [s.eta_arm, s.eta_arm, s.eta_implement, s.eta_implement]
        return super()._eta_setting()

    def _dmin(self) -> float:
        m = self.machine
        return 0.3 * m.g * m.a3 if self.min_denominator is None else float(self.min_denominator)

    # --- calibration -------------------------------------------------------------------------
    def _fit(self, cols: list[dict[str, F64]], payloads: list[float | None]) -> None:
        if self.damping not in DAMPING_MODES:
            raise ValueError(f"damping must be one of {DAMPING_MODES}, not {self.damping!r}")
        if self.latency not in LATENCY_MODES:
            raise ValueError(f"latency must be one of {LATENCY_MODES}")
        if all(p is None for p in payloads):
            payloads = [0.0] * len(cols)  # a dynamic calibration log is a no-payload log
        if any(p is None for p in payloads):
            raise CalibrationError("give a known payload for every calibration log")
        pl = [float(p) for p in payloads]  # type: ignore[arg-type]
        loaded_log = max(pl) > 0
        info: dict[str, Any] = {}
        if self.friction == "auto":
            info["friction"] = "full_seal" if loaded_log else "full"
            self.report_ = info  # _terms() reads the resolved model from here
        identify_eta = self.eta == "identify" or (
            self.eta == "auto" and self.damping == "ls" and loaded_log
        )
        if self.eta == "identify" and (self.damping != "ls" or not loaded_log):
            raise CalibrationError(
                "eta='identify' needs damping='ls' and a calibration log with a known non-zero "
                "payload (the payload fixes the scale of the pressure factors)"
            )
        m = self.machine
        terms = self._terms()
        px, pz = self._point()
        info.update(terms=list(terms), payload_point=[px, pz], eta_identified_from_payload=False)
        if self.latency == "identify":
            self.delays_, info["latency_search"] = self._search_latency(cols, pl, terms, px, pz)
        self.latency_s_ = self.delays_["pressure"] * self.dt_
        samples = self._samples(cols, pl)
        check_excitation(samples, need_accel=True, need_speed=self.damping != "none")
        kw: dict[str, Any] = {"a2": m.a2, "a3": m.a3, "g": m.g, "px": px, "pz": pz}
        zero = (0.0,) * len(FRICTION_TERMS)
        inflation = max(1.0, self.filter_delay / (self._decimation() * self.dt_))
        if self.damping == "ls":
            sol = solve_problem(
                build_problem(samples, terms=terms, eta=identify_eta, **kw),
                self.max_condition,
                inflation,
            )
            fr_a, fr_i = self._coefs(sol, "arm", terms), self._coefs(sol, "imp", terms)
            if identify_eta:
                ea, ei = sol.get("eta_arm"), sol.get("eta_imp")
                if not (ea > 0 and ei > 0):
                    raise CalibrationError(
                        f"identified pressure factors are not positive: "
                        f"eta_arm={ea:.3g}, eta_imp={ei:.3g}"
                    )
                self.eta_ = [
                    self.eta_[0] * ea,
                    self.eta_[1] * ea,
                    self.eta_[2] * ei,
                    self.eta_[3] * ei,
                ]
                info["eta_identified"] = [ea, ei]
                info["eta_identified_from_payload"] = True
                samples = self._samples(cols, pl)
            fit_samples = samples
        else:
            if self.damping == "ideal":
                loaded = [s for s in samples if s.payload > 0] or samples
                ca, ci, info["ideal_fit"] = fit_against_ideal(
                    loaded, physical_parameters(m), terms=terms, **kw
                )
                fr_a = self._expand(terms, ca)
                fr_i = self._expand(terms, ci)
            else:
                fr_a = fr_i = zero
            fit_samples = [s for s in samples if s.payload == 0] or samples
            sol = solve_problem(
                build_problem(fit_samples, comp=(fr_a, fr_i), **kw), self.max_condition, inflation
            )
        self.pi_ = np.array(
            [sol.get(n) for n in ("pi_d1", "pi_d2", "pi_s1", "pi_s2", "pi_s3", "pi_s4")]
        )
        se = np.sqrt(np.maximum(np.diag(sol.cov), 0.0))
        info["pi_se"] = [
            float(se[sol.names.index(n)])
            for n in ("pi_d1", "pi_d2", "pi_s1", "pi_s2", "pi_s3", "pi_s4")
        ]
        if "eta_identified" in info:
            info["eta_se"] = [
                float(se[sol.names.index(n)]) if n in sol.names else None
                for n in ("eta_arm", "eta_imp")
            ]
        self.friction_arm_ = list(fr_a)
        self.friction_imp_ = list(fr_i)
        self.condition_number_ = sol.condition_number
        self.residual_rms_ = list(sol.sigma)
        self.s_res_ = self._residual_model(fit_samples, sol)
        q = np.concatenate([s.q for s in samples])
        mg = self.range_margin
        self.range_ = [[float(q[:, j].min() - mg), float(q[:, j].max() + mg)] for j in range(3)]
        info["nominal_pi"] = physical_parameters(m).tolist()
        info["samples_used"] = int(sum(s.q.shape[0] for s in samples))
        self.report_ = info
        self._kp: KernelParams | None = None
        self.acc_offset_ = self._fit_acc_offset(cols)

    def _fit_acc_offset(self, cols: list[dict[str, F64]]) -> list[float]:
        """The IMU's offset [m/s²] (chassis x, z): the median of what it reads beyond the
        attitude over the calibration logs (:meth:`ApparentGravity.residual`). A calibration
        log is recorded standing, so the chassis does not accelerate on average and what is
        left is the IMU's mounting and bias; (0, 0) without the IMU's channels."""
        ag = self._gravity()  # the residual does not use the offset
        parts = [ag.residual(c, self._frontend().batch(c)) for c in cols]
        rx = np.concatenate([p[0] for p in parts])
        rz = np.concatenate([p[1] for p in parts])
        ok = np.isfinite(rx) & np.isfinite(rz)
        if not ok.any():
            return [0.0, 0.0]
        return [float(np.median(rx[ok])), float(np.median(rz[ok]))]

    def _decimation(self) -> int:
        return max(1, int(1.0 / (20.0 * self.cutoff_hz * self.dt_)))

    def _samples(self, cols: list[dict[str, F64]], pl: list[float]) -> list[Samples]:
        fe = self._frontend()
        arm, imp = self._cyls()
        k = self._decimation()
        out = []
        for c, p in zip(cols, pl, strict=True):
            o = fe.batch(c)
            mask = o.ok.copy()
            sel = np.zeros_like(mask)
            sel[::k] = True
            out.append(make_samples(o, mask & sel, arm, imp, p))
        return out

    def _search_latency(
        self,
        cols: list[dict[str, F64]],
        pl: list[float],
        terms: tuple[str, ...],
        px: float,
        pz: float,
    ) -> tuple[dict[str, int], dict[str, Any]]:
        m = self.machine
        kw: dict[str, Any] = {"a2": m.a2, "a3": m.a3, "g": m.g, "px": px, "pz": pz}
        cost: dict[int, float] = {}

        def evaluate(d: int) -> float:
            if d not in cost:
                self.delays_ = {"pitch": d, "arm": 0, "implement": 0, "pressure": d}
                try:
                    sol = solve_problem(
                        build_problem(self._samples(cols, pl), terms=terms, **kw), math.inf
                    )
                    cost[d] = math.sqrt(sol.sigma[0] * sol.sigma[1])
                except (CalibrationError, np.linalg.LinAlgError):
                    cost[d] = math.inf
            return cost[d]

        step = max(1, round(0.005 / self.dt_))
        top = round(self.max_latency_s / self.dt_)
        best = min(range(0, top + 1, step), key=evaluate)
        best = min(range(max(0, best - step), min(top, best + step) + 1), key=evaluate)
        delays = {"pitch": best, "arm": 0, "implement": 0, "pressure": best}
        self.delays_ = delays
        return delays, {
            "best_s": best * self.dt_,
            "cost": {f"{d * self.dt_:.4f}": c for d, c in sorted(cost.items())},
        }

    @staticmethod
    def _expand(terms: tuple[str, ...], coefs: Sequence[float]) -> tuple[float, ...]:
        d = dict(zip(terms, coefs, strict=True))
        return tuple(float(d.get(t, 0.0)) for t in FRICTION_TERMS)

    def _coefs(self, sol: Any, cyl: str, terms: tuple[str, ...]) -> tuple[float, ...]:
        return self._expand(terms, [sol.get(f"{t}_{cyl}") for t in terms])

    def _residual_model(self, samples: list[Samples], sol: Any) -> list[float]:
        n4 = sum(s.q.shape[0] for s in samples)
        r = sol.residual
        # rows are [τ4 (n), τ34 (n)] per log, in order
        r34, e23, w23, off = [], [], [], 0
        for s in samples:
            n = s.q.shape[0]
            r34.append(r[off + n : off + 2 * n])
            e23.append(s.qdd[:, 0] + s.qdd[:, 1])
            w23.append(s.qd[:, 0] + s.qd[:, 1])
            off += 2 * n
        del n4
        s0, s1, s2 = fit_residual_variance(
            np.concatenate(e23), np.concatenate(w23), np.concatenate(r34)
        )
        # parameter uncertainty, averaged over the calibration states (π block only)

        m = self.machine
        q = np.concatenate([s.q for s in samples])
        qd = np.concatenate([s.qd for s in samples])
        qdd = np.concatenate([s.qdd for s in samples])
        y = loader_regressor(q, qd, qdd, m.a2, m.a3, m.g)[:, 1, :]
        idx = [sol.names.index(n) for n in ("pi_d1", "pi_d2", "pi_s1", "pi_s2", "pi_s3", "pi_s4")]
        C = sol.cov[np.ix_(idx, idx)]
        par = float(np.mean(np.einsum("ni,ij,nj->n", y, C, y)))
        return [s0 + par, s1, s2]

    # --- zero (tare) --------------------------------------------------------------------------
    def zero(
        self,
        log: Any,
        *,
        limit_kg: float | None = None,
        when: str | None = None,
    ) -> dict[str, Any]:
        """Tare from an empty-bucket recording (a hold at the carry pose, or one empty lift):
        re-estimate one force offset per cylinder (the ``f0`` term of its friction model) so
        that the calibrated model reads 0 kg on it; one pose gives two torque equations (τ4,
        τ34), hence two offsets, not four transducer zeros.

        Args:
            log: The empty recording (a Log, DataFrame or path).
            limit_kg: Refuse a zero whose shift reads as more than this payload [kg]
                (default 5 % of the rated payload).
            when: Time stamp of the zero (default: now, UTC, ISO 8601).

        Returns:
            The zero's record (also appended to :attr:`zeros`, saved in the calibration file):
            time, log, the offsets' change per cylinder [N], the payload it shifts [kg].

        Raises:
            CalibrationError: too few steady samples, or a shift above ``limit_kg`` ("not
                empty?").
        """
        self._check()
        lg = as_log(log, self.channels())
        cols = self._columns(lg, self.dt_)
        o = self._frontend().batch(cols)
        P = self._params()
        with np.errstate(all="ignore"):
            M, den, d34, _, _, _, tau4 = payload_kernel(
                VECTOR,
                P,
                *(o.t2, o.t3, o.t4, o.w2, o.w3, o.w4, o.e2, o.e3, o.e4),
                *(o.fa, o.fi, o.pa, o.pi),
            )
        use = np.asarray(o.ok, dtype=bool) & np.isfinite(d34) & (np.abs(den) >= self._dmin())
        steady = use & (np.abs(o.w3) < 0.05) & (np.abs(o.w4) < 0.05)
        if steady.sum() >= 500:
            use = steady
        if use.sum() < 200:
            raise CalibrationError(
                f"zero: only {int(use.sum())} usable samples in {lg.path or 'the log'}; record "
                "an empty-bucket hold at the carry pose of a few seconds"
            )
        q = np.stack([o.t2, o.t3, o.t4], -1)[use]
        qd = np.stack([o.w2, o.w3, o.w4], -1)[use]
        qdd = np.stack([o.e2, o.e3, o.e4], -1)[use]
        m = self.machine
        y4 = loader_regressor(q, qd, qdd, m.a2, m.a3, m.g)[:, 0, :]
        r4 = tau4[use] - y4 @ np.asarray(self.pi_, dtype=float)
        arm, imp = self._cyls()

        J3 = jacobian(VECTOR, arm, o.t3[use])
        J4 = jacobian(VECTOR, imp, o.t4[use])
        d_imp = float(np.sum(J4 * r4) / np.sum(J4 * J4))
        r34 = d34[use] + J4 * d_imp  # τ4's share of τ34 once the implement is zeroed
        d_arm = float(np.sum(J3 * r34) / np.sum(J3 * J3))
        shift_kg = float(np.median(M[use]))
        limit = 0.05 * rated_payload(m) if limit_kg is None else float(limit_kg)
        rec = {
            "time": when or datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "log": lg.path,
            "samples": int(use.sum()),
            "force_offset_change_n": {"arm": d_arm, "implement": d_imp},
            "payload_before_kg": shift_kg,
            "limit_kg": limit,
        }
        if abs(shift_kg) > limit:
            raise CalibrationError(
                f"zero refused: the empty recording reads {shift_kg:.0f} kg (limit ±{limit:.0f} "
                "kg): not empty? Empty the bucket and record the hold again"
            )
        fa, fi = list(self.friction_arm_), list(self.friction_imp_)
        k = FRICTION_TERMS.index("f0")
        fa[k] += d_arm
        fi[k] += d_imp
        self.friction_arm_, self.friction_imp_ = fa, fi
        self._kp = None
        self.zeros = [*getattr(self, "zeros", []), rec]
        self.reset()
        return rec

    # --- the model ---------------------------------------------------------------------------
    def _cyls(self) -> tuple[Cyl, Cyl]:
        return (
            Cyl.of(cylinder_geometry(self.machine, "arm")),
            Cyl.of(cylinder_geometry(self.machine, "implement")),
        )

    def _params(self) -> KernelParams:
        kp: KernelParams | None = getattr(self, "_kp", None)
        if kp is None:
            m = self.machine
            arm, imp = self._cyls()
            px, pz = self._point()
            kp = KernelParams(
                tuple(float(v) for v in self.pi_),
                m.a2,
                m.a3,
                m.g,
                px,
                pz,
                arm,
                imp,
                tuple(self.friction_arm_),
                tuple(self.friction_imp_),
                tuple(self.s_res_),  # type: ignore[arg-type]
            )
            self._kp = kp
        return kp

    def _after_load(self) -> None:
        self._kp = None
        self.delays_ = {k: int(v) for k, v in self.delays_.items()}
        self.eta_ = [float(v) for v in self.eta_]

    def _valid(
        self, o: Any, ok: Any, den: Any, t2: Any, t3: Any, t4: Any, e23: Any, e234: Any
    ) -> tuple[Any, Any, Any]:
        """(valid, in the calibrated range, distance outside it [rad])."""
        r = self.range_
        inr = (
            (t2 >= r[0][0])
            & (t2 <= r[0][1])
            & (t3 >= r[1][0])
            & (t3 <= r[1][1])
            & (t4 >= r[2][0])
            & (t4 <= r[2][1])
        )
        # σ widens outside the arm's and the implement's range: the chassis pitch (θ2) turns
        # only gravity's direction, exact in the rigid-body model at any pitch
        dist = 0.0
        for x, (lo, hi) in zip((t3, t4), r[1:], strict=True):
            d = o.maximum(o.maximum(lo - x, x - hi), 0.0)
            dist = o.maximum(dist, d)
        v = ok & (o.abs(den) >= self._dmin())
        if not self.extrapolate:
            v = v & inr
        if self.accel_gate is not None:
            a = float(self.accel_gate)
            v = v & (o.abs(e23) <= a) & (o.abs(e234) <= a)
        return v, inr, dist

    def _sigma(self, o: Any, var34: Any, den: Any, M: Any, dist: Any) -> Any:
        """σ of the payload [kg]: the residual model's torque variance through the
        denominator (eq. 13), the load-proportional part identified from the known-payload
        calibration logs (:meth:`_fit_sigma`), widened outside the calibrated range."""
        s_load = float(getattr(self, "s_load_", 0.0))
        return o.sqrt(var34 / (den * den) + s_load * M * M) * (1.0 + self.extrapolation_gain * dist)

    def _fit_sigma(self, cols: list[dict[str, F64]], payloads: list[float | None]) -> None:
        """The load-proportional variance ``s_load_`` [-] of σ² = σ²_residual + s_load·M̂²:
        the excess of the mean squared error over the mean residual variance on the
        calibration logs with a known non-zero payload, per kg² of that payload (the gain
        errors the empty log cannot show: η, seal friction under pressure). Without such a
        log the gain is not measured at all: ``gain_sigma²`` (a relative standard uncertainty
        of the scale, *assumed*: a third of the η_P span 0.85…1.15 the check accepts), so that
        the conservative payload m̂ + 2σ covers a scale that was never checked against a known
        load."""
        self.s_load_ = 0.0
        self._kp = None
        num = den_ = 0.0
        for c, pl in zip(cols, payloads, strict=True):
            if pl is None or pl <= 0.0:
                continue
            r = self._batch(c)
            v = np.asarray(r["valid"], dtype=bool) & np.isfinite(r["payload_mass"])
            if v.sum() < 10:
                continue
            e2 = (r["payload_mass"][v] - pl) ** 2
            s2 = r["payload_sigma"][v] ** 2
            num += float(np.sum(e2 - s2))
            den_ += float(v.sum()) * pl * pl
        self.s_load_ = max(0.0, num / den_) if den_ > 0.0 else float(self.gain_sigma) ** 2

    # --- batch -------------------------------------------------------------------------------
    def _batch(self, cols: dict[str, F64]) -> dict[str, NDArray[Any]]:
        o = self._frontend().batch(cols)
        P = self._params()
        if self.chassis_accel:
            shift, gs, accel = self._gravity().batch(cols, o)
        else:
            shift, gs, accel = np.zeros(o.t2.size), np.ones(o.t2.size), np.zeros(o.t2.size)
        t2g = o.t2 - shift  # θ2 of the apparent gravity (θ2 = β − pitch)
        with np.errstate(all="ignore"):
            M, den, d34, var34, v3, v4, tau4 = _kernel_blocks(
                P, t2g, o.t3, o.t4, o.w2, o.w3, o.w4, o.e2, o.e3, o.e4, o.fa, o.fi, o.pa, o.pi, gs
            )
            e23, e234 = o.e2 + o.e3, o.e2 + o.e3 + o.e4
            valid, inr, dist = self._valid(VECTOR, o.ok, den, o.t2, o.t3, o.t4, e23, e234)
            sigma = self._sigma(VECTOR, var34, den, M, dist)
            res: dict[str, NDArray[Any]] = {
                "denominator": den,
                "tau34_excess": d34,
                "v_arm": v3,
                "v_imp": v4,
                "acc_arm": e23,
                "acc_imp": e234,
                "in_range": inr,
                "extrapolated": ~inr,
                "chassis_accel": accel,
            }
            if self.payload_point == "estimate":
                cs = SimpleNamespace(**{k: getattr(o, k) for k in _COG_STATES[1:-1]})
                cs.t2, cs.gs = t2g, gs
                mm, u, okc = self._cog(VECTOR, P, cs, d34, tau4, den)
                valid = valid & okc
                M = np.where(okc, mm, M)
                ws = WindowStats(self._window())
                su = ws.batch(u, valid)["mean"]
                sm = ws.batch(mm, valid)["mean"]
                res["payload_x"] = np.divide(su, sm, out=np.full_like(su, np.nan), where=sm != 0)
        valid = valid & np.isfinite(M)
        res.update(payload_mass=M, payload_sigma=sigma, valid=valid)
        return res

    def _cog(
        self, o: Any, P: KernelParams, s: Any, d34: Any, tau4: Any, den: Any
    ) -> tuple[Any, Any, Any]:
        if o is VECTOR and np.size(d34) > COG_CHUNK:
            # element-wise and stateless: in blocks, so that its ~30 whole-log temporaries
            # (≈ 850 MB on a 1-hour 1 kHz log) are never alive at once
            n = np.size(d34)
            mm, u, okc = np.empty(n), np.empty(n), np.empty(n, dtype=bool)
            for a in range(0, n, COG_CHUNK):
                b = slice(a, min(n, a + COG_CHUNK))
                blk = SimpleNamespace(**{k: getattr(s, k)[b] for k in _COG_STATES})
                mm[b], u[b], okc[b] = self._cog(o, P, blk, d34[b], tau4[b], den[b])
            return mm, u, okc
        mm, u = payload_cog_kernel(
            o, P, s.t2, s.t3, s.t4, s.w2, s.w3, s.w4, s.e2, s.e3, s.e4, d34, tau4, s.gs
        )
        # trust the joint solve only where it is well posed and agrees in sign with eq. 13
        okc = (mm == mm) & (o.abs(d34 / den - mm) <= 0.5 * o.abs(d34 / den) + 50.0)
        return mm, u, okc

    # --- stream ------------------------------------------------------------------------------
    def _stream_init(self) -> Any:
        st: dict[str, Any] = {"fe": self._frontend().stream(), "P": self._params()}
        st["ag"] = self._gravity().stream() if self.chassis_accel else None
        if self.payload_point == "estimate":
            st["wu"] = WindowStats(self._window()).stream()
            st["wm"] = WindowStats(self._window()).stream()
        return st

    def _stream_step(self, st: Any, raw: list[float]) -> tuple[Any, ...]:
        r = st["fe"].step(raw[:7] if len(raw) > 7 else raw)
        nan = math.nan
        est = self.payload_point == "estimate"
        if r is None:
            if est:
                st["wu"].step(nan, False)
                st["wm"].step(nan, False)
            return (nan, nan, False, nan, nan, nan, nan, nan, nan, False, False, nan) + (
                (nan,) if est else ()
            )
        (t2, t3, t4, w2, w3, w4, e2, e3, e4, fa, fi, pa, pim), ok = r
        P = st["P"]
        ag = st["ag"]
        shift, gs, accel = (0.0, 1.0, 0.0) if ag is None else ag.step(*raw[7:10], t2, w2, e2)
        t2g = t2 - shift
        M, den, d34, var34, v3, v4, tau4 = _scalar_kernel(
            P, t2g, t3, t4, w2, w3, w4, e2, e3, e4, fa, fi, pa, pim, gs
        )
        e23, e234 = e2 + e3, e2 + e3 + e4
        valid, inr, dist = self._valid(SCALAR, ok, den, t2, t3, t4, e23, e234)
        sigma = self._sigma(SCALAR, var34, den, M, dist) if den else nan
        extra: tuple[float, ...] = ()
        if est:
            s = _S(t2g, t3, t4, w2, w3, w4, e2, e3, e4, gs)
            try:
                mm, u, okc = self._cog(SCALAR, P, s, d34, tau4, den)
            except ZeroDivisionError:
                mm, u, okc = nan, nan, False
            valid = valid and okc
            if okc:
                M = mm
            _, su, _, _ = st["wu"].step(u, valid)
            _, sm, _, _ = st["wm"].step(mm, valid)
            extra = (su / sm if sm else nan,)
        valid = bool(valid) and math.isfinite(M)
        return (M, sigma, valid, den, d34, v3, v4, e23, e234, bool(inr), not inr, accel, *extra)


class _S:
    __slots__ = ("e2", "e3", "e4", "gs", "t2", "t3", "t4", "w2", "w3", "w4")

    def __init__(self, *v: float) -> None:
        (
            self.t2,
            self.t3,
            self.t4,
            self.w2,
            self.w3,
            self.w4,
            self.e2,
            self.e3,
            self.e4,
            self.gs,
        ) = v


def _kernel_blocks(P: KernelParams, *a: F64) -> tuple[F64, ...]:
    """:func:`payload_kernel` over whole arrays, in blocks of :data:`COG_CHUNK` samples: it is
    element-wise and stateless, and its ~25 temporaries would otherwise all be whole-log
    arrays at once (≈ 700 MB on a 1-hour 1 kHz log); a block's stay in the cache too."""
    n = a[0].size
    out = [np.empty(n) for _ in range(7)]
    for b0 in range(0, n, COG_CHUNK):
        b = slice(b0, min(n, b0 + COG_CHUNK))
        for dst, v in zip(out, payload_kernel(VECTOR, P, *(x[b] for x in a)), strict=True):
            dst[b] = v
    return tuple(out)


def _scalar_kernel(P: KernelParams, *a: float) -> tuple[float, ...]:
    try:
        return payload_kernel(SCALAR, P, *a)
    except ZeroDivisionError:
        return (math.nan,) * 7
