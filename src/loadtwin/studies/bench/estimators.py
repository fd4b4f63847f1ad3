"""Throughput of the estimators: batch [samples/s] and streaming [µs/sample] per method.

:func:`bench_estimators` is what ``python -m loadtwin.studies.bench.estimators [--batch N]
[--stream N] [--json] [NAME ...]`` prints (names: interpolation, static, dynamic,
dynamic+options, dynamic+median) and what ``loadtwin bench`` calls. Logs are synthetic
(:mod:`~loadtwin.estimation.synthetic`, 1 kHz), tiled to the asked length; each method is
calibrated once outside the timing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd

from loadtwin.estimation import make_estimator
from loadtwin.estimation.base import PayloadEstimator
from loadtwin.estimation.synthetic import synthetic_log
from loadtwin.io.logs import Log

CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "interpolation": ("interpolation", {}),
    "static": ("static", {}),
    "dynamic": ("dynamic", {}),
    "dynamic+options": (
        "dynamic",
        {
            "damping": "ls",
            "friction": "full",
            "latency": "machine",
            "payload_point": "estimate",
            "accel_gate": 1.0,
        },
    ),
    "dynamic+median": ("dynamic", {"median": True}),
}
"""Benchmark name → (method, settings)."""


@dataclass(frozen=True)
class BenchResult:
    """One row: batch throughput [samples/s] and streaming cost [µs/sample]."""

    name: str
    batch_samples_per_s: float
    stream_us_per_sample: float
    batch_samples: int
    stream_samples: int


def _tile(log: Log, n: int) -> pd.DataFrame:
    df = log.df
    reps = int(np.ceil(n / len(df)))
    dt = float(df["t"].iloc[1] - df["t"].iloc[0])
    parts = []
    for k in range(reps):
        p = df.copy()
        p["t"] = p["t"] + k * len(df) * dt
        parts.append(p)
    return pd.concat(parts, ignore_index=True).iloc[:n]


def calibrated(name: str, rate: float = 1000.0) -> tuple[PayloadEstimator, Log]:
    """A calibrated estimator of benchmark ``name`` and a test log for it."""
    method, settings = CONFIGS[name]
    est = make_estimator(method, **settings)
    if method == "dynamic":
        est.calibrate(synthetic_log(payload=0.0, seed=1, duration=60.0, rate=rate), 0.0)
        test = synthetic_log(payload=475.0, seed=2, duration=60.0, rate=rate)
    else:
        lift: dict[str, Any] = {"motion": "lifts", "duration": 60.0, "rate": rate}
        lo = synthetic_log(payload=0.0, seed=1, **lift)
        hi = synthetic_log(payload=1016.0, seed=2, **lift)
        if method == "interpolation":
            est.calibrate([lo, hi], [0.0, 1016.0])
        else:
            est.calibrate(hi, 1016.0)
        test = synthetic_log(payload=392.0, seed=3, **lift)
    return est, test


def bench_batch(est: PayloadEstimator, log: Log, n: int = 1_000_000, repeat: int = 3) -> float:
    """Best-of-``repeat`` batch throughput on ``n`` samples [samples/s]."""
    df = _tile(log, n)
    sensors = Log(df=df[[c for c in df.columns if not c.startswith("true_")]])
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        est.estimate(sensors)
        best = min(best, time.perf_counter() - t0)
    return n / best


def bench_stream(est: PayloadEstimator, log: Log, n: int = 20_000) -> float:
    """Streaming cost per sample over ``n`` samples, after a warm-up [µs/sample]."""
    rows = _tile(log, n + 1000).to_dict("records")
    est.reset()
    for r in rows[:1000]:
        est.update(r)
    t0 = time.perf_counter()
    for r in rows[1000:]:
        est.update(r)
    return (time.perf_counter() - t0) / n * 1e6


def bench_estimators(
    names: Sequence[str] | None = None, batch_samples: int = 1_000_000, stream_samples: int = 20_000
) -> list[BenchResult]:
    """Benchmark every (or the named) configuration."""
    out = []
    for name in names or list(CONFIGS):
        est, log = calibrated(name)
        out.append(
            BenchResult(
                name,
                bench_batch(est, log, batch_samples),
                bench_stream(est, log, stream_samples),
                batch_samples,
                stream_samples,
            )
        )
    return out


def format_results(rows: Sequence[BenchResult]) -> str:
    """A Markdown table of the results."""
    lines = ["| estimator | batch [samples/s] | streaming [µs/sample] |", "| --- | --- | --- |"]
    lines += [
        f"| {r.name} | {r.batch_samples_per_s:,.0f} | {r.stream_us_per_sample:.1f} |" for r in rows
    ]
    return "\n".join(lines)


def as_dicts(rows: Sequence[BenchResult]) -> list[dict[str, Any]]:
    """The results as plain dicts (JSON-ready)."""
    return [asdict(r) for r in rows]


def main(argv: list[str] | None = None) -> int:
    """``python -m loadtwin.studies.bench.estimators``: print the table (or JSON)."""
    p = argparse.ArgumentParser(
        prog="python -m loadtwin.studies.bench.estimators", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("names", nargs="*", choices=[*CONFIGS, []], metavar="NAME")
    p.add_argument("--batch", type=int, default=1_000_000, help="samples of the batch run")
    p.add_argument("--stream", type=int, default=20_000, help="samples of the streaming run")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    rows = bench_estimators(a.names or None, a.batch, a.stream)
    print(json.dumps(as_dicts(rows)) if a.json else format_results(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
