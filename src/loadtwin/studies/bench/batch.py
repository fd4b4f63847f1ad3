"""Batch estimation throughput on a 1-hour, 1 kHz log, and its peak memory, per estimator.

Each configuration of :data:`loadtwin.studies.bench.estimators.CONFIGS` runs in a **fresh Python
process** (``python -m loadtwin.studies.bench.batch NAME SAMPLES REPEAT STREAM``) so that
``ru_maxrss`` is its own. In that process:

1. the estimator is calibrated on synthetic logs
   (:func:`loadtwin.studies.bench.estimators.calibrated`,
   the estimator's own model: throughput does not depend on the data's realism);
2. the baseline: the same estimator's streaming ``update`` loop on a slice of the same log
   (:func:`stream_cost`, CPU time) [samples/s];
3. the test log is tiled to ``SAMPLES`` samples with continuous time (one array per sensor
   column, no copy into the DataFrame): the log's own in-memory size is the memory baseline;
4. ``estimate(log)`` ``REPEAT`` times (wall and CPU time of each; the best CPU time counts —
   on a shared machine the wall clock also counts the time other processes held the core —
   and the first run is reported too: it pays the first touch of every fresh page);
5. peak RSS (``ru_maxrss``) of the whole process: interpreter and imports, calibration, the
   log and the estimate. ``rss_before_estimate_mb`` is the resident size just before the first
   estimate.

The child prints one JSON line; :func:`bench_batch` collects them.
"""

from __future__ import annotations

import gc
import json
import os
import resource
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pandas as pd

from loadtwin.io.logs import Log
from loadtwin.io.schema import REQUIRED_COLUMNS
from loadtwin.studies.bench.config import Size
from loadtwin.studies.bench.estimators import CONFIGS, calibrated
from loadtwin.studies.bench.stream import sample_rows


def tiled_log(log: Log, n: int) -> Log:
    """``log``'s sensor columns repeated to ``n`` samples, time continuing at the same period."""
    df = log.df
    t = df["t"].to_numpy(float)
    dt = float(np.median(np.diff(t)))
    reps = -(-n // len(df))
    cols: dict[str, np.ndarray] = {"t": t[0] + dt * np.arange(n, dtype=float)}
    for c in REQUIRED_COLUMNS[1:]:
        a = np.tile(df[c].to_numpy(float), reps)
        cols[c] = a if a.size == n else a[:n].copy()
    return Log(df=pd.DataFrame(cols, copy=False), metadata=dict(log.metadata))


def _rss_now_mb() -> float:
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return float("nan")


def _peak_mb() -> float:
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return kb / 1024.0 if sys.platform != "darwin" else kb / 2**20


def stream_cost(est: Any, log: Log, n: int, warmup: int = 1000) -> float:
    """CPU time per sample [µs] of ``est.update`` over ``n`` samples of ``log`` (tiled, sensor
    channels only, as the service passes them), after ``warmup`` samples."""

    rows = sample_rows(tiled_log(log, n + warmup))
    est.reset()
    for r in rows[:warmup]:
        est.update(r)
    c0 = time.process_time()
    for r in rows[warmup:]:
        est.update(r)
    dt = time.process_time() - c0
    est.reset()
    return dt / n * 1e6


def child(name: str, n: int, repeat: int, stream_n: int) -> dict[str, Any]:
    """One configuration in this (fresh) process: module docstring, steps 1-5."""

    rss_imports = _rss_now_mb()
    est, lg = calibrated(name)
    stream_us = stream_cost(est, lg, stream_n)
    log = tiled_log(lg, n)
    del lg
    gc.collect()
    log_mb = float(log.df.memory_usage(index=True, deep=True).sum()) / 2**20
    rss_before = _rss_now_mb()
    walls, cpus, sys_s, faults = [], [], [], []
    valid_fraction = None
    for _ in range(max(1, repeat)):
        gc.collect()
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        w0, c0 = time.perf_counter(), time.process_time()
        out = est.estimate(log)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        sys_s.append(r1.ru_stime - r0.ru_stime)
        faults.append(r1.ru_minflt - r0.ru_minflt)
        if valid_fraction is None:
            if len(out) != n:
                raise RuntimeError(f"{name}: estimate returned {len(out)} rows for {n}")
            valid_fraction = float(out["valid"].to_numpy(bool).mean())
        del out
    best = min(cpus)
    return {
        "name": name,
        "samples": n,
        "repeats": len(walls),
        "wall_s": walls,
        "cpu_s": cpus,
        "sys_s": sys_s,
        "minor_page_faults": faults,
        "samples_per_s": n / best,
        "samples_per_s_wall": n / min(walls),
        "first_run_samples_per_s": n / cpus[0],
        "first_run_samples_per_s_wall": n / walls[0],
        "stream_samples": stream_n,
        "stream_us_per_sample": stream_us,
        "stream_samples_per_s": 1e6 / stream_us,
        "ratio_vs_stream": (n / best) / (1e6 / stream_us),
        "valid_fraction": valid_fraction,
        "log_mb": log_mb,
        "rss_after_imports_mb": rss_imports,
        "rss_before_estimate_mb": rss_before,
        "peak_rss_mb": _peak_mb(),
        "peak_over_log": _peak_mb() / log_mb if log_mb > 0 else None,
    }


def run_child(
    name: str, n: int, repeat: int, stream_n: int, timeout: float = 900.0
) -> dict[str, Any]:
    """:func:`child` in a fresh interpreter; its JSON line parsed."""
    cmd = [
        sys.executable,
        "-m",
        "loadtwin.studies.bench.batch",
        name,
        str(n),
        str(repeat),
        str(stream_n),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        tail = (p.stderr or p.stdout).strip().splitlines()[-5:]
        raise RuntimeError(
            f"batch child {name!r} failed (exit {p.returncode}): " + " | ".join(tail)
        )
    res: dict[str, Any] = json.loads(lines[-1])
    return res


def bench_batch(size: Size, names: list[str] | None = None, progress: Any = None) -> dict[str, Any]:
    """The batch section: every configuration in its own process (module docstring)."""

    per: dict[str, Any] = {}
    for name in names or list(CONFIGS):
        if progress is not None:
            progress(f"batch {name}: {size.batch_samples:,} samples x {size.batch_repeat}")
        per[name] = run_child(
            name, size.batch_samples, size.batch_repeat, size.batch_stream_samples
        )
    return {
        "samples": size.batch_samples,
        "log_hours": size.batch_samples / 3.6e6,
        "per_method": per,
    }


def main(argv: list[str] | None = None) -> int:
    a = sys.argv[1:] if argv is None else argv
    if len(a) != 4:
        print(
            "usage: python -m loadtwin.studies.bench.batch NAME SAMPLES REPEAT STREAM_SAMPLES",
            file=sys.stderr,
        )
        return 2
    res = child(a[0], int(a[1]), int(a[2]), int(a[3]))
    print(json.dumps(res, allow_nan=False), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
