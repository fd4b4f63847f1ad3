"""The estimate against the truth, as the 2025 paper's Fig. 11-12: joint angles; the estimate,
its moving RMS and moving mean against the true payload; their absolute error with the 5 %
line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from loadtwin.files import atomic_path
from loadtwin.kinematics import arm_phi_from_reading, theta4_from_reading
from loadtwin.machine import Machine


def plot_estimate(
    est: pd.DataFrame, log_df: pd.DataFrame, machine: Machine, path: str | Path, title: str = ""
) -> Path:
    """Draw and save (atomically) the figure; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = est["t"].to_numpy()
    truth = (
        log_df["true_payload_mass"].to_numpy(float)
        if "true_payload_mass" in log_df.columns
        else None
    )
    n = 3 if truth is not None and np.nanmax(truth) > 0 else 2
    fig, ax = plt.subplots(n, 1, figsize=(10, 2.6 * n + 0.6), sharex=True)
    phi = arm_phi_from_reading(machine, log_df["arm_angle"].to_numpy(float))
    th4 = theta4_from_reading(machine, log_df["implement_angle"].to_numpy(float))
    ax[0].plot(t, np.degrees(phi), label="arm φ (chord vs chassis)")
    ax[0].plot(t, np.degrees(th4), label="implement θ4")
    ax[0].plot(
        t, np.degrees(-log_df["pitch"].to_numpy(float)) * 10, lw=0.8, label="pitch, nose-up ×10"
    )
    ax[0].set_ylabel("angle [deg]")
    ax[0].legend(loc="upper right", fontsize=8)
    m = np.where(est["valid"].to_numpy(bool), est["payload_mass"].to_numpy(float), np.nan)
    ax[1].plot(t, m, lw=0.6, color="tab:blue", label="estimate M̂ (valid samples)")
    ax[1].plot(t, est["payload_mass_mvrms"], lw=1.6, color="tab:orange", label="moving RMS M̂_MvRMS")
    ax[1].plot(
        t, est["payload_mass_mvmean"], lw=1.2, ls="--", color="tab:green", label="moving mean"
    )
    if truth is not None:
        ax[1].plot(t, truth, color="black", lw=1.4, label="true payload M_pl")
    ax[1].set_ylabel("payload [kg]")
    lo, hi = np.nanpercentile(np.concatenate([m[np.isfinite(m)], [0.0]]), [1, 99])
    top = max(hi, np.nanmax(truth) if truth is not None else hi)
    ax[1].set_ylim(min(lo, 0.0) - 0.1 * (top + 1), top * 1.25 + 10)
    ax[1].legend(loc="upper right", fontsize=8)
    if n == 3 and truth is not None:
        with np.errstate(all="ignore"):
            e1 = 100 * np.abs(m - truth) / truth
            e2 = 100 * np.abs(est["payload_mass_mvrms"].to_numpy(float) - truth) / truth
        ax[2].plot(t, e1, lw=0.6, color="tab:blue", label="|M̂ − M_pl| / M_pl")
        ax[2].plot(t, e2, lw=1.6, color="tab:orange", label="|M̂_MvRMS − M_pl| / M_pl")
        ax[2].axhline(5.0, color="red", ls=":", label="5 %")
        ax[2].set_ylabel("abs. error [%]")
        fin = e1[np.isfinite(e1)]
        ax[2].set_ylim(0, max(10.0, float(np.percentile(fin, 95)) * 1.2) if fin.size else 10.0)
        ax[2].legend(loc="upper right", fontsize=8)
    ax[-1].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return path
