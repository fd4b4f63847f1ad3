"""The papers' figures drawn from the twin runs (PNG, Agg backend, written atomically).

* :func:`fig10` — arm joint torque: from the pressures (with damping), the ideal torque
  (the twin's rigid-body ``true_tau_arm``), and with the damping model; angles above.
* :func:`fig11` — payload estimate without and with the damping model against the truth.
* :func:`fig12` — estimate and moving RMS over time with the ±5 % band and the error panel,
  with and without the damping model side by side.
* :func:`fig4` — Yung et al.'s full-scale error per payload and condition, proposed (static)
  method against linear interpolation, the paper's values beside the twin's.

Every axis has its unit, every panel a legend, the truth is drawn in black.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from loadtwin.dynamics import loader_regressor, physical_parameters
from loadtwin.files import atomic_path
from loadtwin.io.logs import Log
from loadtwin.machine import Machine
from loadtwin.studies.reproduce.common import T0, lowpass, measured_torques

C_MEAS = "tab:blue"
C_IDEAL = "tab:orange"
C_COMP = "#d4a017"  # the paper's yellow, dark enough to read
C_NONE = "tab:blue"
C_TRUTH = "black"


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "legend.fontsize": 8})
    return plt


def _save(fig: Any, path: Path, plt: Any) -> Path:
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return path


def _angles(ax: Any, machine: Machine, log: Log, pitch: bool = False) -> None:
    mt_phi, mt_th4 = _sensor_angles(machine, log)
    t = log.df["t"].to_numpy(float)
    ax.plot(t, np.degrees(mt_phi), color="tab:purple", lw=1.2, label="arm φ (chord vs chassis)")
    ax.plot(t, np.degrees(mt_th4), color="tab:green", lw=1.2, label="implement θ4")
    ax.set_ylabel("angle [deg]")
    ax.grid(alpha=0.3)
    lo = float(np.nanmin(np.degrees(np.minimum(mt_phi, mt_th4))))
    hi = float(np.nanmax(np.degrees(np.maximum(mt_phi, mt_th4))))
    ax.set_ylim(lo - 0.05 * (hi - lo), hi + 0.35 * (hi - lo))
    handles, labels = ax.get_legend_handles_labels()
    if pitch:
        ax2 = ax.twinx()
        p = -log.df["pitch"].to_numpy(float)
        ax2.plot(t, np.degrees(p), color="tab:gray", lw=0.8, label="pitch, nose-up (right axis)")
        ax2.set_ylabel("pitch [deg]")
        lim = max(0.5, float(np.nanmax(np.abs(np.degrees(p)))) * 1.3)
        ax2.set_ylim(-lim, lim)
        h2, l2 = ax2.get_legend_handles_labels()
        handles += h2
        labels += l2
    ax.legend(handles, labels, loc="upper right", ncol=3)


def _sensor_angles(machine: Machine, log: Log) -> tuple[np.ndarray, np.ndarray]:
    s = machine.spec.sensors
    phi = s.arm_angle.sign * (log.df["arm_angle"].to_numpy(float) - s.arm_angle.zero_offset)
    th4 = s.implement_angle.sign * (
        log.df["implement_angle"].to_numpy(float) - s.implement_angle.zero_offset
    )
    return phi, th4


# --- Fig. 10 ---------------------------------------------------------------------------------
def fig10(machine: Machine, log: Log, est: Any, path: Path) -> Path:
    """Arm torque of the damping-fit log: from pressures, ideal, with the damping model."""
    plt = _plt()
    mt = measured_torques(machine, log)
    c_arm = float(est.friction_arm_[0])
    comp = mt.tau3 - mt.j3 * c_arm * mt.v_arm
    dt = float(np.median(np.diff(mt.t)))
    ideal = lowpass(log.df["true_tau_arm"].to_numpy(float), dt)
    # the fit's target: the nominal rigid model with the known payload along the measured states
    imp = machine.spec.loader.implement
    px, pz = imp.r * math.cos(imp.alpha), imp.r * math.sin(imp.alpha)
    mass = float(np.nanmedian(log.df["true_payload_mass"]))
    dpi = mass * np.array([px * px + pz * pz, machine.a3**2, px, pz, machine.a3, 0.0])
    Y = loader_regressor(mt.q, mt.qd, mt.qdd, machine.a2, machine.a3, machine.g)
    tau = Y @ (physical_parameters(machine) + dpi)
    nominal = tau[:, 0] + tau[:, 1]
    fig, ax = plt.subplots(
        2, 1, figsize=(10, 6.4), sharex=True, gridspec_kw={"height_ratios": [1, 1.6]}
    )
    _angles(ax[0], machine, log)
    ax[0].set_title(
        f"Fig. 10 on the twin: arm joint torque, damping-fit log "
        f"(scenario calibration, {mass:g} kg)"
    )
    t = mt.t
    k = 1e-3

    def rms(x: np.ndarray) -> float:
        sel = t >= T0
        return float(np.sqrt(np.mean((x[sel] - ideal[sel]) ** 2))) * k

    ax[1].plot(
        t,
        mt.tau3 * k,
        color=C_MEAS,
        lw=1.0,
        label=f"from pressures, with damping (RMS diff. {rms(mt.tau3):.1f} kN·m)",
    )
    ax[1].plot(
        t,
        ideal * k,
        color=C_IDEAL,
        lw=1.6,
        label="ideal: twin's rigid-body torque true_tau_arm (same filter)",
    )
    ax[1].plot(
        t,
        comp * k,
        color=C_COMP,
        lw=1.2,
        label=f"with damping model, C_HC = {c_arm:.3g} N·s/m (RMS diff. {rms(comp):.1f} kN·m)",
    )
    ax[1].plot(
        t,
        nominal * k,
        color="0.35",
        lw=0.8,
        ls="--",
        label="fit target: nominal rigid model + known payload along measured states",
    )
    ax[1].set_ylabel("arm joint torque τ3 [kN·m]")
    ax[1].set_xlabel("time [s]")
    ax[1].grid(alpha=0.3)
    ax[1].legend(loc="upper right", fontsize=7.5)
    lo, hi = np.percentile(np.concatenate([mt.tau3, ideal, comp]) * k, [0.5, 99.5])
    pad = 0.35 * (hi - lo)
    ax[1].set_ylim(lo - 0.05 * (hi - lo), hi + pad)
    fig.tight_layout()
    return _save(fig, path, plt)


# --- Fig. 11 ---------------------------------------------------------------------------------
def _masked(o: pd.DataFrame, col: str = "payload_mass") -> np.ndarray:
    v = o[col].to_numpy(float).copy()
    if col == "payload_mass":
        v[~o["valid"].to_numpy(bool)] = np.nan
    return v


def _ylim(
    ax: Any, truth: float, series: Sequence[np.ndarray], lo_f: float = -0.6, hi_f: float = 2.6
) -> bool:
    """Limits around the truth; True if some series is clipped."""
    span = max(truth, 100.0)
    lo, hi = truth + lo_f * span, truth + hi_f * span
    vals = np.concatenate([s[np.isfinite(s)] for s in series])
    lo_d, hi_d = np.percentile(vals, [0.5, 99.5]) if vals.size else (lo, hi)
    a, b = max(lo, min(lo_d, truth - 0.1 * span)), min(hi, max(hi_d, truth + 0.1 * span))
    y0, y1 = a - 0.05 * (b - a), b + 0.25 * (b - a)
    ax.set_ylim(y0, y1)
    return bool(vals.size and (vals.min() < y0 or vals.max() > y1))


def fig11(
    machine: Machine,
    log: Log,
    o_none: pd.DataFrame,
    o_comp: pd.DataFrame,
    r_none: Mapping[str, Any],
    r_comp: Mapping[str, Any],
    path: Path,
) -> Path:
    """Estimate without and with the damping model against the truth (the 475 kg test log)."""
    plt = _plt()
    t = log.df["t"].to_numpy(float)
    truth = log.df["true_payload_mass"].to_numpy(float)
    m = float(np.nanmedian(truth))
    fig, ax = plt.subplots(
        3, 1, figsize=(10, 8.0), sharex=True, gridspec_kw={"height_ratios": [1, 1.4, 1.4]}
    )
    _angles(ax[0], machine, log, pitch=True)
    ax[0].set_title(
        f"Fig. 11 on the twin: payload estimation with and without the damping model "
        f"(scenario tuerlinckx2025, {m:g} kg)"
    )
    n, c = _masked(o_none), _masked(o_comp)
    clip = _ylim(ax[1], m, [n, c])
    ax[1].plot(
        t,
        n,
        color=C_NONE,
        lw=0.7,
        label=f"M̂ no damping model: Ē = {r_none['E_percent']:.1f} %"
        + (" (clipped)" if clip else ""),
    )
    ax[1].plot(
        t, c, color=C_COMP, lw=0.9, label=f"M̂ damping model: Ē = {r_comp['E_percent']:.1f} %"
    )
    ax[1].plot(t, truth, color=C_TRUTH, lw=1.6, label="true payload M_pl")
    ax[1].set_ylabel("payload [kg]")
    ax[1].legend(loc="upper right", ncol=3, framealpha=0.92)
    ax[1].grid(alpha=0.3)
    nm, cm = (
        o_none["payload_mass_mvrms"].to_numpy(float),
        o_comp["payload_mass_mvrms"].to_numpy(float),
    )
    clip = _ylim(ax[2], m, [nm, cm])
    ax[2].plot(
        t,
        nm,
        color=C_NONE,
        lw=1.4,
        label=f"M̂_MvRMS no damping model: Ē_MvRMS = {r_none['E_mvrms_percent']:.1f} %"
        + (" (clipped)" if clip else ""),
    )
    ax[2].plot(
        t,
        cm,
        color=C_COMP,
        lw=1.6,
        label=f"M̂_MvRMS damping model: Ē_MvRMS = {r_comp['E_mvrms_percent']:.1f} %",
    )
    ax[2].plot(t, truth, color=C_TRUTH, lw=1.6, label="true payload M_pl")
    ax[2].set_ylabel("moving RMS (10 s) [kg]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(loc="upper right", ncol=2, framealpha=0.92)
    ax[2].grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path, plt)


# --- Fig. 12 ---------------------------------------------------------------------------------
def fig12(
    machine: Machine,
    log: Log,
    o_comp: pd.DataFrame,
    o_none: pd.DataFrame,
    r_comp: Mapping[str, Any],
    r_none: Mapping[str, Any],
    path: Path,
) -> Path:
    """Estimate, moving RMS, ±5 % band and the error panel; with / without the damping model."""
    plt = _plt()
    t = log.df["t"].to_numpy(float)
    truth = log.df["true_payload_mass"].to_numpy(float)
    m = float(np.nanmedian(truth))
    fig, ax = plt.subplots(
        3, 2, figsize=(13, 8.2), sharex=True, gridspec_kw={"height_ratios": [1, 1.5, 1.2]}
    )
    for j, (o, r, name, color) in enumerate(
        (
            (o_comp, r_comp, "with damping model", C_COMP),
            (o_none, r_none, "without damping model", C_NONE),
        )
    ):
        _angles(ax[0, j], machine, log)
        ax[0, j].set_title(f"Fig. 12 on the twin, {name} ({m:g} kg)")
        est = _masked(o)
        mv = o["payload_mass_mvrms"].to_numpy(float)
        a = ax[1, j]
        clip = _ylim(a, m, [est, mv], *((-0.4, 1.6) if j == 0 else (-1.5, 3.5)))
        a.fill_between(
            t, truth * 0.95, truth * 1.05, color="0.6", alpha=0.35, lw=0, label="M_pl ± 5 %"
        )
        a.plot(
            t,
            est,
            color=color,
            lw=0.7,
            alpha=0.8,
            label="estimate M̂" + (" (clipped)" if clip else ""),
        )
        a.plot(t, mv, color="tab:red", lw=1.6, label="moving RMS M̂_MvRMS (10 s)")
        a.plot(t, truth, color=C_TRUTH, lw=1.4, label="true payload M_pl")
        a.set_ylabel("payload [kg]")
        a.legend(loc="upper right", ncol=2, framealpha=0.92)
        a.grid(alpha=0.3)
        b = ax[2, j]
        with np.errstate(all="ignore"):
            e1 = 100 * np.abs(est - truth) / truth
            e2 = 100 * np.abs(mv - truth) / truth
        e1[t < T0] = np.nan
        e2[t < T0] = np.nan
        b.plot(
            t,
            e1,
            color=color,
            lw=0.7,
            alpha=0.8,
            label=f"|M̂ − M_pl| / M_pl (mean {r['E_percent']:.1f} %)",
        )
        b.plot(
            t,
            e2,
            color="tab:red",
            lw=1.6,
            label=f"|M̂_MvRMS − M_pl| / M_pl (mean {r['E_mvrms_percent']:.1f} %)",
        )
        b.axhline(5.0, color="black", ls=":", lw=1.2, label="5 %")
        fin = np.concatenate([e1[np.isfinite(e1)], e2[np.isfinite(e2)]])
        top = max(10.0, float(np.percentile(fin, 97)) * 1.3) if fin.size else 10.0
        b.set_ylim(0, top)
        b.set_ylabel("absolute error [%]")
        b.set_xlabel("time [s]")
        b.legend(loc="upper right", ncol=1, framealpha=0.92)
        b.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path, plt)


# --- Fig. 4 (Yung et al. 2016) ---------------------------------------------------------------
def fig4(
    panels: Sequence[tuple[str, Mapping[str, Mapping[tuple[float, int], float]]]],
    paper: Mapping[str, Mapping[tuple[float, int], float]],
    payloads: Sequence[float],
    full_scale: float,
    path: Path,
) -> Path:
    """Signed full-scale error ``100·(M̂ − M)/M_fs`` per payload and condition.

    Args:
        panels: (title, {"static"|"interpolation": {(payload, condition): estimate}}) per twin
            variant.
        paper: the paper's estimates in the same form.
    """
    plt = _plt()
    n = len(panels)
    fig, axes = plt.subplots(n, 1, figsize=(11, 2.9 * n + 0.8), sharex=True, squeeze=False)
    xs, ticks = [], []
    for i, m in enumerate(payloads):
        for c in (1, 2, 3, 4):
            xs.append((m, c, i * 5 + c))
            ticks.append(f"{c}")
    styles = {
        "static": ("tab:blue", "o", "proposed (static, Yung)"),
        "interpolation": ("tab:red", "s", "linear interpolation"),
    }
    for ax, (title, data) in zip(axes[:, 0], panels, strict=True):
        for meth, (color, mk, label) in styles.items():
            for src, vals, filled in (
                ("twin", data.get(meth, {}), True),
                ("paper", paper.get(meth, {}), False),
            ):
                x = [p for (m, c, p) in xs if (m, c) in vals]
                y = [100.0 * (vals[(m, c)] - m) / full_scale for (m, c, _) in xs if (m, c) in vals]
                off = -0.15 if meth == "static" else 0.15
                ax.plot(
                    np.array(x) + off,
                    y,
                    ls="none",
                    marker=mk,
                    ms=6,
                    color=color,
                    mfc=color if filled else "white",
                    mew=1.4,
                    label=f"{src}: {label}",
                )
        for lvl, ls in ((5, "--"), (10, ":")):
            ax.axhline(lvl, color="0.4", ls=ls, lw=0.9)
            ax.axhline(-lvl, color="0.4", ls=ls, lw=0.9)
        ax.axhline(0, color="black", lw=0.6)
        ax.set_ylabel("full-scale error [%]")
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
        ys = [ln.get_ydata() for ln in ax.get_lines() if len(ln.get_ydata()) > 2]
        allv = np.concatenate([np.asarray(y, dtype=float) for y in ys]) if ys else np.zeros(1)
        lim = max(12.0, float(np.nanmax(np.abs(allv))) * 1.15)
        ax.set_ylim(-lim, lim * 1.25)
        for i, m in enumerate(payloads):
            ax.text(
                i * 5 + 2.5,
                0.97,
                f"{m:g} kg",
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=8.5,
                fontweight="bold",
            )
            if i:
                ax.axvline(i * 5, color="0.8", lw=0.8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    ax = axes[-1, 0]
    ax.set_xticks([p for (_, _, p) in xs])
    ax.set_xticklabels(ticks)
    ax.set_xlabel(
        "condition (1, 3: low / high lift speed, maximum bucket angle; 2, 4: low / high "
        "speed, mid bucket angle), grouped by payload: " + ", ".join(f"{m:g} kg" for m in payloads)
    )
    fig.suptitle(
        "Fig. 4 on the twin: error in payload estimation relative to the full scale "
        f"{full_scale:g} kg (dashed ±5 %, dotted ±10 %)",
        fontsize=10,
    )
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.035, 1, 1))
    return _save(fig, path, plt)
