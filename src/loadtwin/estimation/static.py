"""``static``: Yung, Freidovich & Vázquez 2016, the gravitational model about the arm pivot.

Model (their eq. 2-3, in this project's 3R chain): during lifting the arm joint torque from the
arm cylinder's pressures by virtual work, ``τ3 = J3(θ3)·F_arm``, balances the gravity torques
of the arm, the implement and the payload about the arm pivot (inertia, Coriolis and friction
neglected):

    τ3 = g·[M_arm·r3·cos(θ23 + α3) + (M_imp + M)·a3·cos θ23 + M_imp·r4·cos(θ234 + α4)
            + M·r_p·cos(θ234 + α_p)]

* Calibration: the arm (boom) COG ``(r3, α3)`` identified with one known payload by nonlinear
  least squares (:func:`scipy.optimize.least_squares`, started at the machine file's COG) over
  the lifting samples; the implement's mass and COG and the arm's mass from the machine file.
* Estimation: per lift, the payload by linear least squares over its samples in the angle
  window,
  ``M = Σ ℓ·Δτ / Σ ℓ²`` with ``Δτ = τ3 − τ3(M = 0)`` and the lever ``ℓ = g·(a3·cos θ23 +
  r_p·cos(θ234 + α_p))``, emitted when the lift ends. The payload sits at the implement's COG
  (``payload_point="implement"``, as Yung et al.) or at the machine file's payload point
  (``"nominal"``). A lift ends when the arm stops rising or passes the window's top.
  ``payload_sigma``: the lift's residual RMS over its RMS lever.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from loadtwin.errors import CalibrationError
from loadtwin.estimation.lifts import LiftEstimator, segment
from loadtwin.estimation.model import VECTOR, Cyl, jacobian
from loadtwin.kinematics import cylinder_geometry
from loadtwin.machine import Machine

F64 = NDArray[np.float64]


class StaticEstimator(LiftEstimator):
    """Yung et al. 2016 (module docstring).

    Args:
        payload_point: ``"implement"`` or ``"nominal"``.
        angle_window: (lo, hi) arm angle φ [rad] of the samples used (calibration and
            estimation); default: the range the calibration lifts cover, less 5 % each end.
        loss: ``least_squares`` loss of the COG fit (``"linear"`` as the paper, or a robust
            one such as ``"soft_l1"``).
        lift_speed_on, lift_speed_off, min_lift_span, min_lift_samples: see
            :class:`~loadtwin.estimation.lifts.LiftEstimator`.
        Others: see :class:`~loadtwin.estimation.base.PayloadEstimator`.
    """

    method = "static"
    learned_names: ClassVar[tuple[str, ...]] = (
        "dt_",
        "delays_",
        "eta_",
        "r3_",
        "alpha3_",
        "fit_rms_",
        "cog_shift_",
        "window_",
    )
    learned_shapes: ClassVar[dict[str, tuple[int, ...]]] = {
        "dt_": (),
        "eta_": (4,),
        "r3_": (),
        "alpha3_": (),
        "fit_rms_": (),
        "cog_shift_": (2,),
        "window_": (2,),
    }
    sum_names = ("lt", "ll", "tt")

    def __init__(
        self,
        machine: Machine | str | Path = "reference",
        *,
        payload_point: str = "implement",
        loss: str = "linear",
        angle_window: Sequence[float] | None = None,
        lift_speed_on: float = 0.03,
        lift_speed_off: float = 0.01,
        min_lift_span: float = 0.15,
        min_lift_samples: int = 50,
        cutoff_hz: float = 1.5,
        zeta: float = 1.0,
        filter_order: int = 4,
        window_s: float = 10.0,
        median: bool = False,
        settle_s: float | None = None,
        eta: str | Sequence[float] = "machine",
        latency: str = "none",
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
        self.payload_point = payload_point
        self.loss = loss
        self.angle_window = angle_window
        self.lift_speed_on = lift_speed_on
        self.lift_speed_off = lift_speed_off
        self.min_lift_span = min_lift_span
        self.min_lift_samples = min_lift_samples

    def _point(self) -> tuple[float, float]:
        imp = self.machine.spec.loader.implement
        if self.payload_point == "implement":
            return imp.r * math.cos(imp.alpha), imp.r * math.sin(imp.alpha)
        if self.payload_point == "nominal":
            return float(imp.payload_point[0]), float(imp.payload_point[1])
        raise ValueError(
            f"payload_point must be 'implement' or 'nominal', not {self.payload_point!r}"
        )

    def _gravity(self, o: Any, t2: Any, t3: Any, t4: Any, r3: float, a3: float) -> tuple[Any, Any]:
        """(τ3 at M = 0, payload lever ℓ) [N·m, N·m/kg]."""
        m = self.machine
        ld = m.spec.loader
        g = m.g
        t23 = t2 + t3
        t234 = t23 + t4
        c23 = o.cos(t23)
        c234, s234 = o.cos(t234), o.sin(t234)
        s23 = o.sin(t23)
        ix, iz = (
            ld.implement.r * math.cos(ld.implement.alpha),
            ld.implement.r * math.sin(ld.implement.alpha),
        )
        px, pz = self._point()
        ax, az = r3 * math.cos(a3), r3 * math.sin(a3)
        tau0 = g * (
            ld.arm.mass * (ax * c23 - az * s23)
            + ld.implement.mass * (m.a3 * c23 + ix * c234 - iz * s234)
        )
        lever = g * (m.a3 * c23 + px * c234 - pz * s234)
        return tau0, lever

    # --- calibration -------------------------------------------------------------------------
    def _fit(self, cols: list[dict[str, F64]], payloads: list[float | None]) -> None:
        if any(p is None for p in payloads):
            raise CalibrationError("static needs the known payload of every calibration log")
        self._point()
        fe = self._frontend()
        arm = Cyl.of(cylinder_geometry(self.machine, "arm"))
        qs, taus, masses, phis = [], [], [], []
        beta = self.machine.beta
        outs = []
        for c, load in zip(cols, payloads, strict=True):
            o = fe.batch(c)
            lb = segment(self._rule(top=False), o.w3, o.ok, o.ok, o.t3 + beta, {})
            sel = lb.lifting & o.ok
            if sel.sum() < self.min_lift_samples:
                raise CalibrationError(
                    f"the {load:g} kg log has no lifting motion (arm rate above "
                    f"{self.lift_speed_on} rad/s): lift the arm with the known payload"
                )
            outs.append((o, sel, load))
            phis.append(o.t3[sel] + beta)
        lo, hi = self._calibration_window(phis)
        self.window_ = [lo, hi]
        for o, sel, load in outs:
            phi = o.t3 + beta
            sel = sel & (phi >= lo) & (phi <= hi)
            qs.append((o.t2[sel], o.t3[sel], o.t4[sel]))
            taus.append(jacobian(VECTOR, arm, o.t3[sel]) * o.fa[sel])
            masses.append(np.full(int(sel.sum()), float(load)))  # type: ignore[arg-type]
        t2 = np.concatenate([q[0] for q in qs])
        t3 = np.concatenate([q[1] for q in qs])
        t4 = np.concatenate([q[2] for q in qs])
        tau = np.concatenate(taus)
        mass = np.concatenate(masses)
        if np.ptp(t3) < self.min_lift_span:
            raise CalibrationError(
                f"the calibration lifts span {np.ptp(t3):.3f} rad of arm "
                f"angle; at least {self.min_lift_span} rad needed"
            )

        def resid(x: F64) -> F64:
            tau0, lever = self._gravity(VECTOR, t2, t3, t4, float(x[0]), float(x[1]))
            return np.asarray((tau0 + mass * lever - tau) / 1.0e3)

        arm_b = self.machine.spec.loader.arm
        x0 = np.array([arm_b.r, arm_b.alpha])
        sol = least_squares(
            resid,
            x0,
            loss=self.loss,
            x_scale=[0.1, 0.05],
            bounds=([0.0, -math.pi], [3.0 * self.machine.a3, math.pi]),
        )
        if not sol.success:
            raise CalibrationError(f"the boom COG fit did not converge: {sol.message}")
        self.r3_ = float(sol.x[0])
        self.alpha3_ = float(sol.x[1])
        self.fit_rms_ = float(np.sqrt(np.mean((resid(sol.x) * 1e3) ** 2)))
        # standard errors from the Gauss-Newton covariance s²·(JᵀJ)⁻¹ at the solution
        n_res = max(1, sol.fun.size - 2)
        s2 = float(np.sum(sol.fun**2)) / n_res
        try:
            cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
            self._fit_se = [float(v) for v in np.sqrt(np.maximum(np.diag(cov), 0.0))]
        except np.linalg.LinAlgError:
            self._fit_se = [math.inf, math.inf]
        nom = np.array([arm_b.r * math.cos(arm_b.alpha), arm_b.r * math.sin(arm_b.alpha)])
        new = np.array([self.r3_ * math.cos(self.alpha3_), self.r3_ * math.sin(self.alpha3_)])
        self.cog_shift_ = (new - nom).tolist()

    # --- per sample / per lift ---------------------------------------------------------------
    def _per_sample(
        self, o: Any, t2: Any, t3: Any, t4: Any, w3: Any, fa: Any, ok: Any
    ) -> tuple[Any, Any, dict[str, Any], Any]:
        arm = getattr(self, "_arm_cyl", None)
        if arm is None:
            arm = self._arm_cyl = Cyl.of(cylinder_geometry(self.machine, "arm"))
        tau = jacobian(o, arm, t3) * fa
        tau0, lever = self._gravity(o, t2, t3, t4, self.r3_, self.alpha3_)
        d = tau - tau0
        phi = t3 + self.machine.beta
        lo, hi = self.window_
        use = (o.abs(lever) > 0.1 * self.machine.g * self.machine.a3) & (phi >= lo) & (phi <= hi)
        return use, phi, {"lt": lever * d, "ll": lever * lever, "tt": d * d}, d / lever

    def _lift_value(self, sums: dict[str, Any], count: Any) -> tuple[Any, Any]:
        M = sums["lt"] / sums["ll"]
        res = sums["tt"] - 2.0 * M * sums["lt"] + M * M * sums["ll"]
        res = res * (res > 0)
        return M, (res / sums["ll"]) ** 0.5
