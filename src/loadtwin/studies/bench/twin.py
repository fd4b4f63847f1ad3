"""The twin's real-time factor at a 1 ms step against real time (1×, the paper's Simscape run).

:func:`loadtwin.twin.measure_rtf` on the realistic twin (every effect, ``work-cycle``): best of
the repeats on this process's CPU time (what one core does, whatever else loads the machine),
one run on the wall clock. Where a step goes: MuJoCo's ``mj_step1`` + ``mj_step2`` alone on
the twin's own model and state (as ``python -m loadtwin.studies.bench.rtf``), the rest is the twin's
Python per-step work (hydraulics, sensors, ground truth with the companion ``mj_inverse``, the
log row).
"""

from __future__ import annotations

import time
from typing import Any

from loadtwin.studies.bench.config import Size
from loadtwin.twin import Twin, measure_rtf

SCENARIO = "work-cycle"
BASELINE_RTF = 1.0


def mujoco_step_us(duration_s: float, scenario: str = SCENARIO) -> float:
    """CPU time per ``mj_step1`` + ``mj_step2`` [µs] on the twin's model, mid-scenario."""
    import mujoco

    tw = Twin("reference", scenario, seed=0)
    it = tw.samples(duration_s)
    for _ in range(int(0.5 * duration_s / tw.dt)):
        next(it)
    m, d = tw.model, tw.data
    n = max(100, int(0.5 * duration_s / tw.dt))
    t0 = time.process_time()
    for _ in range(n):
        mujoco.mj_step1(m, d)
        mujoco.mj_step2(m, d)
    return (time.process_time() - t0) / n * 1e6


def bench_twin(size: Size) -> dict[str, Any]:
    """The twin section (module docstring)."""

    d = size.twin_duration_s
    cpu = [measure_rtf(d, SCENARIO, clock="cpu") for _ in range(max(1, size.twin_repeat))]
    wall = measure_rtf(d, SCENARIO, clock="wall")
    best = max(cpu)
    step_us = 1e6 * 1e-3 / best
    mj = mujoco_step_us(min(d, 4.0))
    return {
        "scenario": SCENARIO,
        "dt_s": 1e-3,
        "duration_s": d,
        "rtf_cpu_runs": cpu,
        "rtf_cpu": best,
        "rtf_wall": wall,
        "baseline_rtf": BASELINE_RTF,
        "ratio": best / BASELINE_RTF,
        "step_us": step_us,
        "mujoco_step_us": mj,
        "python_step_us": max(step_us - mj, 0.0),
    }
