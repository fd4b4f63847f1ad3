"""``interpolation``: the industry method (Kyrtsos & Worrell 1990, US4919222; as benchmarked by
Yung et al. 2016).

Calibration: lift each known load (at least two; the classic pair is empty and a heavy load)
through the angle window. Per load, a second-order polynomial of the arm cylinder's rod force
against the arm angle (``F_k(φ)``, ``np.polyfit`` over the lifting samples in the window).

Estimation: during a lift, at each sample inside the window, the payload by linear
interpolation between the curves of the two loads that bracket the measured force at the
current angle (extrapolating from the outer pair beyond them),

    m(φ, F) = M_j + (M_{j+1} − M_j)·(F − F_j(φ)) / (F_{j+1}(φ) − F_j(φ)),

and the lift's payload is the mean of ``m`` over its samples in the window, emitted when the
lift ends (or passes the window's top). ``payload_sigma``: the spread of ``m`` within the lift
combined with the curve-fit
residual mapped to kilograms.

``φ`` is the arm chord's angle relative to the chassis (the boom-angle sensor's angle, as on
the machines the method was made for); ``F = η·(A_cap·p_cap − A_rod·p_rod)`` (eq. 1-5), low-
passed by the shared front-end.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from loadtwin.errors import CalibrationError
from loadtwin.estimation.lifts import LiftEstimator, segment
from loadtwin.machine import Machine

F64 = NDArray[np.float64]


class InterpolationEstimator(LiftEstimator):
    """Linear interpolation between force-angle curves of known loads (module docstring).

    Args:
        angle_window: (lo, hi) arm angle φ [rad] where lifts are weighed; default: the range
            that every calibration load's lifts cover, less 5 % at each end.
        degree: Polynomial degree of each force curve (2, as the method).
        lift_speed_on, lift_speed_off, min_lift_span, min_lift_samples: see
            :class:`~loadtwin.estimation.lifts.LiftEstimator`.
        Others: see :class:`~loadtwin.estimation.base.PayloadEstimator`.
    """

    method = "interpolation"
    learned_names: ClassVar[tuple[str, ...]] = (
        "dt_",
        "delays_",
        "eta_",
        "loads_",
        "coefs_",
        "window_",
        "fit_rms_",
        "sigma_cal_",
    )
    learned_shapes: ClassVar[dict[str, tuple[int, ...]]] = {
        "dt_": (),
        "eta_": (4,),
        "loads_": (-1,),
        "coefs_": (-1, -1),
        "window_": (2,),
        "fit_rms_": (-1,),
        "sigma_cal_": (),
    }
    sum_names = ("m", "m2")

    def __init__(
        self,
        machine: Machine | str | Path = "reference",
        *,
        angle_window: Sequence[float] | None = None,
        degree: int = 2,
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
        self.angle_window = angle_window
        self.degree = degree
        self.lift_speed_on = lift_speed_on
        self.lift_speed_off = lift_speed_off
        self.min_lift_span = min_lift_span
        self.min_lift_samples = min_lift_samples

    # --- calibration -------------------------------------------------------------------------
    def _fit(self, cols: list[dict[str, F64]], payloads: list[float | None]) -> None:
        if len(cols) < 2 or any(p is None for p in payloads):
            raise CalibrationError(
                "interpolation needs at least two calibration logs, each with its known payload "
                "(e.g. an empty and a loaded implement lifted through the angle window)"
            )
        loads = [float(p) for p in payloads]  # type: ignore[arg-type]
        if len(set(loads)) != len(loads):
            raise CalibrationError(f"the known payloads must differ, got {loads}")
        fe = self._frontend()
        beta = self.machine.beta
        data = []
        for c, load in zip(cols, loads, strict=True):
            o = fe.batch(c)
            phi = o.t3 + beta
            lb = segment(self._rule(top=False), o.w3, o.ok, o.ok, phi, {})
            sel = lb.lifting & o.ok
            if sel.sum() < self.min_lift_samples:
                raise CalibrationError(
                    f"the {load:g} kg log has no lifting motion (arm rate above "
                    f"{self.lift_speed_on} rad/s): lift the arm through the angle window"
                )
            data.append((load, phi[sel], o.fa[sel]))
        lo, hi = self._calibration_window([p for _, p, _ in data])
        order = np.argsort(loads)
        coefs, rms, slope = [], [], []
        for j in order:
            _load, phi, f = data[int(j)]
            w = (phi >= lo) & (phi <= hi)
            if w.sum() <= self.degree + 1:
                raise CalibrationError(
                    f"too few lifting samples of the {_load:g} kg log in the "
                    f"window [{lo:.3f}, {hi:.3f}] rad"
                )
            cf = np.asarray(np.polyfit(phi[w], f[w], self.degree), dtype=float)
            coefs.append(cf)
            rms.append(float(np.sqrt(np.mean((f[w] - np.polyval(cf, phi[w])) ** 2))))
        grid = np.linspace(lo, hi, 50)
        curves = np.array([np.polyval(cf, grid) for cf in coefs])
        sl = np.sort(loads)
        gaps = np.diff(curves, axis=0)
        if np.any(gaps <= 0):
            raise CalibrationError(
                "the force curves of the calibration loads cross inside the "
                "angle window: the heavier load must need more force"
            )
        slope = (np.diff(sl)[:, None] / gaps).mean()
        self.loads_ = sl
        self.coefs_ = np.array(coefs)
        self.window_ = [lo, hi]
        self.fit_rms_ = np.array(rms)
        self.sigma_cal_ = float(np.sqrt(np.mean(np.square(rms))) * slope)

    def _inconsistent(self) -> tuple[str, str] | None:
        n = len(self.loads_)
        if n < 2:
            return "loads_", f"{n} calibration load(s): interpolation needs at least 2"
        if np.shape(self.coefs_) != (n, self.degree + 1):
            return "coefs_", (
                f"shape {np.shape(self.coefs_)}: one curve of {self.degree + 1} coefficients "
                f"per load of learned.loads_ ({n})"
            )
        if len(self.fit_rms_) != n:
            return "fit_rms_", f"{len(self.fit_rms_)} values: one per load of learned.loads_ ({n})"
        return None

    def _learned_from_json(self, name: str, value: Any) -> Any:
        if name == "coefs_":
            return np.array(value, dtype=float)
        return super()._learned_from_json(name, value)

    # --- per sample / per lift ---------------------------------------------------------------
    def _per_sample(
        self, o: Any, t2: Any, t3: Any, t4: Any, w3: Any, fa: Any, ok: Any
    ) -> tuple[Any, Any, dict[str, Any], Any]:
        phi = t3 + self.machine.beta
        curves = []
        for c in self.coefs_:
            v = 0.0 * phi + float(c[0])
            for k in c[1:]:
                v = v * phi + float(k)  # Horner
            curves.append(v)
        L = [float(x) for x in self.loads_]

        def pair(j: int) -> Any:
            return L[j] + (L[j + 1] - L[j]) * (fa - curves[j]) / (curves[j + 1] - curves[j])

        m = pair(len(L) - 2)
        for j in range(len(L) - 3, -1, -1):
            m = o.where(fa < curves[j + 1], pair(j), m)
        lo, hi = self.window_
        use = (phi >= lo) & (phi <= hi)
        return use, phi, {"m": m, "m2": m * m}, m

    def _lift_value(self, sums: dict[str, Any], count: Any) -> tuple[Any, Any]:
        mean = sums["m"] / count
        var = sums["m2"] / count - mean * mean
        var = var * (var > 0)
        sc = self.sigma_cal_
        return mean, (var + sc * sc) ** 0.5
