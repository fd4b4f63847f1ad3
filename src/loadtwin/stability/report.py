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
  Force-Angle [rad] over time, with the status as coloured bands.

The compliance model (wheel loads, deflections, the compliant tipping payload) is in
:mod:`loadtwin.stability.compliance`, the validation on the twin (tip test, COG check) in
:mod:`loadtwin.studies.stability_validation`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from loadtwin.io.jsonable import to_json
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
        ``critical_edge``, ``margin_<edge>`` [m], ``allowable_kg``, ``tipping_mass``,
        ``tipping_mass_rigid`` [kg], ``load_ratio`` [-], ``cog_x/y/z`` [m]), ``status`` and the
        Force-Angle columns of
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


def cog_error(result: dict[str, NDArray[Any]], df: pd.DataFrame) -> dict[str, Any]:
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


LIFT_MEAN_FORCE = 200.0
LIFT_MEAN_S = 0.1
"""[N], [s] the driving twin's lift-off (``until = "wheel_liftoff"``,
``loadtwin.twin.stepper.LIFTOFF_MEAN_FORCE``): a tyre whose load averaged over this window is
below this force has lifted, from the window's start. Such a run stops there, often before a
tyre's load reaches :data:`LIFT_FORCE`; :func:`truth_check` falls back to it."""


def first_mean_lift(df: pd.DataFrame, wheels: tuple[str, ...] = WHEELS) -> tuple[int, str] | None:
    """First sample from which one of ``wheels`` carries less than :data:`LIFT_MEAN_FORCE`
    on average over :data:`LIFT_MEAN_S`: (index of the window's start, wheel)."""
    t = df["t"].to_numpy(float)
    if len(t) < 2:
        return None
    need = max(round(LIFT_MEAN_S / float(np.median(np.diff(t)))), 1)
    best: tuple[int, str] | None = None
    for w in wheels:
        f = np.nan_to_num(df[f"true_fz_{w}"].to_numpy(float), nan=np.inf)
        if f.size < need:
            continue
        c = np.concatenate(([0.0], np.cumsum(f)))
        hit = np.flatnonzero((c[need:] - c[:-need]) / need < LIFT_MEAN_FORCE)
        if hit.size and (best is None or hit[0] < best[0]):
            best = (int(hit[0]), w)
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


DRIVE_TRAVEL_M = 0.5
"""[m] a log whose chassis origin travels further than this horizontally (``true_chassis_x/y``)
is of a machine that drove: :func:`truth_check` leaves its COG error out."""


def _travel(df: pd.DataFrame) -> float:
    """[m] the chassis origin's largest horizontal distance from its first position (0 without
    the ``true_chassis_x/y`` columns)."""
    if "true_chassis_x" not in df.columns or "true_chassis_y" not in df.columns or not len(df):
        return 0.0
    x, y = df["true_chassis_x"].to_numpy(float), df["true_chassis_y"].to_numpy(float)
    d = np.hypot(x - x[0], y - y[0])
    return float(np.nanmax(d)) if np.isfinite(d).any() else 0.0


def truth_check(vs: VehicleStability, df: pd.DataFrame, frame: pd.DataFrame) -> dict[str, Any]:
    """COG error and wheel lift-off against the twin's truth (see the module docstring).

    Args:
        vs: The assessment used for ``frame``.
        df: The twin log (with ``true_*``).
        frame: :func:`stability_frame` of that log (estimated payload).
    """
    known = df["true_payload_mass"].to_numpy(float)
    with_known = vs.evaluate_log(df, known)
    moved = _travel(df)
    out: dict[str, Any] = {
        # the twin's COG is in its world frame, the assessment's about the chassis origin at
        # yaw 0: only comparable on a machine that stays where it stands (the log has no yaw)
        "cog_error_mm": None
        if moved > DRIVE_TRAVEL_M
        else {
            "known_payload": cog_error(with_known, df),
            "estimated_payload": cog_error(frame, df),
        },
        "travel_m": moved,
        "payload_error_kg": _stats(
            (frame["payload_mass"].to_numpy(float) - known)[frame["payload_valid"].to_numpy(bool)]
        ),
    }
    fz_cols = [f"true_fz_{w}" for w in WHEELS]
    # wheel loads simulated (the twin's ideal mode has no tyres and logs zeros)
    if all(c in df.columns for c in fz_cols) and np.nanmax(df[fz_cols].to_numpy(float)) > 1.0:
        pred = predicted_lift(vs, frame, df, frame["payload_mass"], frame["payload_valid"])
        pred_known = predicted_lift(vs, with_known, df, known)
        act = _lift_event(df, first_lift(df) or first_mean_lift(df))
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
    if "status_static" in frame:  # the operator's status added (``loadtwin stability``)
        ss = frame["status_static"].to_numpy(object)
        out["status_fraction_static"] = {s.value: float(np.sum(ss == s.value)) / n for s in Status}
        out["min_allowable_operator_kg"] = _at(frame, "allowable_operator_kg", "min")[0]
        out["max_load_ratio_operator"] = _at(frame, "load_ratio_operator", "max")[0]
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
    if "tipping_mass_rigid" in frame and not np.array_equal(
        frame["tipping_mass_rigid"].to_numpy(float),
        frame["tipping_mass"].to_numpy(float),
        equal_nan=True,
    ):
        ax.plot(
            t,
            frame["tipping_mass_rigid"].to_numpy(float),
            color="C4",
            lw=0.8,
            ls=":",
            label="tipping payload, rigid",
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
