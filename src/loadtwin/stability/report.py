"""Stability over a log: per-sample table, strict-JSON summary, truth checks, plot.

What ``loadtwin stability`` prints and draws, as plain functions:

* :func:`stability_frame`: every per-sample quantity (payload estimate, margins per edge,
  critical edge, allowable weight, tipping mass, load ratio, COG, status, Force-Angle with the
  inertial forces) as one DataFrame;
* :func:`truth_check`: on a twin log (``true_*`` channels), the COG of
  :class:`~loadtwin.stability.VehicleStability` with the *known* payload against the twin's
  ``true_cog_*`` [mm], and the predicted against the actual wheel lift-off (from
  ``true_fz_*``);
* :func:`summary`: the summary figures, JSON-ready (non-finite numbers are ``None``);
* :func:`plot_stability`: margins per edge [m], allowable weight and payload [kg] and the
  Force-Angle [rad] over time, with the status as coloured bands;
* the validation on the twin (``docs/stability.md``): :func:`validate_tip` runs the twin's
  ``tip-test`` (:func:`tip_cases`: 3 arm heights × 3 grounds × 2 ballasts) and compares the
  predicted tipping payload with the twin's (:class:`TipResult`), taking the causes of the
  difference apart: the machine's compliance (:func:`compliant_tipping_mass`, with
  :class:`RoundTyreStability`, :func:`deflection`, :func:`static_wheel_loads`) and the
  perturbation of the machine as built; :func:`cog_check` compares the COG with the twin's
  over work cycles. ``python -m loadtwin.stability.report --write docs/stability.md``
  regenerates the tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from loadtwin.dynamics.com import attitude_matrix, vehicle_com
from loadtwin.estimation.calfile import to_json
from loadtwin.kinematics.angles import arm_phi_from_reading, theta4_from_reading
from loadtwin.kinematics.forward import loader_points
from loadtwin.stability.dynamic import DynamicStability
from loadtwin.stability.polygon import PIVOT_NAME, SupportPolygon
from loadtwin.stability.status import Status, StatusThresholds, status_sequence
from loadtwin.stability.vehicle import VehicleStability

LIFT_FORCE = 1.0
"""[N] a tyre carrying less than this has lost contact (the twin's own lift-off threshold)."""

LIFT_HOLD_S = 0.02
"""[s] a wheel counts as lifted once its load stays below :data:`LIFT_FORCE` this long (the
twin's own rule, 20 steps). The twin's tyre contacts chatter at the step rate once the chassis
is pitched: single-sample zeros (500 Hz) long before the tip, which this skips."""

WHEELS = ("fl", "fr", "rl", "rr")
STATUS_COLOURS = {
    Status.OK.value: "#d9f0d3",
    Status.WARNING.value: "#fee391",
    Status.DANGER.value: "#fcbba1",
    Status.UNKNOWN.value: "#d9d9d9",
}


def lifted_wheels(polygon: SupportPolygon, edge: str) -> tuple[str, ...]:
    """Wheels that leave the ground when the machine tips over ``edge`` of ``polygon``.

    Every wheel that is not a support point of the edge; the floating-axle ``pivot`` point
    stands for both front wheels (the axle swings about it, both stay down).
    """
    i = polygon.edge_names.index(edge)
    on: set[str] = set()
    for v in polygon.edge_joins[i]:
        on |= {"fl", "fr"} if v == PIVOT_NAME else {v}
    return tuple(w for w in WHEELS if w not in on)


# --- per-sample table ----------------------------------------------------------------------
def stability_frame(
    vs: VehicleStability,
    df: pd.DataFrame,
    payload_mass: Any,
    payload_sigma: Any = 0.0,
    valid: Any = None,
    *,
    thresholds: StatusThresholds | None = None,
    dynamic: DynamicStability | None = None,
    force_angle: bool = True,
) -> pd.DataFrame:
    """Every per-sample stability quantity over a log.

    Args:
        vs: The assessment (machine, rule, k_sigma, payload point).
        df: The log's samples (schema columns).
        payload_mass, payload_sigma: Estimate [kg] and its 1σ [kg], (N,) or scalars.
        valid: (N,) booleans of the estimate (None: all valid where the payload is finite).
        thresholds: Status thresholds (defaults of :class:`StatusThresholds`).
        dynamic: The Force-Angle with inertial forces (default: built on ``vs``).
        force_angle: False leaves the Force-Angle columns out.

    Returns:
        Columns ``t`` [s], ``payload_mass``, ``payload_sigma``, ``payload_conservative`` [kg],
        ``payload_valid``, the :meth:`VehicleStability.evaluate_log` columns (``min_margin``,
        ``critical_edge``, ``margin_<edge>`` [m], ``allowable_kg``, ``tipping_mass`` [kg],
        ``load_ratio`` [-], ``cog_x/y/z`` [m]), ``status`` and the Force-Angle columns of
        :meth:`DynamicStability.evaluate_log`
        (``fa_min_theta`` [rad], ``fa_min_beta`` [N·m], ``fa_edge``, ``fa_theta_<edge>``,
        ``fa_static_min_theta`` [rad], ``force_x/y/z`` [N]).
    """
    n = len(df)
    pm = np.array(np.broadcast_to(np.asarray(payload_mass, float), (n,)))
    ps = np.array(np.broadcast_to(np.asarray(payload_sigma, float), (n,)))
    ok = np.isfinite(pm) if valid is None else np.asarray(valid, bool) & np.isfinite(pm)
    st = vs.evaluate_log(df, pm, ps)
    out: dict[str, Any] = {
        "t": df["t"].to_numpy(float),
        "payload_mass": pm,
        "payload_sigma": ps,
        "payload_conservative": pm + vs.k_sigma * np.where(np.isfinite(ps), ps, 0.0),
        "payload_valid": ok,
    }
    out.update(st)
    status = status_sequence(out["t"], st["min_margin"], st["load_ratio"], ok, thresholds)
    out["status"] = np.array([s.value for s in status], dtype=object)
    if force_angle:
        dyn = DynamicStability(vs) if dynamic is None else dynamic
        out.update(dyn.evaluate_log(df, pm, st))
    return pd.DataFrame(out)


# --- truth ---------------------------------------------------------------------------------
def _stats(err: NDArray[np.float64], scale: float = 1.0) -> dict[str, float]:
    """``mean``, ``rms``, ``max_abs`` of the finite entries of ``err·scale`` (NaN if none)."""
    e = err[np.isfinite(err)] * scale
    if e.size == 0:
        return {"mean": np.nan, "rms": np.nan, "max_abs": np.nan}
    return {
        "mean": float(e.mean()),
        "rms": float(np.sqrt(np.mean(e * e))),
        "max_abs": float(np.abs(e).max()),
    }


def cog_error(result: Any, df: pd.DataFrame) -> dict[str, Any]:
    """COG of an assessment minus the twin's ``true_cog_*``, in [mm].

    Args:
        result: Columns ``cog_x/y/z`` [m] per sample: a :func:`stability_frame` or the dict
            of :meth:`VehicleStability.evaluate_log` (with the payload to test: known or
            estimated).
        df: The twin log.

    Both in the world frame (the twin's: the chassis frame of the drawing pose on level
    ground; here the chassis frame turned by the IMU's roll and pitch about the chassis origin,
    so the chassis sinking on its tyres and suspension counts as error too).

    Returns:
        ``x``, ``y``, ``z``: ``mean``, ``rms``, ``max_abs`` [mm]; ``norm``: ``rms``,
        ``max`` [mm] of the 3D distance; ``horizontal``: likewise in (x, y); ``samples``.
    """
    e = np.stack(
        [
            np.asarray(result[f"cog_{c}"], float) - df[f"true_cog_{c}"].to_numpy(float)
            for c in "xyz"
        ],
        axis=-1,
    )
    good = np.isfinite(e).all(axis=1)
    e = e[good]
    out: dict[str, Any] = {c: _stats(e[:, k], 1e3) for k, c in enumerate("xyz")}
    for name, cols in (("norm", slice(0, 3)), ("horizontal", slice(0, 2))):
        d = np.linalg.norm(e[:, cols], axis=1) * 1e3
        out[name] = {
            "rms": float(np.sqrt(np.mean(d * d))) if d.size else np.nan,
            "max": float(d.max()) if d.size else np.nan,
        }
    out["samples"] = int(good.sum())
    return out


def first_lift(
    df: pd.DataFrame, wheels: tuple[str, ...] = WHEELS, start: int = 0, hold_s: float | None = None
) -> tuple[int, str] | None:
    """First sample (from ``start``) from which one of ``wheels`` carries less than
    :data:`LIFT_FORCE` for at least ``hold_s`` (default :data:`LIFT_HOLD_S`): (index, wheel)."""
    hold = LIFT_HOLD_S if hold_s is None else hold_s
    t = df["t"].to_numpy(float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    need = max(round(hold / dt), 1)
    best: tuple[int, str] | None = None
    for w in wheels:
        low = df[f"true_fz_{w}"].to_numpy(float)[start:] < LIFT_FORCE
        c = np.concatenate(([0], np.cumsum(low)))
        hit = np.flatnonzero(c[need:] - c[:-need] == need)  # `need` low samples from k on
        if hit.size and (best is None or hit[0] + start < best[0]):
            best = (int(hit[0]) + start, w)
    return best


def _lift_event(df: pd.DataFrame, hit: tuple[int, str] | None) -> dict[str, Any] | None:
    if hit is None:
        return None
    i, w = hit
    return {
        "t_s": float(df["t"].iloc[i]),
        "wheel": w,
        "payload_kg": float(df["true_payload_mass"].iloc[i]),
    }


def predicted_lift(
    vs: VehicleStability, result: Any, df: pd.DataFrame, payload: Any, valid: Any = None
) -> dict[str, Any] | None:
    """First (valid) sample with a non-positive static margin: time, edge, the wheels it lifts
    and the payload then.

    Args:
        vs: The assessment. result: ``min_margin``, ``critical_edge`` per sample (a
            :func:`stability_frame` or :meth:`VehicleStability.evaluate_log`'s dict).
        df: The log. payload: (N,) the payload [kg] the result was computed with.
        valid: (N,) booleans (default: all).
    """
    mm = np.asarray(result["min_margin"], float)
    ok = np.ones(mm.size, bool) if valid is None else np.asarray(valid, bool)
    hit = np.flatnonzero(ok & (mm <= 0.0))
    if hit.size == 0:
        return None
    i = int(hit[0])
    r = df.iloc[i]
    poly = vs.polygon(float(r["roll"]), float(r["pitch"]), float(r["axle_roll"]))
    edge = str(np.asarray(result["critical_edge"])[i])
    return {
        "t_s": float(r["t"]),
        "edge": edge,
        "wheels": list(lifted_wheels(poly, edge)),
        "payload_kg": float(np.asarray(payload, float)[i]),
    }


def truth_check(vs: VehicleStability, df: pd.DataFrame, frame: pd.DataFrame) -> dict[str, Any]:
    """COG error and wheel lift-off against the twin's truth (see the module docstring).

    Args:
        vs: The assessment used for ``frame``.
        df: The twin log (with ``true_*``).
        frame: :func:`stability_frame` of that log (estimated payload).
    """
    known = df["true_payload_mass"].to_numpy(float)
    with_known = vs.evaluate_log(df, known)
    out: dict[str, Any] = {
        "cog_error_mm": {
            "known_payload": cog_error(with_known, df),
            "estimated_payload": cog_error(frame, df),
        },
        "payload_error_kg": _stats(
            (frame["payload_mass"].to_numpy(float) - known)[frame["payload_valid"].to_numpy(bool)]
        ),
    }
    fz_cols = [f"true_fz_{w}" for w in WHEELS]
    # wheel loads simulated (the twin's ideal mode has no tyres and logs zeros)
    if all(c in df.columns for c in fz_cols) and np.nanmax(df[fz_cols].to_numpy(float)) > 1.0:
        pred = predicted_lift(vs, frame, df, frame["payload_mass"], frame["payload_valid"])
        pred_known = predicted_lift(vs, with_known, df, known)
        act = _lift_event(df, first_lift(df))
        out["wheel_lift"] = {
            "predicted": pred,
            "predicted_known_payload": pred_known,
            "actual": act,
            "dt_s": (pred["t_s"] - act["t_s"]) if pred and act else None,
            "dt_known_payload_s": (pred_known["t_s"] - act["t_s"]) if pred_known and act else None,
        }
    return out


# --- summary -------------------------------------------------------------------------------
def _at(frame: pd.DataFrame, col: str, fn: str) -> tuple[float, int | None]:
    v = frame[col].to_numpy(float)
    good = np.isfinite(v)
    if not good.any():
        return np.nan, None
    w = np.where(good, v, np.inf if fn == "min" else -np.inf)
    i = int(np.argmin(w) if fn == "min" else np.argmax(w))
    return float(v[i]), i


def summary(
    vs: VehicleStability,
    frame: pd.DataFrame,
    df: pd.DataFrame | None = None,
    *,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Summary figures of a :func:`stability_frame`, JSON-ready (non-finite → None).

    Args:
        vs: The assessment used for ``frame``.
        frame: The per-sample table.
        df: The log; with ``true_*`` columns the :func:`truth_check` is added as ``truth``.
        extra: More keys for the top level (log path, machine, ...).

    Returns:
        ``samples``, ``duration_s``, ``rule``, ``k_sigma``, ``min_margin_m`` (with its time
        ``min_margin_t_s`` and ``critical_edge``), ``min_allowable_kg`` (``min_allowable_t_s``),
        ``min_tipping_mass_kg``, ``max_load_ratio``, ``status_fraction`` (ok, warning, danger,
        unknown: fraction of samples), ``force_angle`` (smallest angle [rad], its edge and
        time), ``payload`` (mean and max estimate [kg]) and ``truth`` if the log has it.
    """
    t = frame["t"].to_numpy(float)
    mm, i_mm = _at(frame, "min_margin", "min")
    ma, i_ma = _at(frame, "allowable_kg", "min")
    mt, _ = _at(frame, "tipping_mass", "min")
    lr, _ = _at(frame, "load_ratio", "max")
    st = frame["status"].to_numpy(object)
    n = max(len(frame), 1)
    out: dict[str, Any] = dict(extra or {})
    out.update(
        {
            "samples": len(frame),
            "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
            "rule": vs.rule.name,
            "k_sigma": vs.k_sigma,
            "min_margin_m": mm,
            "min_margin_t_s": None if i_mm is None else float(t[i_mm]),
            "critical_edge": None if i_mm is None else str(frame["critical_edge"].iloc[i_mm]),
            "min_allowable_kg": ma,
            "min_allowable_t_s": None if i_ma is None else float(t[i_ma]),
            "min_tipping_mass_kg": mt,
            "max_load_ratio": lr,
            "status_fraction": {s.value: float(np.sum(st == s.value)) / n for s in Status},
            "payload": {
                "mean_kg": float(np.nanmean(frame["payload_mass"]))
                if np.isfinite(frame["payload_mass"]).any()
                else None,
                "max_kg": _at(frame, "payload_mass", "max")[0],
            },
        }
    )
    if "fa_min_theta" in frame:
        th, i_th = _at(frame, "fa_min_theta", "min")
        out["force_angle"] = {
            "min_theta_rad": th,
            "edge": None if i_th is None else str(frame["fa_edge"].iloc[i_th]),
            "t_s": None if i_th is None else float(t[i_th]),
            "min_static_theta_rad": _at(frame, "fa_static_min_theta", "min")[0],
        }
    if df is not None and "true_payload_mass" in df.columns and "true_cog_x" in df.columns:
        out["truth"] = truth_check(vs, df, frame)
    result: dict[str, Any] = to_json(out)
    return result


# --- plot ----------------------------------------------------------------------------------
def _status_runs(t: NDArray[np.float64], status: NDArray[Any]) -> list[tuple[float, float, str]]:
    if len(t) == 0:
        return []
    change = np.flatnonzero(status[1:] != status[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [len(t)]))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    return [
        (float(t[s]), float(t[e - 1]) + dt, str(status[s]))
        for s, e in zip(starts, ends, strict=True)
    ]


def plot_stability(
    frame: pd.DataFrame,
    path: str | Path,
    *,
    thresholds: StatusThresholds | None = None,
    true_payload: Any = None,
    title: str | None = None,
) -> Path:
    """Margins per edge [m], allowable weight and payload [kg], Force-Angle [rad] over time.

    Status bands (ok / warning / danger / unknown) shade every panel.

    Args:
        frame: :func:`stability_frame`.
        path: PNG to write.
        thresholds: The status thresholds drawn on the margin panel.
        true_payload: (N,) the twin's payload [kg], drawn if given.
        title: Figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    th = StatusThresholds() if thresholds is None else thresholds
    t = frame["t"].to_numpy(float)
    has_fa = "fa_min_theta" in frame
    fig, axes = plt.subplots(3 if has_fa else 2, 1, figsize=(11, 9 if has_fa else 7), sharex=True)
    runs = _status_runs(t, frame["status"].to_numpy(object))
    for ax in axes:
        for a, b, s in runs:
            ax.axvspan(a, b, color=STATUS_COLOURS.get(s, "#ffffff"), lw=0, zorder=0)
        ax.grid(True, alpha=0.4)

    ax = axes[0]
    for col in [c for c in frame.columns if c.startswith("margin_")]:
        v = frame[col].to_numpy(float)
        if np.isfinite(v).any():
            ax.plot(t, v, lw=1.2, label=f"margin {col[7:]}")
    for val, name, ls in ((th.margin_warning, "warning", "--"), (th.margin_danger, "danger", ":")):
        if val is not None:
            ax.axhline(val, color="k", ls=ls, lw=0.8, label=f"{name} threshold")
    ax.axhline(0.0, color="k", lw=1.0)
    ax.set_ylabel("static margin [m]")
    ax.legend(loc="upper right", fontsize=8, ncol=2)

    ax = axes[1]
    pm = frame["payload_mass"].to_numpy(float)
    ps = frame["payload_sigma"].to_numpy(float)
    ax.plot(t, frame["allowable_kg"].to_numpy(float), color="C3", lw=1.4, label="allowable weight")
    ax.plot(
        t,
        frame["tipping_mass"].to_numpy(float),
        color="C4",
        lw=1.0,
        ls="--",
        label="tipping payload",
    )
    ax.plot(t, pm, color="C0", lw=1.2, label="payload estimate")
    ax.fill_between(t, pm - 2 * ps, pm + 2 * ps, color="C0", alpha=0.2, lw=0, label="±2σ")
    if true_payload is not None:
        ax.plot(
            t,
            np.asarray(true_payload, float),
            color="k",
            lw=1.0,
            ls="-.",
            label="true payload (twin)",
        )
    ax.axhline(0.0, color="k", lw=1.0)
    ax.set_ylabel("mass [kg]")
    ax.legend(loc="upper right", fontsize=8, ncol=2)

    if has_fa:
        ax = axes[2]
        ax.plot(
            t,
            frame["fa_min_theta"].to_numpy(float),
            color="C2",
            lw=1.2,
            label="Force-Angle min θ (with inertia)",
        )
        ax.plot(
            t,
            frame["fa_static_min_theta"].to_numpy(float),
            color="C7",
            lw=1.0,
            ls="--",
            label="Force-Angle min θ (static)",
        )
        ax.axhline(0.0, color="k", lw=1.0)
        ax.set_ylabel("Force-Angle θ [rad]")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    handles = [Patch(color=STATUS_COLOURS[s.value], label=s.value) for s in Status]
    fig.legend(handles=handles, loc="lower center", ncol=4, title="status", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.06, 1, 0.97 if title else 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- validation on the twin: the tip test ---------------------------------------------------
# The tip test (twin scenario ``tip-test``): a load raised to an arm height, then grown at a
# constant rate until both rear tyres lift off. The predicted tipping payload is the tipping
# rule's ``M_tip`` with the nominal machine file and the sensor channels averaged over the
# ``SENSOR_WINDOW_S`` before the load ramp starts; the twin's tipping point is the first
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


@dataclass(frozen=True)
class TipCase:
    """One tip-test run: the scenario's ``[params]``/top-level overrides."""

    arm_height: float
    ground: str
    rear_ballast: float

    @property
    def name(self) -> str:
        return f"arm {self.arm_height:+.2f} rad, {self.ground}, ballast {self.rear_ballast:g} kg"

    @property
    def overrides(self) -> dict[str, float]:
        sp, sr = GROUNDS[self.ground]
        return {
            "arm_height": self.arm_height,
            "slope_pitch": sp,
            "slope_roll": sr,
            "rear_ballast": self.rear_ballast,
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
        predicted: Nominal machine, sensors at the ramp start. predicted_edge, lifted.
        compliant: Nominal machine, sensors at the ramp start, with the machine's compliance
            (:func:`compliant_tipping_mass`). compliant_as_built: Likewise with the twin's
            as-built machine (what is left is neither compliance nor perturbation).
        nominal_at_tip: Nominal machine, sensors at the tip instant (the measured attitude).
        as_built_at_tip: The twin's as-built machine, sensors at the tip instant.
        pitch_change: [rad] measured pitch at the tip − pitch at the ramp start;
            pitch_change_predicted: by the compliance model.
        p_arm_max: [Pa] highest arm cap-side pressure during the ramp; relief: the
            hydraulics' relief pressure [Pa].
        estimated: Estimator results (None without an estimator), from a run with the arm held
            by its valves (``lock=False``): ``twin_tip`` of that run, ``at_tip`` (estimate at
            it), ``sigma``, ``error`` (estimate − true there), ``valid`` (the estimator's
            flag there) and ``valid_fraction`` (over the ramp), ``tip`` (true payload when the
            estimate reaches ``predicted``: the tip predicted with the estimated payload; if it
            does not before the twin tips, ``predicted − error``, with ``extrapolated``), or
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
        **kw: As :class:`VehicleStability`.
    """

    def __init__(
        self,
        machine: Any,
        ground_normal: Any,
        shifts: Any = (0.0, 0.0, 0.0, 0.0),
        pivot_shift: float = 0.0,
        **kw: Any,
    ) -> None:
        super().__init__(machine, **kw)
        w = machine.spec.wheels
        self._radius = np.array([getattr(w, n).radius for n in WHEELS])
        self._centres_c = np.array([getattr(w, n).center for n in WHEELS], float)
        self._centres_c[:, 2] += np.asarray(shifts, float)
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
        R = attitude_matrix(roll, pitch)
        return pts @ R.T - self._radius[:, None] * self._normal, R @ self._pivot_c


@dataclass(frozen=True)
class Deflection:
    """Tyre and suspension deflections from a change of the wheel loads (linear springs of the
    machine file; the suspension clipped at its travel).

    Attributes:
        shifts: (4,) [m] wheel centres moved up in the chassis frame (fl, fr, rl, rr).
        pivot_shift: [m] the front-axle pivot likewise (suspension compression).
        pitch: [rad] chassis pitch change relative to the ground (ISO: nose-down +).
        roll: [rad] chassis roll change (left up +). axle_roll: [rad] front-axle roll change.
    """

    shifts: Any
    pivot_shift: float
    pitch: float
    roll: float
    axle_roll: float


def deflection(machine: Any, dN: Any) -> Deflection:
    """Deflections for wheel-load changes ``dN`` (4,) [N] (fl, fr, rl, rr; positive: more load).

    Tyres: ``ΔN_i/k_i``; suspension: ``(ΔN_fl + ΔN_fr)/k_s`` within ``± travel``. The chassis
    drops by the deflection at each corner: pitch ``(front − rear)/wheelbase``, roll
    ``(δ_rr − δ_rl)/track`` (the front axle floats, so only the rear tyres roll the chassis).
    """
    w = machine.spec.wheels
    fa = machine.spec.front_axle
    dn = np.asarray(dN, float)
    k = np.array([getattr(w, n).stiffness for n in WHEELS])
    tyre = dn / k
    s = float(
        np.clip(
            (dn[0] + dn[1]) / fa.suspension_stiffness, -fa.suspension_travel, fa.suspension_travel
        )
    )
    shifts = tyre + np.array([s, s, 0.0, 0.0])
    base = w.fl.center[0] - w.rl.center[0]
    front = s + 0.5 * (tyre[0] + tyre[1])
    rear = 0.5 * (tyre[2] + tyre[3])
    return Deflection(
        shifts=shifts,
        pivot_shift=s,
        pitch=(front - rear) / base,
        roll=(tyre[3] - tyre[2]) / (w.rl.center[1] - w.rr.center[1]),
        axle_roll=(tyre[1] - tyre[0]) / (w.fl.center[1] - w.fr.center[1]),
    )


def static_wheel_loads(vs: VehicleStability, s: dict[str, float], payload_mass: float) -> Any:
    """Static normal loads (4,) [N] on fl, fr, rl, rr for sensor readings ``s`` and a payload:
    the floating-axle support is statically determinate (the twin's
    :func:`loadtwin.twin.mjcf.static_support`, with the tangential loads in proportion)."""
    from loadtwin.twin.mjcf import static_support

    m = vs.machine
    fa = m.spec.front_axle
    rel = s["axle_roll"] - s["roll"]
    com = vehicle_com(
        m,
        arm_phi_from_reading(m, s["arm_angle"]),
        theta4_from_reading(m, s["implement_angle"]),
        payload_mass,
        vs.payload_point,
        axle_roll=rel,
    )
    piv = np.array(fa.pivot, float)
    off = np.array(fa.cog, float) - piv
    c, sn = math.cos(rel), math.sin(rel)
    axle_com = piv + np.array([off[0], c * off[1] - sn * off[2], sn * off[1] + c * off[2]])
    R = attitude_matrix(s["roll"], s["pitch"])
    g_c = R.T @ np.array([0.0, 0.0, -m.spec.model.gravity])
    N = static_support(m, com.com, float(com.mass), axle_com, fa.mass, g_c)
    return np.array([N[n] for n in WHEELS])


def compliant_tipping_mass(
    machine: Any,
    s0: dict[str, float],
    payload0: float,
    *,
    payload_point: Any = None,
    iterations: int = 8,
) -> tuple[float, dict[str, float]]:
    """Tipping payload [kg] predicted from one state, with the machine's compliance.

    As the payload grows, the wheel loads change (:func:`static_wheel_loads`), the tyres and
    suspension deflect (:func:`deflection`), the chassis pitches and rolls and the contacts move
    under the wheel centres (:class:`RoundTyreStability`, the ground taken parallel to the
    chassis at ``s0``). Fixed-point iteration on the tipping payload.

    Args:
        machine: The machine (nominal file). s0: Sensor readings at the start (pitch, roll,
            axle_roll, arm_angle, implement_angle). payload0: Payload then [kg].
        payload_point: Payload point in the implement frame; default the machine's.

    Returns:
        ``(m_tip, readings)``: the tipping payload and the predicted readings at the tip.
    """
    vs0 = VehicleStability(machine, payload_point=payload_point)
    N0 = static_wheel_loads(vs0, s0, payload0)
    normal = attitude_matrix(s0["roll"], s0["pitch"])[:, 2]
    m_tip = min(edge_tipping_masses(vs0, s0).values())
    s = dict(s0)
    for _ in range(iterations):
        if not math.isfinite(m_tip):
            break
        d = deflection(machine, static_wheel_loads(vs0, s, m_tip) - N0)
        s = dict(
            s0,
            pitch=s0["pitch"] + d.pitch,
            roll=s0["roll"] + d.roll,
            axle_roll=s0["axle_roll"] + d.axle_roll,
        )
        vs = RoundTyreStability(
            machine, normal, d.shifts, d.pivot_shift, payload_point=vs0.payload_point
        )
        m_new = min(edge_tipping_masses(vs, s).values())
        done = abs(m_new - m_tip) < 0.1
        m_tip = m_new
        if done:
            break
    return m_tip, s


def _mean_sensors(df: pd.DataFrame, i: int, window_s: float) -> dict[str, float]:
    t = df["t"].to_numpy(float)
    lo = int(np.searchsorted(t, t[i] - window_s))
    seg = df.iloc[lo : i + 1]
    return {
        c: float(seg[c].mean())
        for c in ("pitch", "roll", "axle_roll", "arm_angle", "implement_angle")
    }


def edge_tipping_masses(vs: VehicleStability, s: dict[str, float]) -> dict[str, float]:
    """Tipping payload [kg] over each edge for one set of sensor readings ``s`` (keys pitch,
    roll, axle_roll, arm_angle, implement_angle): ``M0·g0_i/−g_i(p)`` as in
    :mod:`loadtwin.stability.allowable` (inf where the payload point is inside edge ``i``)."""
    m = vs.machine
    a = vs.evaluate(
        s["pitch"], s["roll"], s["axle_roll"], s["arm_angle"], s["implement_angle"], 0.0
    )
    pp = loader_points(
        m,
        arm_phi_from_reading(m, s["arm_angle"]),
        theta4_from_reading(m, s["implement_angle"]),
        vs.payload_point,
    )["payload"]
    R = attitude_matrix(s["roll"], s["pitch"])
    gp = a.polygon.margins_2d(a.polygon.project(R @ np.array([pp[0], 0.0, pp[1]])))
    g0 = np.asarray(a.margins, float)
    M0 = vehicle_com(m, 0.0, 0.0).mass_no_payload
    with np.errstate(divide="ignore", invalid="ignore"):
        mi = np.where(gp < 0.0, np.where(g0 > 0.0, M0 * g0 / -gp, 0.0), np.inf)
    return dict(zip(a.polygon.edge_names, mi.tolist(), strict=True))


def tip_scenario(lock: bool = True) -> Any:
    """The twin's ``tip-test`` scenario; ``lock=False``: the arm held by its closed valves
    (not by a joint lock) while the load grows, so that the pressures carry the load."""
    import tomllib

    from loadtwin.twin.scenario import builtin_text, load_scenario, parse_scenario_dict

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
    from loadtwin.estimation import make_estimator
    from loadtwin.twin.simulate import simulate

    res = simulate("calibration", machine, seed=seed, overrides={"rear_ballast": rear_ballast})
    return make_estimator(method, machine).calibrate([res.df], [0.0])


def run_tip_case(
    case: TipCase,
    *,
    machine: Any = "reference",
    seed: int = 0,
    lock: bool = True,
    estimator: Any = None,
) -> tuple[TipResult, pd.DataFrame]:
    """Simulate one tip test and compare the predictions with the twin (module section above).

    Args:
        case: The case. machine: The nominal machine (name, path or Machine).
        seed: Twin seed. lock: The built-in test's arm lock while the load grows.
        estimator: A calibrated payload estimator; its results go into ``estimated``.

    Returns:
        ``(result, log)``.
    """
    from loadtwin.twin.simulate import Twin

    tw = Twin(machine, tip_scenario(lock), seed=seed, overrides=case.overrides)
    res = tw.run()
    df = res.df
    t = df["t"].to_numpy(float)
    grow = next(p for p in res.metadata["phases"] if p["name"] == "grow")
    i0 = int(np.searchsorted(t, grow["t_start"]))
    vs = VehicleStability(tw.machine_nominal)  # the nominal file + the scenario's ballast
    s0 = _mean_sensors(df, i0 - 1, SENSOR_WINDOW_S)
    masses = edge_tipping_masses(vs, s0)
    m_pred = min(masses.values())
    edge = min(masses, key=lambda k: masses[k])
    poly = vs.polygon(s0["roll"], s0["pitch"], s0["axle_roll"])
    lifted = sorted(
        {w for e, m in masses.items() if m <= (1 + TIE) * m_pred for w in lifted_wheels(poly, e)},
        key=WHEELS.index,
    )
    hit = first_lift(df, tuple(lifted), start=i0)
    m0 = float(df["true_payload_mass"].iloc[i0 - 1])
    pp = tw.payload_point
    m_c, s_c = compliant_tipping_mass(tw.machine_nominal, s0, m0)
    m_cb, _ = compliant_tipping_mass(tw.machine, s0, m0, payload_point=pp)
    common: dict[str, Any] = {
        "case": case,
        "seed": seed,
        "arm_locked": lock,
        "t_ramp": float(t[i0]),
        "predicted": m_pred,
        "predicted_edge": edge,
        "lifted": tuple(lifted),
        "compliant": m_c,
        "compliant_as_built": m_cb,
        "pitch_change_predicted": float(s_c["pitch"] - s0["pitch"]),
        "p_arm_max": float(df["p_arm_cap"].iloc[i0:].max()),
        "relief": tw.machine.spec.hydraulics.relief_pressure,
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
    built = VehicleStability(tw.machine, payload_point=pp)
    estimated = None
    if estimator is not None:
        e = estimator.estimate(df)
        m_hat = e["payload_mass"].to_numpy(float)
        true = df["true_payload_mass"].to_numpy(float)
        # every finite estimate counts; `valid` (the estimator's own flag: e.g. outside its
        # calibrated range of angles) is reported beside it
        fin = np.isfinite(m_hat)
        cross = np.flatnonzero(fin[i0 : i_tip + 1] & (m_hat[i0 : i_tip + 1] >= m_pred))
        err = float(m_hat[i_tip] - true[i_tip]) if fin[i_tip] else None
        tip: float | None
        if cross.size:  # the estimate reached the predicted tipping payload before the tip
            tip, extrapolated = float(true[i0 + cross[0]]), False
        else:  # it would have, at the true payload m_pred − (estimate − true)
            tip, extrapolated = (None if err is None else m_pred - err), True
        estimated = {
            "twin_tip": float(true[i_tip]),
            "at_tip": float(m_hat[i_tip]) if fin[i_tip] else None,
            "sigma": float(e["payload_sigma"].iloc[i_tip]),
            "error": err,
            "valid": bool(e["valid"].iloc[i_tip]),
            "valid_fraction": float(e["valid"].iloc[i0 : i_tip + 1].mean()),
            "tip": tip,
            "extrapolated": extrapolated,
        }
    result = TipResult(
        twin_tip=float(df["true_payload_mass"].iloc[i_tip]),
        twin_tip_t=float(t[i_tip]),
        twin_wheel=wheel,
        nominal_at_tip=min(edge_tipping_masses(vs, st).values()),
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

    Every case runs as the built-in ``tip-test`` (arm locked while the load grows). With
    ``estimate``, it runs again with the arm held by its closed valves (``lock=False``), so
    that the pressures carry the load, for an estimator of ``method`` calibrated on the twin's
    ``calibration`` scenario (same seed and ballast: the same machine as built); that run is
    skipped where the arm cap pressure reaches the relief valve (the arm would sink).

    Args:
        progress: Called with each finished :class:`TipResult` (e.g. ``print``).
    """
    cases = tip_cases() if cases is None else cases
    estimators: dict[float, Any] = {}
    out = []
    for case in cases:
        r, _ = run_tip_case(case, machine=machine, seed=seed, lock=True)
        if estimate:
            b = case.rear_ballast
            if b not in estimators:
                estimators[b] = calibrated_estimator(
                    machine, seed=seed, rear_ballast=b, method=method
                )
            ru, _ = run_tip_case(
                case, machine=machine, seed=seed, lock=False, estimator=estimators[b]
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
        "| arm [rad] | ground | ballast [kg] | twin tip [kg] (wheel) | predicted [kg] (edge) "
        "| error | + compliance | as-built + compliance | nominal, attitude at tip "
        "| as-built, attitude at tip | Δpitch meas./pred. [mrad] | estimate − true at tip [kg] "
        "(σ) | tip with estimate [kg] (error) | twin tip, arm not locked [kg] |\n"
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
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
        rows.append(
            f"| {c.arm_height:+.2f} | {c.ground} | {c.rear_ballast:g} "
            f"| {_kg(r.twin_tip)} ({r.twin_wheel or '–'}) "
            f"| {_kg(r.predicted)} ({r.predicted_edge}) | **{_pct(r.error())}** "
            f"| {_pct(r.error(r.compliant))} | {_pct(r.error(r.compliant_as_built))} "
            f"| {_pct(r.error(r.nominal_at_tip))} | {_pct(r.error(r.as_built_at_tip))} "
            f"| {dp} | {est_err} | {est_tip} | {unlocked} |"
        )
    return head + "\n".join(rows) + "\n"


def cog_check(
    scenarios: tuple[str, ...] = ("work-cycle", "work-cycle-slope-pitch", "work-cycle-slope-roll"),
    *,
    machine: Any = "reference",
    seed: int = 0,
) -> list[dict[str, Any]]:
    """COG of :class:`VehicleStability` with the known payload against the twin's
    ``true_cog_*`` over work cycles [mm]: with the nominal machine file (what the estimators
    get) and with the twin's as-built machine (what is left is not the perturbation)."""
    from loadtwin.twin.simulate import Twin

    out = []
    for name in scenarios:
        tw = Twin(machine, name, seed=seed)
        df = tw.run().df
        known = df["true_payload_mass"].to_numpy(float)
        row: dict[str, Any] = {"scenario": name, "seed": seed}
        for label, mach in (("nominal", tw.machine_nominal), ("as_built", tw.machine)):
            vs = VehicleStability(mach, payload_point=tw.payload_point)
            row[label] = cog_error(vs.evaluate_log(df, known), df)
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
        for label in ("nominal", "as_built"):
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
    """``python -m loadtwin.stability.report [--write docs/stability.md]``: run the full
    validation (18 tip tests, the COG check) and print or write the tables (about 3 min)."""
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m loadtwin.stability.report", description=main.__doc__
    )
    p.add_argument("--write", metavar="DOC", help="replace the tables in this Markdown file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-estimate", action="store_true", help="known payload only")
    a = p.parse_args(argv)
    res = validate_tip(
        seed=a.seed,
        estimate=not a.no_estimate,
        progress=lambda r: print(
            f"{r.case.name}: twin {_kg(r.twin_tip)} kg, "
            f"predicted {_kg(r.predicted)} kg "
            f"({_pct(r.error())})",
            flush=True,
        ),
    )
    tips = tip_table(res)
    cogs = cog_table(cog_check(seed=a.seed))
    if a.write:
        path = Path(a.write)
        text = replace_block(path.read_text("utf-8"), "tip-table", tips)
        text = replace_block(text, "cog-table", cogs)
        path.write_text(text, "utf-8")
    else:
        print(tips)
        print(cogs)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
