"""Validation of the stability model on the twin: the tip test and the COG check.

The tables of ``docs/stability.md``; ``python -m loadtwin.studies.stability_validation --write
docs/stability.md`` regenerates them (about 1.5 min on one core).

* :func:`validate_tip` runs the twin's ``tip-test`` (:func:`tip_cases`: 3 arm heights × 3
  grounds × 2 ballasts; free-rolling front wheels on the roll slope, :data:`FRONT_WHEELS`) and
  compares the operator's tipping payload (``VehicleStability`` with the machine file as
  weighed on the twin's wheel scales, :func:`weighed_machine`, the compliance on, from the
  readings before the load ramp) with the twin's (:class:`TipResult`), and takes the causes of
  the difference apart: the drawing alone (the nominal file, not weighed), the rigid prediction
  (compliance off), the twin's as-built machine, the attitude at the tip
  (:func:`edge_tipping_masses`; :class:`RoundTyreStability` is the compliance model's contact
  geometry as a :class:`VehicleStability`, a reference for the tests);
* :func:`seed_table` repeats the known-payload comparison for other machines as built (seeds);
* :func:`cog_check` compares the COG with the twin's over work cycles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from loadtwin.dynamics.com import attitude_matrix, vehicle_com
from loadtwin.estimation import make_estimator
from loadtwin.files import write_text_atomic
from loadtwin.kinematics.angles import arm_phi_from_reading, theta4_from_reading
from loadtwin.kinematics.forward import loader_points
from loadtwin.machine import Machine, load_machine
from loadtwin.signals import RiseLead
from loadtwin.stability.compliance import compliant_tipping_mass
from loadtwin.stability.report import WHEELS, cog_error, first_lift, lifted_wheels
from loadtwin.stability.vehicle import VehicleStability
from loadtwin.stability.weighing import WeighingFit, fit_weighing
from loadtwin.twin.scenario import builtin_text, load_scenario, parse_scenario_dict
from loadtwin.twin.simulate import Twin, simulate
from loadtwin.twin.variants import TWINS, twin_machine
from loadtwin.twin.weighbridge import weighbridge

K_SIGMA = 2.0
"""Coverage factor of the conservative payload m̂ + lead + k·σ the allowable weight is computed
from (``AssessmentPipeline``'s default)."""

# --- validation on the twin: the tip test ---------------------------------------------------
# The tip test (twin scenario ``tip-test``): a load raised to an arm height, then grown at a
# constant rate until both rear tyres lift off. The predicted tipping payload is the tipping
# rule's ``M_tip`` of the operator path (nominal machine file, compliance on) with the sensor
# channels averaged over the ``SENSOR_WINDOW_S`` before the load ramp starts and the payload
# then; the twin's tipping point is the first
# instant a wheel that the predicted edge would lift carries no load (held for
# ``LIFT_HOLD_S``), with the twin's ``true_payload_mass`` at that instant.

SENSOR_WINDOW_S = 0.5
"""[s] sensor channels are averaged over this window before an instant (IMU, camera noise)."""

TIP_WINDOW_S = 0.2
"""[s] the same at the tip instant (shorter: the chassis pitches while the load grows)."""

RELIEF_MARGIN = 0.95
"""An unlocked run whose arm cap pressure reaches this fraction of the relief pressure does
not count for the estimator (the relief valve cracks, the arm sinks)."""

TIE = 0.01
"""Edges whose tipping payload is within this fraction of the smallest all count as the
predicted edge (on level ground the two edges at the floating-axle pivot tie)."""

ARM_HEIGHTS = (-0.4, 0.1, 0.6)
"""[rad] arm chord angles of the validation (low carry, mid, high; the reach is ±0.70)."""

GROUNDS: dict[str, tuple[float, float]] = {
    "level": (0.0, 0.0),
    "nose-down 10°": (math.radians(10.0), 0.0),
    "roll 10°": (0.0, math.radians(10.0)),
}
"""Ground slopes (slope_pitch, slope_roll) [rad], ISO signs: nose-down pitch positive, roll
positive with the left side up (the machine then tips to the right)."""

BALLASTS = (0.0, 1000.0)
"""[kg] rear ballast at the tip test's ``rear_ballast_cog`` (−1.0, 0, 0.6) m."""

FRONT_WHEELS: dict[str, str] = {
    "level": "braked",
    "nose-down 10°": "braked",
    "roll 10°": "free",
}
"""The twin's ``front_wheels`` per ground (the scenario field; the rear wheels are always
braked). On the roll slope the front wheels roll freely: most tractors brake the rear axle only
(with 4WD disengaged), and the floating-axle stability triangle needs that. Once the uphill
rear wheel lifts, the chassis turns about the axis from the downhill rear contact through the
front-axle pivot, which passes above the front contacts, so the front wheels have to roll;
braked front tyres hold the chassis instead (the machine stood on three wheels for about
another 1000 kg, the prediction off by up to ±14 %). The braked rear wheels hold the machine
on the slope (chassis drift up to the tip: < 5 mm in x, < 10 mm in y). Forward
tipping (level, nose-down) is about the front contacts and does not need the front wheels to
roll; those cases keep the braked front wheels of the built-in test."""


@dataclass(frozen=True)
class TipCase:
    """One tip-test run: the scenario's ``[params]``/top-level overrides.

    ``front_wheels``: the twin's ``"braked"`` or ``"free"`` front wheels; None (default): the
    validation's choice for the ground (:data:`FRONT_WHEELS`).
    """

    arm_height: float
    ground: str
    rear_ballast: float
    front_wheels: str | None = None

    @property
    def wheels(self) -> str:
        """The front wheels of the run (``front_wheels`` or the ground's default)."""
        return FRONT_WHEELS[self.ground] if self.front_wheels is None else self.front_wheels

    @property
    def name(self) -> str:
        fw = ", front wheels free" if self.wheels == "free" else ""
        return (
            f"arm {self.arm_height:+.2f} rad, {self.ground}, ballast {self.rear_ballast:g} kg{fw}"
        )

    @property
    def overrides(self) -> dict[str, Any]:
        sp, sr = GROUNDS[self.ground]
        return {
            "arm_height": self.arm_height,
            "slope_pitch": sp,
            "slope_roll": sr,
            "rear_ballast": self.rear_ballast,
            "front_wheels": self.wheels,
        }


def tip_cases() -> list[TipCase]:
    """The 18 validation cases: 3 arm heights × 3 grounds × 2 ballast settings."""
    return [TipCase(a, g, b) for b in BALLASTS for g in GROUNDS for a in ARM_HEIGHTS]


@dataclass(frozen=True)
class TipResult:
    """Predicted against actual tipping payload of one tip-test run (masses in [kg]).

    Attributes:
        case: The case. seed: Twin seed (perturbation and noise). arm_locked: Whether the
            twin held the arm by a joint lock while the load grew.
        t_ramp: [s] start of the load ramp.
        twin_tip: Twin's payload at the tip (None: no lift-off). twin_tip_t [s], twin_wheel.
        predicted: What the operator is shown: :class:`VehicleStability` (the machine file as
            weighed, :func:`weighed_machine`; compliance on), sensors and payload at the ramp
            start. drawing: The same with the nominal machine file, not weighed.
        weighing: The weighing fit's summary (:meth:`WeighingFit.summary`).
        rigid: ``predicted`` with ``compliance=False`` (the rigid model at the ramp-start
            attitude). predicted_edge, lifted: its edge and the wheels it lifts.
        compliant: :func:`compliant_tipping_mass` from the same readings (the model behind
            ``predicted``: equal to it). compliant_as_built: Likewise with the twin's as-built
            machine (what is left is neither compliance nor perturbation).
        nominal_at_tip: The weighed machine, rigid, sensors at the tip instant (the measured
            attitude). as_built_at_tip: The twin's as-built machine, likewise.
        pitch_change: [rad] measured pitch at the tip − pitch at the ramp start;
            pitch_change_predicted: by the compliance model.
        p_arm_max: [Pa] highest arm cap-side pressure during the ramp; relief: the
            hydraulics' relief pressure [Pa].
        estimated: Estimator results (None without an estimator), from a run with the arm held
            by its valves (``lock=False``): ``twin_tip`` of that run, ``at_tip`` (estimate at
            it), ``sigma``, ``error`` (estimate − true there), ``valid`` (the estimator's
            flag there) and ``valid_fraction`` (over the ramp), ``tip`` (true payload when the
            conservative payload m̂ + lead + 2σ reaches ``predicted``: where the allowable
            weight reaches 0; if it does not before the twin tips,
            ``predicted − (m̂ + lead + 2σ − true)`` there, with ``extrapolated``), ``lead``
            (:class:`~loadtwin.signals.RiseLead` at the tip) and ``lag`` (the estimator's
            ``estimate_lag``), or
            ``skipped`` with the reason.
    """

    case: TipCase
    seed: int
    arm_locked: bool
    t_ramp: float
    twin_tip: float | None
    twin_tip_t: float | None
    twin_wheel: str | None
    predicted: float
    drawing: float
    weighing: dict[str, Any]
    rigid: float
    predicted_edge: str
    lifted: tuple[str, ...]
    compliant: float
    compliant_as_built: float
    nominal_at_tip: float | None
    as_built_at_tip: float | None
    pitch_change: float | None
    pitch_change_predicted: float
    p_arm_max: float
    relief: float
    estimated: dict[str, Any] | None = None

    def error(self, value: float | None = None) -> float | None:
        """Relative error ``(value − twin_tip)/twin_tip`` [-] (default: of ``predicted``)."""
        v = self.predicted if value is None else value
        if self.twin_tip is None or v is None:
            return None
        return (v - self.twin_tip) / self.twin_tip


class RoundTyreStability(VehicleStability):
    """:class:`VehicleStability` with round, compliant tyres: each contact at
    ``centre − radius·n̂`` (``n̂`` the ground normal, world frame) instead of fixed in the
    chassis frame, the wheel centres (and the front-axle pivot) moved up in the chassis frame
    by the tyre and suspension deflections. A round tyre keeps its contact under its centre when
    the chassis pitches or rolls on its tyres. Needs the ground normal, which a machine does not
    measure: a validation aid, not an operator model.

    Args:
        machine: The machine. ground_normal: (3,) world frame.
        shifts: (4,) [m] wheel centres moved up along chassis z (fl, fr, rl, rr; the front ones
            include the suspension). pivot_shift: [m] the pivot likewise (the suspension).
        slide: (2,) [m] the contacts moved along the chassis x and y (the contact patches'
            compliance, :meth:`~loadtwin.stability.compliance.ComplianceModel.slide`).
        **kw: As :class:`VehicleStability`.
    """

    def __init__(
        self,
        machine: Any,
        ground_normal: Any,
        shifts: Any = (0.0, 0.0, 0.0, 0.0),
        pivot_shift: float = 0.0,
        slide: Any = (0.0, 0.0),
        **kw: Any,
    ) -> None:
        super().__init__(machine, compliance=False, **kw)
        w = machine.spec.wheels
        self._radius = np.array([getattr(w, n).radius for n in WHEELS])
        self._centres_c = np.array([getattr(w, n).center for n in WHEELS], float)
        self._centres_c[:, 2] += np.asarray(shifts, float)
        self._slide = np.array([*slide, 0.0], float)
        self._pivot_c = self._pivot_c + np.array([0.0, 0.0, pivot_shift])
        n = np.asarray(ground_normal, float)
        self._normal = n / np.linalg.norm(n)

    def contacts_world(self, roll: float, pitch: float, axle_roll: float) -> tuple[Any, Any]:
        rel = axle_roll - roll
        c, s = np.cos(rel), np.sin(rel)
        pts = self._centres_c.copy()
        off = pts[:2] - self._pivot_c
        pts[:2, 1] = self._pivot_c[1] + c * off[:, 1] - s * off[:, 2]
        pts[:2, 2] = self._pivot_c[2] + s * off[:, 1] + c * off[:, 2]
        pts += self._slide
        R = attitude_matrix(roll, pitch)
        return pts @ R.T - self._radius[:, None] * self._normal, R @ self._pivot_c


def fixed_contacts(machine: Any) -> Machine:
    """The machine file without its contact-patch stiffnesses (``wheels.*.longitudinal_stiffness``,
    ``lateral_stiffness``): the stability's compliance then keeps the contacts fixed under the
    chassis, as the default twin's linear tyres do (``docs/stability.md``)."""
    m = load_machine(machine) if not isinstance(machine, Machine) else machine
    w = m.spec.wheels
    drop = {"longitudinal_stiffness": None, "lateral_stiffness": None}
    wheels = w.model_copy(update={n: getattr(w, n).model_copy(update=drop) for n in WHEELS})
    return Machine(spec=m.spec.model_copy(update={"wheels": wheels}), source=m.source)


def _mean_sensors(df: pd.DataFrame, i: int, window_s: float) -> dict[str, float]:
    t = df["t"].to_numpy(float)
    lo = int(np.searchsorted(t, t[i] - window_s))
    seg = df.iloc[lo : i + 1]
    return {
        c: float(seg[c].mean())
        for c in ("pitch", "roll", "axle_roll", "arm_angle", "implement_angle")
    }


def edge_tipping_masses(vs: VehicleStability, s: dict[str, float]) -> dict[str, float]:
    """Rigid tipping payload [kg] over each edge of ``vs``'s polygon for one set of sensor
    readings ``s`` (keys pitch, roll, axle_roll, arm_angle, implement_angle): ``M0·g0_i/−g_i(p)``
    as in :mod:`loadtwin.stability.allowable` (inf where the payload point is inside edge ``i``).
    """
    m = vs.machine
    phi = arm_phi_from_reading(m, s["arm_angle"])
    th4 = theta4_from_reading(m, s["implement_angle"])
    poly = vs.polygon(s["roll"], s["pitch"], s["axle_roll"])
    R = attitude_matrix(s["roll"], s["pitch"])
    com = vehicle_com(m, phi, th4, 0.0, vs.payload_point, axle_roll=s["axle_roll"] - s["roll"])
    pp = loader_points(m, phi, th4, vs.payload_point)["payload"]
    g0 = poly.margins_2d(poly.project(R @ com.com_no_payload))
    gp = poly.margins_2d(poly.project(R @ np.array([pp[0], 0.0, pp[1]])))
    M0 = com.mass_no_payload
    with np.errstate(divide="ignore", invalid="ignore"):
        mi = np.where(gp < 0.0, np.where(g0 > 0.0, M0 * g0 / -gp, 0.0), np.inf)
    return dict(zip(poly.edge_names, mi.tolist(), strict=True))


def tip_scenario(lock: bool = True) -> Any:
    """The twin's ``tip-test`` scenario; ``lock=False``: the arm held by its closed valves
    (not by a joint lock) while the load grows, so that the pressures carry the load."""
    import tomllib

    if lock:
        return load_scenario("tip-test")
    data = tomllib.loads(builtin_text("tip-test"))
    for ph in data["phases"]:
        if ph.get("lock_arm"):
            ph["lock_arm"] = False
    data["name"] = "tip-test-unlocked"
    return parse_scenario_dict(data, source="tip-test (arm not locked)")


def calibrated_estimator(
    machine: Any = "reference",
    *,
    seed: int = 0,
    rear_ballast: float = 0.0,
    method: str = "dynamic",
) -> Any:
    """An estimator calibrated on the twin's ``calibration`` scenario (empty bucket) for the
    machine as built with ``seed`` (and the scenario ballast ``rear_ballast`` [kg]: the ballast
    changes the twin's perturbation draws, hence the as-built loader)."""

    res = simulate("calibration", machine, seed=seed, overrides={"rear_ballast": rear_ballast})
    return make_estimator(method, machine).calibrate([res.df], [0.0])


def weighed_machine(
    machine: Any = "reference", *, seed: int = 0, rear_ballast: float = 0.0
) -> WeighingFit:
    """The machine file as weighed: the twin's machine as built (``seed``, with the scenario
    ballast ``rear_ballast`` [kg]) on the twin's wheel scales
    (:func:`loadtwin.twin.weighbridge.weighbridge`: level and ±10° nose, scale errors), fitted
    into the nominal file (with that ballast) by :func:`fit_weighing`."""

    ov = {"rear_ballast": float(rear_ballast)}
    rec = weighbridge(machine, seed=seed, overrides=ov)
    nominal = Twin(machine, "hold", seed=seed, overrides=ov).machine_nominal
    return fit_weighing(nominal, rec, source=f"twin weighbridge (seed {seed})")


def run_tip_case(
    case: TipCase,
    *,
    machine: Any = "reference",
    seed: int = 0,
    lock: bool = True,
    estimator: Any = None,
    weighing: WeighingFit | None = None,
) -> tuple[TipResult, pd.DataFrame]:
    """Simulate one tip test and compare the predictions with the twin (module section above).

    Args:
        case: The case. machine: The nominal machine (name, path or Machine).
        seed: Twin seed. lock: The built-in test's arm lock while the load grows.
        estimator: A calibrated payload estimator; its results go into ``estimated``.
        weighing: The operator's machine as weighed; default :func:`weighed_machine` for the
            case's seed and ballast.

    Returns:
        ``(result, log)``.
    """

    if weighing is None:
        weighing = weighed_machine(machine, seed=seed, rear_ballast=case.rear_ballast)
    tw = Twin(machine, tip_scenario(lock), seed=seed, overrides=case.overrides)
    res = tw.run()
    df = res.df
    t = df["t"].to_numpy(float)
    grow = next(p for p in res.metadata["phases"] if p["name"] == "grow")
    i0 = int(np.searchsorted(t, grow["t_start"]))
    op = weighing.machine  # the operator's machine file: the nominal one, weighed
    if op.spec.ballast != tw.machine_nominal.spec.ballast:
        raise ValueError("the weighed machine's ballast differs from the tip test's")
    rigid = VehicleStability(op, compliance=False)
    s0 = _mean_sensors(df, i0 - 1, SENSOR_WINDOW_S)
    m0 = float(df["true_payload_mass"].iloc[i0 - 1])
    masses = edge_tipping_masses(rigid, s0)
    m_rigid = min(masses.values())
    edge = min(masses, key=lambda k: masses[k])
    vs = VehicleStability(op)  # the operator's: compliance on
    a = vs.evaluate(
        s0["pitch"], s0["roll"], s0["axle_roll"], s0["arm_angle"], s0["implement_angle"], m0
    )
    m_pred = float(a.allowable.tipping_mass)
    drawing = VehicleStability(tw.machine_nominal).evaluate(
        s0["pitch"], s0["roll"], s0["axle_roll"], s0["arm_angle"], s0["implement_angle"], m0
    )
    poly = rigid.polygon(s0["roll"], s0["pitch"], s0["axle_roll"])
    lifted = sorted(
        {w for e, m in masses.items() if m <= (1 + TIE) * m_rigid for w in lifted_wheels(poly, e)},
        key=WHEELS.index,
    )
    hit = first_lift(df, tuple(lifted), start=i0)
    pp = tw.payload_point
    m_c, s_c = compliant_tipping_mass(op, s0, m0)
    m_cb, _ = compliant_tipping_mass(tw.machine, s0, m0, payload_point=pp)
    common: dict[str, Any] = {
        "case": case,
        "seed": seed,
        "arm_locked": lock,
        "t_ramp": float(t[i0]),
        "predicted": m_pred,
        "drawing": float(drawing.allowable.tipping_mass),
        "weighing": weighing.summary(),
        "rigid": m_rigid,
        "predicted_edge": edge,
        "lifted": tuple(lifted),
        "compliant": m_c,
        "compliant_as_built": m_cb,
        "pitch_change_predicted": float(s_c["pitch"] - s0["pitch"]),
        "p_arm_max": float(df["p_arm_cap"].iloc[i0:].max()),
        "relief": tw.machine.twin.hydraulics.relief_pressure,
    }
    if hit is None:
        return TipResult(
            twin_tip=None,
            twin_tip_t=None,
            twin_wheel=None,
            nominal_at_tip=None,
            as_built_at_tip=None,
            pitch_change=None,
            **common,
        ), df
    i_tip, wheel = hit
    st = _mean_sensors(df, i_tip, TIP_WINDOW_S)
    built = VehicleStability(tw.machine, payload_point=pp, compliance=False)
    estimated = None
    if estimator is not None:
        e = estimator.estimate(df)
        m_hat = e["payload_mass"].to_numpy(float)
        sig = e["payload_sigma"].to_numpy(float)
        true = df["true_payload_mass"].to_numpy(float)
        # what the allowable weight is computed from (AssessmentPipeline): the conservative
        # end m̂ + lead + k·σ (the lead: the estimate's lag times its rate of rise, RiseLead);
        # every finite estimate counts; `valid` (the estimator's own flag: e.g. outside its
        # calibrated range of angles) is reported beside it
        lead = RiseLead(estimator.estimate_lag, estimator.dt_).batch(m_hat, np.isfinite(m_hat))
        m_cons = m_hat + lead + K_SIGMA * sig
        fin = np.isfinite(m_cons)
        cross = np.flatnonzero(fin[i0 : i_tip + 1] & (m_cons[i0 : i_tip + 1] >= m_pred))
        err = float(m_hat[i_tip] - true[i_tip]) if np.isfinite(m_hat[i_tip]) else None
        err_c = float(m_cons[i_tip] - true[i_tip]) if fin[i_tip] else None
        tip: float | None
        if cross.size:  # the allowable weight reached 0 before the tip
            tip, extrapolated = float(true[i0 + cross[0]]), False
        else:  # it would have, at the true payload m_pred − (m̂ + kσ − true)
            tip, extrapolated = (None if err_c is None else m_pred - err_c), True
        estimated = {
            "twin_tip": float(true[i_tip]),
            "at_tip": float(m_hat[i_tip]) if fin[i_tip] else None,
            "sigma": float(e["payload_sigma"].iloc[i_tip]),
            "error": err,
            "valid": bool(e["valid"].iloc[i_tip]),
            "valid_fraction": float(e["valid"].iloc[i0 : i_tip + 1].mean()),
            "tip": tip,
            "lead": float(lead[i_tip]),
            "lag": estimator.estimate_lag,
            "extrapolated": extrapolated,
        }
    result = TipResult(
        twin_tip=float(df["true_payload_mass"].iloc[i_tip]),
        twin_tip_t=float(t[i_tip]),
        twin_wheel=wheel,
        nominal_at_tip=min(edge_tipping_masses(rigid, st).values()),
        as_built_at_tip=min(edge_tipping_masses(built, st).values()),
        pitch_change=st["pitch"] - s0["pitch"],
        estimated=estimated,
        **common,
    )
    return result, df


def validate_tip(
    cases: list[TipCase] | None = None,
    *,
    machine: Any = "reference",
    seed: int = 0,
    estimate: bool = True,
    method: str = "dynamic",
    progress: Any = None,
) -> list[TipResult]:
    """Run the tip-test validation (default: all :func:`tip_cases`).

    Every case runs as the built-in ``tip-test`` (arm locked while the load grows; front
    wheels free on the roll slope, :data:`FRONT_WHEELS`). With
    ``estimate``, it runs again with the arm held by its closed valves (``lock=False``), so
    that the pressures carry the load, for an estimator of ``method`` calibrated on the twin's
    ``calibration`` scenario (same seed and ballast: the same machine as built); that run is
    skipped where the arm cap pressure reaches the relief valve (the arm would sink).

    Args:
        progress: Called with each finished :class:`TipResult` (e.g. ``print``).
    """
    cases = tip_cases() if cases is None else cases
    estimators: dict[float, Any] = {}
    weighings: dict[float, WeighingFit] = {}
    out = []
    for case in cases:
        b = case.rear_ballast
        if b not in weighings:
            weighings[b] = weighed_machine(machine, seed=seed, rear_ballast=b)
        wf = weighings[b]
        r, _ = run_tip_case(case, machine=machine, seed=seed, lock=True, weighing=wf)
        if estimate:
            if b not in estimators:
                estimators[b] = calibrated_estimator(
                    machine, seed=seed, rear_ballast=b, method=method
                )
            ru, _ = run_tip_case(
                case,
                machine=machine,
                seed=seed,
                lock=False,
                estimator=estimators[b],
                weighing=wf,
            )
            if ru.p_arm_max >= RELIEF_MARGIN * ru.relief:
                est: dict[str, Any] | None = {
                    "skipped": f"the arm cap pressure reaches {ru.p_arm_max / 1e5:.0f} bar "
                    f"(relief {ru.relief / 1e5:.0f} bar): the valves cannot hold the load",
                    "twin_tip": ru.twin_tip,
                }
            else:
                est = ru.estimated
            r = replace(r, estimated=est)
        out.append(r)
        if progress is not None:
            progress(r)
    return out


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:+.1f} %"


