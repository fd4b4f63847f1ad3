"""Cross-check of twin against the 3R model, and what each realistic effect costs eq. (13).

:func:`eq13_payload` is a plain implementation of the paper's dynamic payload estimate (eq.
11-13, corrected) on a twin log, using only ``loadtwin.dynamics`` and ``loadtwin.hydraulics``
with the **nominal, perturbation-free** machine: joint angles from the sensor channels,
velocities/accelerations by a Savitzky-Golay differentiator, torques from the pressures
(``τ = J·F``, ``η`` = 1, smoothed by the same Savitzky-Golay filter so that torque and
kinematics carry the same delay), ``τNL`` from the regressor and the machine file's physical
parameters.

:func:`error_breakdown` runs one scenario in ideal mode, then with each effect switched on
alone, then with all of them (the realistic twin), and tabulates the payload error;
:func:`write_breakdown` puts that table into ``docs/twin.md`` between the markers
``<!-- breakdown:begin -->`` and ``<!-- breakdown:end -->`` (run
``python -m loadtwin.studies.breakdown docs/twin.md``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from loadtwin import __version__
from loadtwin.dynamics import loader_regressor, payload_denominator, physical_parameters
from loadtwin.files import write_text_atomic
from loadtwin.hydraulics import torques_from_pressures
from loadtwin.kinematics import model_angles
from loadtwin.machine import Machine, load_machine
from loadtwin.twin.effects import EFFECT_NAMES, Effects
from loadtwin.twin.simulate import Twin

F64 = NDArray[np.float64]
BEGIN, END = "<!-- breakdown:begin -->", "<!-- breakdown:end -->"


def eq13_payload(
    df: pd.DataFrame,
    machine: Machine,
    *,
    window_s: float = 0.031,
    polyorder: int = 5,
    truth_angles: bool = False,
) -> F64:
    """Payload estimate [kg] per sample by eq. (13) from a twin log.

    Args:
        df: The log (sensor channels; ``true_theta*`` with ``truth_angles``).
        machine: The nominal machine file the estimator believes.
        window_s: Savitzky-Golay window [s] for the angle derivatives.
        polyorder: Its polynomial order.
        truth_angles: Use ``true_theta2/3/4`` instead of the sensor readings.
    """
    dt = float(np.median(np.diff(df["t"].to_numpy())))
    if truth_angles:
        q = df[["true_theta2", "true_theta3", "true_theta4"]].to_numpy()
    else:
        q = model_angles(
            machine,
            df["pitch"].to_numpy(),
            df["arm_angle"].to_numpy(),
            df["implement_angle"].to_numpy(),
        )
    w = max(round(window_s / dt) | 1, polyorder + 2 | 1)
    qs = savgol_filter(q, w, polyorder, deriv=0, axis=0)
    qd = savgol_filter(q, w, polyorder, deriv=1, delta=dt, axis=0)
    qdd = savgol_filter(q, w, polyorder, deriv=2, delta=dt, axis=0)
    t3, t4 = torques_from_pressures(
        machine, qs, df["p_arm_cap"], df["p_arm_rod"], df["p_imp_cap"], df["p_imp_rod"]
    )
    tnl = (
        loader_regressor(qs, qd, qdd, machine.a2, machine.a3, machine.g)
        @ physical_parameters(machine)
    )[:, 1]
    imp = machine.spec.loader.implement
    den = payload_denominator(qs, qd, qdd, machine.a2, machine.a3, imp.r, imp.alpha, machine.g)
    # the same filter on the measured torque as on the angles (no phase mismatch between them)
    t34 = savgol_filter(np.asarray(t3 - t4, dtype=float), w, polyorder, deriv=0)
    return np.asarray((t34 - tnl) / den, dtype=float)


@dataclass(frozen=True)
class PayloadError:
    """Eq. (13) payload error over the moving part of a run.

    Attributes:
        mean_abs_pct: Paper's eq. (16): mean |M̂ − M| / M [%].
        bias_pct: (mean M̂ − M) / M [%].
        p95_pct: 95th percentile of |M̂ − M| / M [%].
        max_pct: Largest |M̂ − M| / M [%].
        mvrms_pct: Paper's eq. (18): mean |M̂_MvRMS − M| / M [%], the moving RMS (eq. 17)
            over a 10 s trailing window (shorter at the start of the interval).
        n: Samples used.
    """

    mean_abs_pct: float
    bias_pct: float
    p95_pct: float
    max_pct: float
    mvrms_pct: float
    n: int


def payload_error(est: F64, df: pd.DataFrame, t0: float, t1: float | None = None) -> PayloadError:
    """Compare an estimate with ``true_payload_mass`` for ``t0 ≤ t ≤ t1``."""
    t = df["t"].to_numpy()
    sel = (t >= t0) & (t <= (t[-1] if t1 is None else t1))
    m = df["true_payload_mass"].to_numpy()[sel]
    x = est[sel]
    e = (x - m) / m * 100.0
    a = np.abs(e)
    dt = float(np.median(np.diff(t)))
    nw = max(round(10.0 / dt), 1)
    c = np.concatenate([[0.0], np.cumsum(x * x)])
    i = np.arange(1, len(x) + 1)
    lo = np.maximum(i - nw, 0)
    rms = np.sqrt((c[i] - c[lo]) / (i - lo))
    mv = float(np.mean(np.abs(rms - m) / m) * 100.0)
    return PayloadError(
        float(a.mean()),
        float(e.mean()),
        float(np.percentile(a, 95)),
        float(a.max()),
        mv,
        int(sel.sum()),
    )


ROWS: tuple[tuple[str, dict[str, bool]], ...] = (
    ("ideal (3R assumptions)", {}),
    ("+ cylinder damping (C_HC)", {"damping": True}),
    ("+ seal friction", {"friction": True}),
    ("+ line losses", {"line_loss": True}),
    ("+ machine as built (perturbation)", {"perturbation": True}),
    ("+ payload COG at the load's point", {"payload_offset": True}),
    ("+ sensor noise, offsets, quantization", {"sensor_noise": True}),
    ("+ sensor rates and latencies", {"sensor_timing": True}),
    ("+ tyre compliance (free chassis)", {"tyre_compliance": True}),
    ("+ cylinder weight", {"cylinder_mass": True}),
    ("realistic (all effects)", {n: True for n in EFFECT_NAMES}),
)


SHORT = (0.031, 5)
"""Differentiator for noise-free 1 kHz angles: 31 ms Savitzky-Golay window, order 5."""
LONG = (0.5, 3)
"""Differentiator for 30 Hz camera angles with noise: 0.5 s window, order 3."""


def error_breakdown(
    scenario: str = "tuerlinckx2025",
    duration: float = 30.0,
    seed: int = 1,
    t0: float = 3.0,
    machine: str | Machine = "reference",
) -> pd.DataFrame:
    """Payload error of eq. (13) with the twin's effects switched on one at a time.

    Each row starts from the ideal twin and switches on one effect (last row: all). The
    estimator always uses the nominal machine and the sensor channels; the same seed in every
    row (the same machine as built and the same noise where those effects are on). Two
    differentiators: :data:`SHORT` (good on ideal data) and :data:`LONG` (what noisy 30 Hz
    camera angles need).
    """

    nominal = load_machine(machine)
    out = []
    for label, on in ROWS:
        eff = Effects.ideal().with_(**on)
        tw = Twin(nominal, scenario, seed=seed, effects=eff)
        res = tw.run(duration)
        ps = payload_error(
            eq13_payload(res.df, nominal, window_s=SHORT[0], polyorder=SHORT[1]), res.df, t0
        )
        pl = payload_error(
            eq13_payload(res.df, nominal, window_s=LONG[0], polyorder=LONG[1]), res.df, t0
        )
        out.append(
            {
                "effect": label,
                "mean abs error % (eq. 16), 31 ms window": ps.mean_abs_pct,
                "mean abs error % (eq. 16), 0.5 s window": pl.mean_abs_pct,
                "bias %, 0.5 s": pl.bias_pct,
                "p95 abs error %, 0.5 s": pl.p95_pct,
                "moving-RMS error % (eq. 18), 0.5 s": pl.mvrms_pct,
                "max loop error mm": res.metadata["max_loop_error_m"] * 1e3,
            }
        )
    return pd.DataFrame(out)


def markdown_table(df: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table (3 significant decimals)."""
    cols = list(df.columns)
    lines = [
        "| " + " | ".join(cols) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(cols) - 1)) + "|",
    ]
    for _, r in df.iterrows():
        cells = [str(r[cols[0]])] + [f"{float(r[c]):.3f}" for c in cols[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_breakdown(path: str | Path, **kwargs: object) -> str:
    """Regenerate the breakdown table in ``path`` between the markers; return the table."""

    df = error_breakdown(**kwargs)  # type: ignore[arg-type]
    args = {"scenario": "tuerlinckx2025", "duration": 30.0, "seed": 1, "t0": 3.0, **kwargs}
    table = (
        f"Generated by `python -m loadtwin.studies.breakdown docs/twin.md` (loadtwin "
        f"{__version__}; scenario `{args['scenario']}`, first {args['duration']:g} s, seed "
        f"{args['seed']}, payload 475 kg, error over t ≥ {args['t0']:g} s).\n\n"
        + markdown_table(df)
    )
    p = Path(path)
    text = p.read_text("utf-8")
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    write_text_atomic(p, text[:a] + "\n" + table + "\n" + text[b:])
    return table


if __name__ == "__main__":  # pragma: no cover
    target = sys.argv[1] if len(sys.argv) > 1 else "docs/twin.md"
    print(write_breakdown(target))
