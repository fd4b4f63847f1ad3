"""Runs the sections of ``loadtwin bench`` and assembles the JSON document."""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import loadtwin
from loadtwin.studies.bench.accuracy import bench_accuracy
from loadtwin.studies.bench.batch import bench_batch
from loadtwin.studies.bench.capacity import bench_capacity
from loadtwin.studies.bench.config import ONE_HOUR, SIZES, Size
from loadtwin.studies.bench.fixtures import Fixtures
from loadtwin.studies.bench.latency import bench_latency
from loadtwin.studies.bench.machine import describe_machine
from loadtwin.studies.bench.startup import bench_startup
from loadtwin.studies.bench.stream import bench_stream
from loadtwin.studies.bench.twin import bench_twin

SECTIONS = ("startup", "setup", "twin", "batch", "stream", "latency", "capacity", "accuracy")
"""Sections in run order (``setup``: twin logs and calibrations, used by the last three)."""

SCHEMA = "loadtwin-bench/1"

GOALS = {
    "twin_rtf": (">=", 50.0, "≥ 50×"),
    "batch_dynamic": (">=", 2.0e6, "≥ 2 M samples/s"),
    "stream": ("<=", 20.0, "≤ 20 µs/sample"),
    "latency_p99": ("<=", 5.0, "p99 ≤ 5 ms"),
    "capacity": (">=", 3000.0, "≥ 3 kHz (display and recorder on, no lag)"),
    "peak_rss": ("<", 2048.0, "< 2 GB"),
    "startup_help": ("<=", 0.5, "≤ 0.5 s"),
    "startup_version": ("<=", 0.5, "≤ 0.5 s"),
    "startup_machine_check": ("<=", 1.0, "≤ 1 s"),
}
"""Goals (not assertions): key → (comparison, value, text)."""


def _goal(key: str, value: float | None, applicable: bool = True) -> dict[str, Any]:
    op, target, text = GOALS[key]
    g: dict[str, Any] = {"goal": target, "op": op, "text": text, "value": value}
    if value is None or not applicable:
        g.update(met=None, ratio_to_goal=None, miss=None)
        return g
    if op == ">=":
        met, ratio = value >= target, value / target
        miss = None if met else f"{ratio:.2f} of the goal, {target / value:.2f}× short"
    else:
        met = value < target if op == "<" else value <= target
        ratio = value / target
        miss = None if met else f"{ratio:.2f}× the goal"
    g.update(met=bool(met), ratio_to_goal=ratio, miss=miss)
    return g


def assemble(
    sections: dict[str, Any],
    size: Size,
    machine: dict[str, Any],
    wall: dict[str, float],
    errors: dict[str, str],
    created: str,
) -> dict[str, Any]:
    """The JSON document: headline keys, baselines, ratios, goals, and every section's detail."""
    tw = sections.get("twin") or {}
    ba = (sections.get("batch") or {}).get("per_method") or {}
    st = sections.get("stream") or {}
    la = sections.get("latency") or {}
    ca = sections.get("capacity") or {}
    ac = sections.get("accuracy") or {}
    su = (sections.get("startup") or {}).get("commands") or {}
    peak = {k: v["peak_rss_mb"] for k, v in ba.items()}
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "created": created,
        "loadtwin_version": loadtwin.__version__,
        "size": size.name,
        "quick": size.name != "full",
        "machine": machine,
        "twin_rtf": tw.get("rtf_cpu"),
        "batch_samples_per_s": {k: v["samples_per_s"] for k, v in ba.items()},
        "peak_rss_mb": peak,
        "peak_rss_mb_max": max(peak.values()) if peak else None,
        "stream_us_per_sample": st.get("us_per_sample"),
        "stream_baseline_us_per_sample": st.get("baseline_us_per_sample"),
        "latency_p50_ms": la.get("p50_ms"),
        "latency_p99_ms": la.get("p99_ms"),
        "cpu_share": la.get("cpu_share"),
        "capacity_hz": ca.get("capacity_hz"),
        "startup_s": {k: v["median_s"] for k, v in su.items()},
        "accuracy": {
            k: {"E_percent": v["E_percent"], "E_mvrms_percent": v["E_mvrms_percent"]}
            for k, v in ac.items()
        },
        "baselines": {
            "twin_rtf": tw.get("baseline_rtf"),
            "batch_stream_samples_per_s": {k: v["stream_samples_per_s"] for k, v in ba.items()},
            "log_mb": {k: v["log_mb"] for k, v in ba.items()},
            "stream_baseline_us_per_sample": st.get("baseline_us_per_sample"),
            "latency_transport_p50_ms": (la.get("baseline_stats") or {}).get("p50_ms"),
            "latency_transport_p99_ms": (la.get("baseline_stats") or {}).get("p99_ms"),
            "cpu_share_transport": (la.get("baseline_stats") or {}).get("cpu_share"),
            "capacity_transport_hz": ca.get("baseline_capacity_hz"),
            "startup_python_s": (sections.get("startup") or {}).get("baseline_s"),
            "accuracy_reference": {k: v["reference"] for k, v in ac.items() if v.get("reference")},
        },
        "ratios": {
            "twin_rtf_vs_real_time": tw.get("ratio"),
            "batch_vs_stream": {k: v["ratio_vs_stream"] for k, v in ba.items()},
            "peak_rss_over_log": {k: v["peak_over_log"] for k, v in ba.items()},
            "stream_speedup_vs_baseline": st.get("speedup_vs_baseline"),
            "latency_p99_vs_transport": la.get("p99_ratio"),
            "cpu_share_vs_transport": la.get("cpu_share_ratio"),
            "capacity_vs_transport": ca.get("capacity_vs_transport"),
            "startup_vs_python": {k: v["ratio_vs_baseline"] for k, v in su.items()},
        },
        "goals": {
            "twin_rtf": _goal("twin_rtf", tw.get("rtf_cpu")),
            "batch_dynamic": _goal(
                "batch_dynamic",
                (ba.get("dynamic") or {}).get("samples_per_s"),
                size.batch_samples >= ONE_HOUR,
            ),
            "stream": _goal("stream", st.get("us_per_sample")),
            "latency_p99": _goal("latency_p99", la.get("p99_ms")),
            "capacity": _goal("capacity", ca.get("capacity_hz"), size.name != "smoke"),
            "peak_rss": _goal(
                "peak_rss", max(peak.values()) if peak else None, size.batch_samples >= ONE_HOUR
            ),
            **{
                f"startup_{k}": _goal(f"startup_{k}", (su.get(k) or {}).get("median_s"))
                for k in ("help", "version", "machine_check")
            },
        },
        "settings": size.as_dict(),
        "wall_time_s": wall,
        "errors": errors,
        "sections": {k: v for k, v in sections.items() if k != "setup"},
        "setup": sections.get("setup"),
    }
    return doc