def _kg(v: float | None) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{v:.0f}"


def tip_table(results: list[TipResult]) -> str:
    """Markdown table of :func:`validate_tip` results (masses [kg], errors vs the twin)."""
    head = (
        "| arm [rad] | ground | ballast [kg] | twin tip [kg] (wheel) | operator [kg] (edge) "
        "| error | drawing, not weighed | rigid (compliance off) | as-built "
        "| rigid, attitude at tip | rigid as-built, attitude at tip "
        "| Δpitch meas./pred. [mrad] "
        "| estimate − true at tip [kg] (σ) | tip with estimate m̂ + lead + 2σ [kg] (error) "
        "| twin tip, arm not locked [kg] |\n"
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    rows = []
    for r in results:
        c = r.case
        e = r.estimated
        unlocked = "–" if e is None or "twin_tip" not in e else _kg(e["twin_tip"])
        if e is None:
            est_err, est_tip = "–", "–"
        elif "skipped" in e:
            est_err, est_tip = f"skipped: {e['skipped']}", "–"
        else:
            err = e["error"]
            est_err = "–" if err is None else f"{err:+.0f} ({100 * err / e['twin_tip']:+.1f} %)"
            est_err += f" (σ {e['sigma']:.0f}){'' if e['valid'] else ' †'}"
            tip = e["tip"]
            rel = None if tip is None else (tip - e["twin_tip"]) / e["twin_tip"]
            est_tip = f"{_kg(tip)} ({_pct(rel)}){'*' if e['extrapolated'] else ''}"
        dp = (
            "–"
            if r.pitch_change is None
            else f"{1e3 * r.pitch_change:.0f} / {1e3 * r.pitch_change_predicted:.0f}"
        )
        ground = c.ground + (", front wheels free" if c.wheels == "free" else "")
        rows.append(
            f"| {c.arm_height:+.2f} | {ground} | {c.rear_ballast:g} "
            f"| {_kg(r.twin_tip)} ({r.twin_wheel or '–'}) "
            f"| {_kg(r.predicted)} ({r.predicted_edge}) | **{_pct(r.error())}** "
            f"| {_pct(r.error(r.drawing))} | {_pct(r.error(r.rigid))} "
            f"| {_pct(r.error(r.compliant_as_built))} "
            f"| {_pct(r.error(r.nominal_at_tip))} | {_pct(r.error(r.as_built_at_tip))} "
            f"| {dp} | {est_err} | {est_tip} | {unlocked} |"
        )
    return head + "\n".join(rows) + "\n"


def seed_table(by_seed: dict[int, list[TipResult]]) -> str:
    """Markdown table: the operator's error (machine as weighed), the drawing's (not weighed)
    and the as-built machine's, per case and seed (known payload) [%], then per seed the
    largest absolute errors and how many cases are within 2 %."""
    seeds = sorted(by_seed)
    head = "| arm [rad] | ground | ballast [kg] | " + " | ".join(
        f"seed {k}: operator / drawing / as-built" for k in seeds
    )
    head += " |\n|---:|---|---:|" + "---:|" * len(seeds) + "\n"
    rows = []
    for i, r0 in enumerate(by_seed[seeds[0]]):
        c = r0.case
        cells = []
        for k in seeds:
            r = by_seed[k][i]
            cells.append(
                f"**{_pct(r.error())}** / {_pct(r.error(r.drawing))} "
                f"/ {_pct(r.error(r.compliant_as_built))}"
            )
        ground = c.ground + (", front wheels free" if c.wheels == "free" else "")
        rows.append(
            f"| {c.arm_height:+.2f} | {ground} | {c.rear_ballast:g} | " + " | ".join(cells) + " |"
        )
    cells = []
    for k in seeds:
        res = by_seed[k]
        e = [abs(x) for x in (r.error() for r in res) if x is not None]
        d = [abs(x) for x in (r.error(r.drawing) for r in res) if x is not None]
        b = [abs(x) for x in (r.error(r.compliant_as_built) for r in res) if x is not None]
        cells.append(
            f"max {100 * max(e):.1f} / {100 * max(d):.1f} / {100 * max(b):.1f} %; within 2 %: "
            f"{sum(x < 0.02 for x in e)} / {sum(x < 0.02 for x in d)} / "
            f"{sum(x < 0.02 for x in b)} of {len(res)}"
        )
    rows.append("| all | | | " + " | ".join(cells) + " |")
    return head + "\n".join(rows) + "\n"


def cog_check(
    scenarios: tuple[str, ...] = ("work-cycle", "work-cycle-slope-pitch", "work-cycle-slope-roll"),
    *,
    machine: Any = "reference",
    seed: int = 0,
) -> list[dict[str, Any]]:
    """COG of :class:`VehicleStability` with the known payload against the twin's
    ``true_cog_*`` over work cycles [mm]: with the nominal machine file (what the estimators
    get), with it as weighed on the twin's scales (:func:`weighed_machine`, what the operator's
    stability uses) and with the twin's as-built machine (what is left is not the
    perturbation)."""

    out = []
    for name in scenarios:
        tw = Twin(machine, name, seed=seed)
        df = tw.run().df
        known = df["true_payload_mass"].to_numpy(float)
        row: dict[str, Any] = {"scenario": name, "seed": seed}
        weighed = weighed_machine(machine, seed=seed, rear_ballast=tw.scenario.rear_ballast).machine
        machines = (("nominal", tw.machine_nominal), ("weighed", weighed), ("as_built", tw.machine))
        for label, mach in machines:
            vs = VehicleStability(mach, payload_point=tw.payload_point, compliance=False)
            row[label] = cog_error(vs.evaluate_log(df, known), df)  # the COG: no compliance
        out.append(row)
    return out


def cog_table(rows: list[dict[str, Any]]) -> str:
    """Markdown table of :func:`cog_check` (mean and rms per axis, 3D rms and max) [mm]."""
    head = (
        "| work cycle | machine | x mean / rms | y mean / rms | z mean / rms | horizontal rms "
        "| 3D rms | 3D max |\n|---|---|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = []
    for r in rows:
        for label in ("nominal", "weighed", "as_built"):
            e = r[label]
            ax = " | ".join(f"{e[c]['mean']:+.1f} / {e[c]['rms']:.1f}" for c in "xyz")
            lines.append(
                f"| {r['scenario']} | {label.replace('_', '-')} | {ax} "
                f"| {e['horizontal']['rms']:.1f} | {e['norm']['rms']:.1f} "
                f"| {e['norm']['max']:.1f} |"
            )
    return head + "\n".join(lines) + "\n"


def replace_block(text: str, name: str, body: str) -> str:
    """Replace what stands between ``<!-- name -->`` and ``<!-- /name -->`` in ``text``."""
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        raise ValueError(f"markers {start} … {end} not found")
    return text[: i + len(start)] + "\n" + body + text[j:]


def main(argv: list[str] | None = None) -> int:
    """``python -m loadtwin.studies.stability_validation [--write docs/stability.md]``: run the full
    validation (18 tip tests with the estimator, 36 more for two other machines as built, the
    COG check) and print or write the tables (about 1.5 min)."""
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m loadtwin.studies.stability_validation", description=main.__doc__
    )
    p.add_argument("--write", metavar="DOC", help="replace the tables in this Markdown file")
    p.add_argument("--seed", type=int, default=0, help="the full table's machine (seed)")
    p.add_argument(
        "--more-seeds",
        type=int,
        nargs="*",
        default=[1, 2],
        metavar="N",
        help="other machines as built for the known-payload table (default 1 2)",
    )
    p.add_argument("--no-estimate", action="store_true", help="known payload only")
    p.add_argument(
        "--twin",
        choices=TWINS,
        default="fitted",
        help="the twin the machine is simulated on (loadtwin simulate --twin); --write then "
        "fills the blocks named with the suffix -TWIN (tip-table-tyres, ...) unless fitted",
    )
    a = p.parse_args(argv)
    machine = twin_machine(load_machine("reference"), a.twin)

    def show(r: TipResult) -> None:
        print(
            f"seed {r.seed}, {r.case.name}: twin {_kg(r.twin_tip)} kg, "
            f"operator {_kg(r.predicted)} kg ({_pct(r.error())}), "
            f"drawing {_kg(r.drawing)} kg ({_pct(r.error(r.drawing))}), "
            f"as-built ({_pct(r.error(r.compliant_as_built))})",
            flush=True,
        )

    res = validate_tip(machine=machine, seed=a.seed, estimate=not a.no_estimate, progress=show)
    by_seed = {a.seed: res}
    for k in a.more_seeds:
        if k != a.seed:
            by_seed[k] = validate_tip(machine=machine, seed=k, estimate=False, progress=show)
    tips = tip_table(res)
    seeds = seed_table(by_seed)
    cogs = cog_table(cog_check(machine=machine, seed=a.seed))
    if a.write:
        path = Path(a.write)
        sfx = "" if a.twin == "fitted" else f"-{a.twin}"  # the tables of another twin
        text = replace_block(path.read_text("utf-8"), f"tip-table{sfx}", tips)
        text = replace_block(text, f"seed-table{sfx}", seeds)
        text = replace_block(text, f"cog-table{sfx}", cogs)
        write_text_atomic(path, text)
    else:
        print(tips)
        print(seeds)
        print(cogs)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
