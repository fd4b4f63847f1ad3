"""A study's summary: per metric, overall and per level of each varied factor, the count, the
mean, the 95th percentile toward the bad side and the worst cell; and histograms.

"Bad side" follows the metric's direction (:class:`loadtwin.studies.study.cells.Kind`): for a
metric where lower is better the p95 is the 95th percentile and the worst the maximum; where
higher is better, the 5th percentile and the minimum. ``info`` metrics get mean and range.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure  # no pyplot: no backend, no global state

from loadtwin.studies.study.cells import KINDS
from loadtwin.studies.study.spec import StudySpec

MAX_LEVELS = 12
"""Per-level rows for the factors the spec lists as values, up to this many levels; ranges
(build seeds) and random intervals are summarized overall only."""


def _numeric(df: pd.DataFrame, name: str) -> bool:
    return name in df and pd.api.types.is_float_dtype(df[name])


def _stats(x: np.ndarray, direction: str) -> dict[str, float]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "mean": np.nan, "p95": np.nan, "worst": np.nan}
    if direction == "higher":
        p, w = float(np.percentile(x, 5)), float(x.min())
    elif direction == "lower":
        p, w = float(np.percentile(x, 95)), float(x.max())
    else:
        p, w = float(x.min()), float(x.max())
    return {"n": int(x.size), "mean": float(x.mean()), "p95": p, "worst": w}


def varied_factors(spec: StudySpec, df: pd.DataFrame) -> list[str]:
    """Factors the spec lists as values (not ranges or intervals), with 2…:data:`MAX_LEVELS`
    levels in the table."""
    return [
        k
        for k, f in spec.factors.items()
        if isinstance(f, list) and k in df and 1 < df[k].nunique() <= MAX_LEVELS
    ]


def summarize(spec: StudySpec, df: pd.DataFrame) -> pd.DataFrame:
    """Tidy summary: one row per (metric, factor, level); factor ``all`` for the whole study."""
    kind = KINDS[spec.kind]
    rows: list[dict[str, Any]] = []
    groups: list[tuple[str, Any, pd.DataFrame]] = [("all", "", df)]
    for f in varied_factors(spec, df):
        groups += [(f, lvl, g) for lvl, g in df.groupby(f, sort=True)]
    for metric, direction in kind.metrics.items():
        if not _numeric(df, metric):
            continue
        for f, lvl, g in groups:
            s = _stats(g[metric].to_numpy(float), direction)
            rows.append({"metric": metric, "better": direction, "factor": f, "level": lvl, **s})
    return pd.DataFrame(rows)


def summary_markdown(summary: pd.DataFrame) -> str:
    """The summary as a Markdown table (p95 / worst toward the bad side; info: min / max)."""
    lines = [
        "| metric | better | factor | level | cells | mean | p95 (bad side) | worst |",
        "|---|---|---|---|---:|---:|---:|---:|",
    ]
    for r in summary.itertuples(index=False):
        lvl = r.level if r.factor != "all" else ""
        lines.append(
            f"| {r.metric} | {r.better} | {r.factor} | {lvl} | {r.n} | {r.mean:.3f} | "
            f"{r.p95:.3f} | {r.worst:.3f} |"
        )
    return "\n".join(lines)


def plot_study(spec: StudySpec, df: pd.DataFrame, out: Path) -> list[Path]:
    """Histograms of the kind's plotted metrics, one colour per machine → the PNG files."""
    paths = []
    out.mkdir(parents=True, exist_ok=True)
    for metric in KINDS[spec.kind].plots:
        if not _numeric(df, metric) or not np.isfinite(df[metric].to_numpy(float)).any():
            continue
        fig = Figure(figsize=(6, 3.2))
        ax = fig.subplots()
        x = df[metric].to_numpy(float)
        bins = np.histogram_bin_edges(x[np.isfinite(x)], bins=20).tolist()
        for name, g in df.groupby("machine", sort=True):
            v = g[metric].to_numpy(float)
            ax.hist(v[np.isfinite(v)], bins=bins, alpha=0.6, label=f"{name} ({len(g)} cells)")
        ax.set_xlabel(metric)
        ax.set_ylabel("cells")
        ax.set_title(f"{spec.name}: {metric}")
        ax.legend()
        fig.tight_layout()
        p = out / f"{spec.name}-{metric}.png"
        fig.savefig(p, dpi=90)
        paths.append(p)
    return paths


def write_summary(spec: StudySpec, df: pd.DataFrame, out: Path, header: str = "") -> Path:
    """``OUT/summary.csv``, ``OUT/summary.md`` (with ``header``) and ``OUT/plots/`` → the .md."""
    s = summarize(spec, df)
    s.to_csv(out / "summary.csv", index=False)
    plots = plot_study(spec, df, out / "plots")
    failed = int(df["error"].notna().sum()) if "error" in df else 0
    text = [
        f"# Study {spec.name} ({spec.kind})",
        "",
        header,
        f"{len(df)} cells, {failed} with an error. Table: `table.parquet`.",
        "",
        summary_markdown(s),
        "",
        *[f"![{p.stem}](plots/{p.name})" for p in plots],
        "",
    ]
    md = out / "summary.md"
    md.write_text("\n".join(text))
    return md