def run_bench(
    size: str | Size = "full",
    *,
    sections: Sequence[str] | None = None,
    cache: str | Path | None = None,
    seed: int = 0,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the benchmark and return its JSON document (see ``docs/performance.md``).

    Args:
        size: ``"full"``, ``"quick"``, ``"smoke"`` or a
            :class:`~loadtwin.studies.bench.config.Size`.
        sections: Subset of :data:`SECTIONS` (``setup`` is added when a later one needs it).
        cache: Folder of the cached twin logs (default: the reproductions' cache).
        seed: Seed of the twin runs.
        log: Progress lines (default: stderr).
    """

    sz = SIZES[size] if isinstance(size, str) else size
    say = log if log is not None else (lambda s: print(s, file=sys.stderr, flush=True))
    want = list(sections if sections else SECTIONS)
    unknown = [s for s in want if s not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; choose from {', '.join(SECTIONS)}")
    if any(s in want for s in ("stream", "latency", "capacity", "accuracy")) and (
        "setup" not in want
    ):
        want.insert(0, "setup")
    want = [s for s in SECTIONS if s in want]
    machine = describe_machine()
    created = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    fx = Fixtures(sz, cache=cache, seed=seed, verbose=True)

    def setup() -> dict[str, Any]:
        generated = fx.prefetch()
        fx.calibration_file("dynamic")
        return {"log_source": fx.log_source, "simulated": generated, "seed": seed}

    steps: dict[str, Callable[[], Any]] = {
        "startup": lambda: bench_startup(sz),
        "setup": setup,
        "twin": lambda: bench_twin(sz),
        "batch": lambda: bench_batch(sz, progress=say),
        "stream": lambda: bench_stream(fx, sz),
        "latency": lambda: bench_latency(fx, sz),
        "capacity": lambda: bench_capacity(fx, sz),
        "accuracy": lambda: bench_accuracy(fx),
    }
    results: dict[str, Any] = {}
    wall: dict[str, float] = {}
    errors: dict[str, str] = {}
    t_all = time.perf_counter()
    say(f"loadtwin bench ({sz.name}): sections {', '.join(want)}")
    try:
        for name in want:
            if (
                name != "setup"
                and "setup" in errors
                and name
                in (
                    "stream",
                    "latency",
                    "capacity",
                    "accuracy",
                )
            ):
                errors[name] = "skipped: setup failed"
                continue
            t0 = time.perf_counter()
            say(f"[{name}] ...")
            try:
                results[name] = steps[name]()
            except Exception as exc:  # a failed section is reported, the others still run
                errors[name] = f"{type(exc).__name__}: {exc}"
                say(traceback.format_exc())
            wall[name] = time.perf_counter() - t0
            say(f"[{name}] {'FAILED' if name in errors else 'done'} in {wall[name]:.1f} s")
    finally:
        fx.close()
    wall["total"] = time.perf_counter() - t_all
    say(f"loadtwin bench ({sz.name}): total {wall['total']:.1f} s")
    return assemble(results, sz, machine, wall, errors, created)
