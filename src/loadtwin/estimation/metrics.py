"""Accuracy metrics of an estimate against the truth (metrics may read truth; estimators may not).

* ``E_percent``: Ē, eq. (16): ``100·mean|M̂ − M_pl| / M_pl`` over the valid samples.
* ``E_mvrms_percent``: Ē_MvRMS, eq. (18): the same for the moving RMS (eq. 17), over the
  samples where it is defined; ``E_mvmean_percent`` / ``E_mvmedian_percent`` for the moving
  mean / median.
* ``full_scale_error_percent``: Yung et al. 2016's full-scale error, ``100·mean|M̂ − M_pl| /
  M_fs`` with ``M_fs`` the campaign's largest payload (``full_scale``; default the log's).
* ``abs_error_kg``: ``mean|M̂ − M_pl|`` over the valid samples [kg].

Percent errors are computed over the samples whose true payload is positive and are None when
there are none (a zero or unknown payload). Every value is a plain float, int or None (strict
JSON, no NaN).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike


def _f(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _mean(x: np.ndarray) -> float | None:
    return _f(np.mean(x)) if x.size else None


def evaluate(
    est: pd.DataFrame,
    truth: ArrayLike | float | None = None,
    *,
    full_scale: float | None = None,
    t0: float | None = None,
) -> dict[str, Any]:
    """Summary figures of one estimate (see the module docstring).

    Args:
        est: Output of ``estimate``.
        truth: True payload per sample [kg] (or one number); None: only the estimate's own
            figures.
        full_scale: M_fs for the full-scale error [kg].
        t0: Ignore samples before this time [s] (eq. 16's T0).
    """
    n = len(est)
    keep = np.ones(n, dtype=bool) if t0 is None else est["t"].to_numpy() >= t0
    m = est["payload_mass"].to_numpy(dtype=float)
    valid = est["valid"].to_numpy(dtype=bool) & keep & np.isfinite(m)
    out: dict[str, Any] = {
        "n_samples": int(n),
        "valid_fraction": _f(valid.sum() / max(int(keep.sum()), 1)),
        "payload_mean": _mean(m[valid]),
        "payload_sigma_mean": _mean(est["payload_sigma"].to_numpy(float)[valid]),
    }
    series = {
        "mvrms": "payload_mass_mvrms",
        "mvmean": "payload_mass_mvmean",
        "mvmedian": "payload_mass_mvmedian",
    }
    defined = {}
    for key, col in series.items():
        if col in est.columns:
            v = est[col].to_numpy(dtype=float)
            ok = keep & np.isfinite(v)
            defined[key] = (v, ok)
            out[f"payload_{key}_mean"] = _mean(v[ok])
    if truth is None:  # the same keys, unknown
        for k in (
            "true_payload",
            "abs_error_kg",
            "bias_kg",
            "E_percent",
            "full_scale_error_percent",
            "within_2sigma",
        ):
            out[k] = None
        for key in defined:
            out[f"abs_error_{key}_kg"] = None
            out[f"E_{key}_percent"] = None
        return out
    tr = np.broadcast_to(np.asarray(truth, dtype=float), (n,))
    known = np.isfinite(tr)
    out["true_payload"] = _mean(tr[known])
    fs = full_scale if full_scale is not None else (float(np.nanmax(tr)) if known.any() else None)
    pos = known & (tr > 0)
    sel = valid & known
    err = m - tr
    out["abs_error_kg"] = _mean(np.abs(err[sel]))
    out["bias_kg"] = _mean(err[sel])
    out["E_percent"] = _mean(100.0 * np.abs(err[valid & pos]) / tr[valid & pos])
    out["full_scale_error_percent"] = (
        _mean(100.0 * np.abs(err[sel]) / fs) if fs and fs > 0 else None
    )
    for key, (v, ok) in defined.items():
        e = v - tr
        out[f"abs_error_{key}_kg"] = _mean(np.abs(e[ok & known]))
        out[f"E_{key}_percent"] = _mean(100.0 * np.abs(e[ok & pos]) / tr[ok & pos])
    sig = est["payload_sigma"].to_numpy(float)
    cov = sel & np.isfinite(sig)
    out["within_2sigma"] = _f(np.mean(np.abs(err[cov]) <= 2 * sig[cov])) if cov.any() else None
    return out


def table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, str]]) -> str:
    """A Markdown table: ``columns`` are (key, header, format) triples; None prints as '—'."""
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    rule = "| " + " | ".join("---" for _ in columns) + " |"
    lines = [head, rule]
    for r in rows:
        cells = []
        for key, _, fmt in columns:
            v = r.get(key)
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                cells.append("—")
            elif fmt:
                cells.append(format(v, fmt))
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
