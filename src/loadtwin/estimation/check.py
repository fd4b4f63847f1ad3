"""A calibration that checks itself: findings in plain words and units, and a verdict.

Two checks, both on sensor channels and the nominal machine file only:

* :func:`check_logs` (``loadtwin calibrate METHOD LOG... --check``), before any fitting: does
  each log have what the method needs (motion of each joint, lifting, a known payload), do its
  pressures hold the machine as the machine file says they should (the sign tells cap and rod
  swapped, the size a wrong unit, a loaded log's excess a wrong known payload), and how much of
  the machine's strokes the logs cover; each shortfall says what to record in addition.
* :func:`check_calibration`, after fitting: each identified parameter with its standard error
  against its physical range, the residual against the sensor noise, the condition number,
  the calibration's own known payloads estimated back.

Each finding is ``ok``, ``warning`` or ``refused``; the verdict is ``good`` (no warning),
``usable, with warnings`` or ``refused`` (any refusal). ``loadtwin calibrate`` does not write a
refused calibration unless ``--accept-warnings``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from loadtwin.dynamics import loader_regressor, physical_parameters
from loadtwin.errors import CalibrationError
from loadtwin.estimation.identify import make_samples, payload_delta
from loadtwin.estimation.model import Cyl
from loadtwin.kinematics import cylinder_geometry
from loadtwin.machine import Machine

LEVELS = ("ok", "warning", "refused")
VERDICTS = {"ok": "good", "warning": "usable, with warnings", "refused": "refused"}

DEFAULT_RATED_PAYLOAD = 1500.0
"""Rated payload [kg] of a machine file without one (the reference machine's full scale)."""

PRESSURE_RATIO_OK = (0.67, 1.5)
"""Measured / expected holding torque of the empty loader: ok within [-]."""
PRESSURE_RATIO_WARN = (0.4, 2.5)
"""... usable, with a warning, within [-]; refused outside (wrong unit, wrong machine file)."""
ETA_OK = (0.85, 1.15)
"""Identified pressure factor η_P: ok within [-] (1 is the machine file's model exact)."""
ETA_WARN = (0.7, 1.4)
"""... usable, with a warning, within [-]; refused outside."""
PAYLOAD_CHECK_FRACTION = 0.15
"""A known payload the log's static torque contradicts by more than this fraction (and more
than 5 % of the rated payload) is refused [-]."""
MIN_MOTION = 0.02
"""Below this angle span [rad] a joint did not move at all."""
RESIDUAL_WARN = 0.05
"""Residual RMS of the arm torque as a payload at the carry pose, fraction of rated: warn [-]."""
RESIDUAL_REFUSE = 0.2
"""... refused above [-]."""
SELF_WARN = 0.02
"""A calibration log's known payload estimated back off by this fraction of rated: warn [-]."""
SELF_REFUSE = 0.05
"""... refused above [-]."""


def rated_payload(machine: Machine) -> float:
    """The machine's rated payload [kg]: the machine file's ``loader.rated_payload``, else
    :data:`DEFAULT_RATED_PAYLOAD`; every percentage of full scale refers to it."""
    v = getattr(machine.spec.loader, "rated_payload", None)
    return float(v) if v else DEFAULT_RATED_PAYLOAD


@dataclass
class Finding:
    """One checked item: ``level`` (ok, warning, refused), ``topic``, ``message`` (plain words,
    with units) and, if the data lack something, what to record in addition (``advice``)."""

    level: str
    topic: str
    message: str
    advice: str = ""


@dataclass
class Parameter:
    """An identified parameter with its standard error [unit] and its physical range."""

    name: str
    value: float
    se: float | None
    unit: str
    lo: float | None = None
    hi: float | None = None
    meaning: str = ""


@dataclass
class CalibrationReport:
    """Findings and parameters of a check (module docstring)."""

    method: str
    stage: str  # "logs" (before fitting) or "calibration"
    findings: list[Finding] = field(default_factory=list)
    parameters: list[Parameter] = field(default_factory=list)

    def add(self, level: str, topic: str, message: str, advice: str = "") -> None:
        """Record a finding."""
        assert level in LEVELS
        self.findings.append(Finding(level, topic, message, advice))

    @property
    def level(self) -> str:
        """The worst finding's level."""
        worst = max((LEVELS.index(f.level) for f in self.findings), default=0)
        return LEVELS[worst]

    @property
    def verdict(self) -> str:
        """``good``, ``usable, with warnings`` or ``refused``."""
        return VERDICTS[self.level]

    @property
    def refused(self) -> bool:
        """Whether any finding refuses."""
        return self.level == "refused"

    def reasons(self) -> list[str]:
        """The messages of the refusing findings."""
        return [f.message for f in self.findings if f.level == "refused"]

    def extend(self, other: CalibrationReport) -> None:
        """Take the findings and parameters of another report."""
        self.findings += other.findings
        self.parameters += other.parameters

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly form (stored in the calibration file under ``check``)."""
        return {
            "verdict": self.verdict,
            "stage": self.stage,
            "findings": [asdict(f) for f in self.findings],
            "parameters": [asdict(p) for p in self.parameters],
        }

    def text(self) -> str:
        """The report in plain words."""
        what = "recorded logs" if self.stage == "logs" else "calibration"
        lines = [f"{self.method} {what}: {self.verdict}"]
        if self.parameters:
            lines.append("  identified parameters (value ± standard error, physical range):")
            for p in self.parameters:
                se = "" if p.se is None or not math.isfinite(p.se) else f" ± {p.se:.4g}"
                rng = ""
                if p.lo is not None or p.hi is not None:
                    lo = "−∞" if p.lo is None else f"{p.lo:.4g}"
                    hi = "+∞" if p.hi is None else f"{p.hi:.4g}"
                    rng = f"  (range {lo} … {hi} {p.unit})"
                meaning = f"  {p.meaning}" if p.meaning else ""
                lines.append(f"    {p.name:<12} {p.value:.5g}{se} {p.unit}{rng}{meaning}")
        mark = {"ok": "ok     ", "warning": "WARNING", "refused": "REFUSED"}
        for f in self.findings:
            lines.append(f"  {mark[f.level]} {f.topic}: {f.message}")
            if f.advice and f.level != "ok":
                lines.append(f"          → {f.advice}")
        return "\n".join(lines)


# --- helpers ---------------------------------------------------------------------------------
def _arm_phi_range(machine: Machine) -> tuple[float, float]:
    g = cylinder_geometry(machine, "arm")
    lo, hi = g.angle_range()
    return lo + g.phi_offset, hi + g.phi_offset


def _imp_range(machine: Machine) -> tuple[float, float]:
    return cylinder_geometry(machine, "implement").angle_range()


def _unit_guess(ratio: float) -> str:
    for name, r in (("bar", 1e-5), ("psi", 1.0 / 6894.76), ("kPa", 1e-3), ("MPa", 1e-6)):
        if abs(math.log10(abs(ratio) / r)) < 0.35:
            return f" (it looks like {name}: the log must be in Pa)"
    return ""


# --- before fitting ---------------------------------------------------------------------------
def check_logs(est: Any, logs: Sequence[Any], known: Sequence[float | None] | None) -> Any:
    """Check recorded calibration logs for ``est``'s method before fitting (module docstring).

    Args:
        est: An (uncalibrated) estimator: its method, settings and nominal machine.
        logs: Logs (paths, DataFrames or Logs).
        known: Known payload of each log [kg] (``None``: not given).

    Returns:
        A :class:`CalibrationReport` (``stage="logs"``).
    """
    m = est.machine
    method = est.method
    rep = CalibrationReport(method, "logs")
    try:
        loaded, payloads, cols = est._prepare(logs, known)
    except (CalibrationError, ValueError) as exc:
        rep.add("refused", "logs", str(exc))
        return rep
    names = [lg.path or f"log {i + 1}" for i, lg in enumerate(loaded)]
    if method == "dynamic" and all(p is None for p in payloads):
        payloads = [0.0] * len(loaded)
    if method != "dynamic" and any(p is None for p in payloads):
        rep.add(
            "refused",
            "known payload",
            f"{method} needs the known payload of every calibration log",
            "give --known-payload KG for each log, in order",
        )
        return rep
    fe = est._frontend()
    arm, imp = Cyl.of(cylinder_geometry(m, "arm")), Cyl.of(cylinder_geometry(m, "implement"))
    beta = m.beta
    phis, t4s, expected_scale = [], [], []
    pi_nom = physical_parameters(m)
    ix, iz = est._point() if hasattr(est, "_point") else (0.0, 0.0)
    per_log = []
    for name, c, pl in zip(names, cols, payloads, strict=True):
        o = fe.batch(c)
        ok = np.asarray(o.ok, dtype=bool)
        if ok.sum() < 100:
            rep.add("refused", "samples", f"{name}: fewer than 100 usable samples")
            continue
        phi = o.t3[ok] + beta
        t4 = o.t4[ok]
        phis.append(phi)
        t4s.append(t4)
        span_a = float(np.percentile(phi, 98) - np.percentile(phi, 2))
        span_i = float(np.percentile(t4, 98) - np.percentile(t4, 2))
        if span_a < MIN_MOTION and span_i < MIN_MOTION:
            rep.add(
                "refused",
                "motion",
                f"{name}: no motion (the arm moved {span_a:.3f} rad, the implement "
                f"{span_i:.3f} rad)",
                "record the calibration motions of docs/calibration.md: lifts of the arm "
                "from the ground to full height, and implement strokes",
            )
            continue
        if method != "dynamic":
            lift = o.w3[ok] > getattr(est, "lift_speed_on", 0.03)
            if lift.sum() < getattr(est, "min_lift_samples", 50):
                rep.add(
                    "refused",
                    "lifting",
                    f"{name}: no lift (the arm never rose faster than "
                    f"{getattr(est, 'lift_speed_on', 0.03)} rad/s)",
                    "lift the arm steadily with the known payload, from low to high",
                )
        # static holding torque against the nominal machine's
        sel = ok & (np.abs(o.w3) < 0.02) & (np.abs(o.w4) < 0.02)
        if sel.sum() < 200:
            sel = ok
        s = make_samples(o, sel, arm, imp, 0.0)
        q = s.q
        y = loader_regressor(q, 0.0 * q, 0.0 * q, m.a2, m.a3, m.g)[:, 1, :]
        tau_nom = y @ pi_nom
        lever = y @ payload_delta(1.0, ix, iz, m.a3)
        tau = s.tau3 - s.tau4
        per_log.append((name, pl, tau, tau_nom, lever))
    if not per_log:
        return rep
    # the empty log(s) (or the lightest) fix the scale of the pressures
    ref = min(per_log, key=lambda r: r[1] or 0.0)
    name0, p0, tau0, nom0, lev0 = ref
    expect = nom0 + (p0 or 0.0) * lev0
    ratio = float(np.median(tau0) / np.median(expect))
    expected_scale.append(ratio)
    msg = (
        f"{name0}: the arm torque from the pressures is {ratio:.3g} × what holding this loader "
        f"{'empty' if not p0 else f'with {p0:g} kg'} needs by the machine file"
    )
    if ratio <= 0:
        rep.add(
            "refused",
            "pressures",
            msg + ": the wrong sign — cap and rod pressures swapped?",
            "check which transducer sits on the cap (piston) side of each cylinder",
        )
    elif not (PRESSURE_RATIO_WARN[0] <= ratio <= PRESSURE_RATIO_WARN[1]):
        rep.add(
            "refused",
            "pressures",
            msg + _unit_guess(ratio) + " — wrong unit or wrong machine file?",
            "log pressures in Pa; check the cylinder bores and pins in the machine file",
        )
    elif not (PRESSURE_RATIO_OK[0] <= ratio <= PRESSURE_RATIO_OK[1]):
        rep.add(
            "warning",
            "pressures",
            msg + ": far from 1; check the machine file's masses and cylinder bores",
        )
    else:
        rep.add("ok", "pressures", msg)
    # each loaded log: the payload its static torque says, against the known one
    rated = rated_payload(m)
    if ratio > 0:
        for name, pl, tau, nom, lev in per_log:
            if not pl or (name, pl) == (name0, p0):
                continue
            said = float(np.median((tau / ratio - nom) / lev))
            off = said - pl
            lim = max(PAYLOAD_CHECK_FRACTION * pl, 0.05 * rated)
            text = f"{name}: {pl:g} kg given, the log's holding pressures say about {said:.0f} kg"
            if abs(off) > lim:
                rep.add(
                    "refused",
                    "known payload",
                    text + " — wrong known payload (or the load was not in the bucket)?",
                    "weigh the load again and give its mass with --known-payload",
                )
            else:
                rep.add("ok", "known payload", text)
    # coverage of the machine's strokes
    if phis:
        allphi, allt4 = np.concatenate(phis), np.concatenate(t4s)
        for label, vals, (lo, hi), advice in (
            (
                "arm angle φ",
                allphi,
                _arm_phi_range(m),
                "lift once more from the ground to full height",
            ),
            (
                "implement angle θ4",
                allt4,
                _imp_range(m),
                "curl the implement fully back and dump it fully, at the carry height",
            ),
        ):
            a, b = float(vals.min()), float(vals.max())
            frac = max(0.0, min(b, hi) - max(a, lo)) / (hi - lo)
            text = (
                f"{label}: the logs cover {a:.2f} … {b:.2f} rad of the stroke's "
                f"{lo:.2f} … {hi:.2f} rad ({100 * frac:.0f} %); outside, estimates are "
                "flagged extrapolated"
            )
            level = "ok" if frac >= 0.5 else "warning"
            extra = advice
            if a > lo + 0.25 * (hi - lo):
                extra = f"the {label} never went below {a:.2f} rad: {advice}"
            rep.add(level, "coverage", text, extra)
    no_load = not any((p or 0) > 0 for p in payloads)
    if method == "dynamic" and est.damping == "ls" and est.eta in ("identify", "auto") and no_load:
        rep.add(
            "ok" if est.eta == "auto" else "refused",
            "known payload",
            "no log with a known non-zero payload: the pressure factors η_P stay the machine "
            "file's and the seal friction is not separated",
            "record the calibration once more with a weighed load (about 2/3 of rated) and "
            "give it with --known-payload",
        )
    return rep


# --- after fitting ----------------------------------------------------------------------------
def check_calibration(est: Any) -> CalibrationReport:
    """Check a calibrated estimator's identified values (module docstring)."""
    rep = CalibrationReport(est.method, "calibration")
    m = est.machine
    rated = rated_payload(m)
    if est.method == "dynamic":
        _check_dynamic(est, rep, rated)
    elif est.method == "static":
        _check_static(est, rep)
    for entry in getattr(est, "_self_check", []):
        name, pl, said = entry
        if said is None or not math.isfinite(said):
            rep.add("warning", "self-check", f"{name}: no valid estimate to compare")
            continue
        off = said - pl
        text = f"{name}: {pl:g} kg known, {said:.1f} kg estimated back ({off:+.1f} kg)"
        if abs(off) > SELF_REFUSE * rated:
            rep.add(
                "refused",
                "self-check",
                text + f", more than {100 * SELF_REFUSE:g} % of the rated {rated:g} kg",
                "the logs contradict each other: check the known payloads",
            )
        elif abs(off) > SELF_WARN * rated:
            rep.add("warning", "self-check", text)
        else:
            rep.add("ok", "self-check", text)
    return rep


_PI = (
    ("pi_d1", "kg·m²", "implement inertia about its pivot, I_imp + M_imp·r4²"),
    ("pi_d2", "kg·m²", "arm inertia about its pivot, I_arm + M_arm·r3² + M_imp·a3²"),
    ("pi_s1", "kg·m", "implement mass moment along its axis, M_imp·r4·cos α4"),
    ("pi_s2", "kg·m", "implement mass moment across, M_imp·r4·sin α4"),
    ("pi_s3", "kg·m", "arm + implement mass moment along the arm, M_imp·a3 + M_arm·r3·cos α3"),
    ("pi_s4", "kg·m", "arm mass moment across, M_arm·r3·sin α3"),
)


ACC_OFFSET_WARN = 1.0
"""[m/s²] the chassis IMU's offset at rest (``acc_offset_``) above which the check warns: a
tilt of about 6° against the pitch sensor (*assumed*: more than a mounting tolerance)."""


def _check_dynamic(est: Any, rep: CalibrationReport, rated: float) -> None:
    m = est.machine
    nom = physical_parameters(m)
    info = est.report_
    se = info.get("pi_se") or [None] * 6
    for k, ((name, unit, meaning), v, s, n) in enumerate(zip(_PI, est.pi_, se, nom, strict=True)):
        lo = 0.0 if k in (0, 1, 4) else None
        rep.parameters.append(
            Parameter(name, float(v), None if s is None else float(s), unit, lo, None, meaning)
        )
        if lo is not None and v <= 0 and (s is None or v + 2.0 * s < 0):
            rep.add(
                "refused",
                name,
                f"{meaning} identified as {v:.4g} {unit}: it must be positive",
                "the logs do not excite this joint enough or the machine file is wrong",
            )
        elif lo is not None and v <= 0:
            rep.add(
                "warning",
                name,
                f"{meaning} identified as {v:.4g} ± {s:.2g} {unit}: not determined by the logs "
                "(negative, within two standard errors of 0)",
                "more dynamic motion of this joint (faster strokes, quick reversals)",
            )
        elif abs(n) > 0 and k in (0, 1, 4) and not (0.5 <= v / n <= 2.0):
            rep.add(
                "warning",
                name,
                f"{meaning}: {v:.4g} {unit}, {v / n:.2f} × the machine file's {n:.4g} {unit}",
                "check the machine file's masses and inertias",
            )
    off = getattr(est, "acc_offset_", None)
    if off is not None and getattr(est, "chassis_accel", False):
        mag = math.hypot(float(off[0]), float(off[1]))
        if mag > ACC_OFFSET_WARN:
            rep.add(
                "warning",
                "acc_offset_",
                f"the chassis IMU reads {mag:.2f} m/s² off its attitude at rest (x "
                f"{float(off[0]):+.2f}, z {float(off[1]):+.2f}): a tilt of "
                f"{math.degrees(math.asin(min(1.0, mag / m.g))):.1f}°",
                "check how the IMU is mounted, and that acc_x, acc_z and pitch are the same "
                "IMU's (the calibration takes the offset off; a tilt this large is unusual)",
            )
    ea, ei = (info.get("eta_identified") or [None, None])[:2]
    ese = info.get("eta_se") or [None, None]
    for name, v, s in (("eta_arm", ea, ese[0]), ("eta_imp", ei, ese[1])):
        if v is None:
            continue
        rep.parameters.append(
            Parameter(
                name, float(v), s, "-", ETA_WARN[0], ETA_WARN[1], "pressure factor η_P (eq. 5)"
            )
        )
        text = (
            f"{name} = {v:.3f} (the pressures read {abs(1 - v) * 100:.0f} % "
            f"{'more' if v < 1 else 'less'} than the model needs)"
        )
        if not (ETA_WARN[0] <= v <= ETA_WARN[1]):
            rep.add(
                "refused",
                "η_P",
                text + f", outside {ETA_WARN[0]} … {ETA_WARN[1]}",
                "a wrong known payload, pressure unit or cylinder bore",
            )
        elif not (ETA_OK[0] <= v <= ETA_OK[1]):
            rep.add("warning", "η_P", text + f", outside {ETA_OK[0]} … {ETA_OK[1]}")
        else:
            rep.add("ok", "η_P", text)
    # residual as payload at the carry pose
    kg = est.residual_rms_[1] / (m.g * m.a3)
    noise = info.get("noise_torque_nm")
    text = (
        f"residual RMS of the arm torque {est.residual_rms_[1]:.0f} N·m (≈ {kg:.0f} kg of "
        f"payload at the arm tip; {100 * kg / rated:.1f} % of the rated {rated:g} kg)"
    )
    if noise:
        text += f", {est.residual_rms_[1] / noise:.1f} × the pressure noise's {noise:.0f} N·m"
    level = (
        "refused"
        if kg > RESIDUAL_REFUSE * rated
        else ("warning" if kg > RESIDUAL_WARN * rated else "ok")
    )
    rep.add(level, "residual", text, "the model does not fit the logs: check the machine file")
    c = float(est.condition_number_)
    rep.add(
        "ok" if c < 1e3 else "warning",
        "conditioning",
        f"condition number {c:.3g} (column-normalized design)",
        "more varied motion: different speeds and implement angles",
    )
    lat = float(est.latency_s_)
    if est.latency == "identify":
        on_bound = lat >= est.max_latency_s - 2 * est.dt_
        rep.add(
            "warning" if on_bound else "ok",
            "latency",
            f"pressure/pitch latency against the angles {1e3 * lat:.0f} ms "
            f"(searched 0 … {1e3 * est.max_latency_s:.0f} ms)",
            "the search hit its bound: check the channels' time stamps",
        )


def _check_static(est: Any, rep: CalibrationReport) -> None:
    m = est.machine
    a3 = m.a3
    se = getattr(est, "_fit_se", None) or [None, None]
    rep.parameters.append(
        Parameter("r3", float(est.r3_), se[0], "m", 0.0, a3, "arm (boom) COG radius")
    )
    rep.parameters.append(
        Parameter(
            "alpha3", float(est.alpha3_), se[1], "rad", -math.pi / 2, math.pi / 2, "its angle"
        )
    )
    if not (0.0 < est.r3_ <= a3):
        rep.add(
            "refused",
            "boom COG",
            f"the boom COG radius {est.r3_:.3f} m lies outside the arm (pivot to tip: {a3:.3f} m)",
            "the calibration lift does not determine the COG: lift the known payload through "
            "the whole arm range, steadily",
        )
    else:
        rep.add("ok", "boom COG", f"the boom COG radius {est.r3_:.3f} m lies inside the arm")
    rep.add(
        "ok",
        "residual",
        f"residual RMS of the arm torque {est.fit_rms_:.0f} N·m "
        f"(≈ {est.fit_rms_ / (m.g * a3):.0f} kg at the arm tip)",
    )
