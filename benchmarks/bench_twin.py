"""Real-time factor of the twin at a 1 ms step on one core.

    python benchmarks/bench_twin.py [--duration S] [--repeat N] [--scenario NAME]

Prints the real-time factor (simulated seconds per wall-clock second; 1x is real time, the
paper's Simscape model ran at 1x, our goal is >= 50x) of the realistic twin (every effect on:
MuJoCo multibody, hydraulics, sensors, ground truth incl. the companion mj_inverse, log rows),
best of N repeats on CPU time (the machine is shared; wall-clock figures are printed too),
and where the time goes: MuJoCo's mj_step alone
and the Python per-step work. The same measurement is `loadtwin.twin.measure_rtf(duration_s)`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time

import mujoco


def _mujoco_only(duration: float, scenario: str) -> float:
    """Wall time per step [s] of mj_step1 + mj_step2 alone, on the twin's own model and state."""
    from loadtwin.twin import Twin

    tw = Twin("reference", scenario, seed=0)
    it = tw.samples(duration)
    for _ in range(int(0.5 * duration / tw.dt)):
        next(it)
    m, d = tw.model, tw.data
    n = int(0.2 * duration / tw.dt)
    t0 = time.process_time()
    for _ in range(n):
        mujoco.mj_step1(m, d)
        mujoco.mj_step2(m, d)
    return (time.process_time() - t0) / n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per repeat")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenario", default="work-cycle")
    a = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    from loadtwin.twin import measure_rtf

    rtfs = [measure_rtf(a.duration, a.scenario) for _ in range(a.repeat)]
    walls = [measure_rtf(a.duration, a.scenario, clock="wall") for _ in range(a.repeat)]
    best = max(rtfs)
    step = _mujoco_only(a.duration, a.scenario)
    per_step = 1e-3 / best
    print(f"scenario {a.scenario}, {a.duration:g} s simulated x {a.repeat}, dt = 1 ms, one core")
    print(
        f"real-time factor: {best:.1f}x on CPU time (runs: {', '.join(f'{r:.1f}' for r in rtfs)}) "
        f"against the real-time baseline 1x (goal >= 50x: {'met' if best >= 50 else 'NOT met'})"
    )
    print(
        f"wall-clock real-time factor: {max(walls):.1f}x "
        f"(runs: {', '.join(f'{r:.1f}' for r in walls)}; "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
    )
    print(
        f"per step: {per_step * 1e6:.1f} us total, of which MuJoCo mj_step {step * 1e6:.1f} us "
        f"(MuJoCo alone would run at {1e-3 / step:.0f}x), Python (hydraulics, sensors, truth, "
        f"companion mj_inverse, log) {max(per_step - step, 0) * 1e6:.1f} us"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
