"""Real-time factor of the twin at a 1 ms step on one core.

    python -m loadtwin.studies.bench.rtf [--duration S] [--repeat N] [--scenario NAME]
                                    [--baseline GITREF]

Prints the real-time factor (simulated seconds per second; 1x is real time, the paper's
Simscape model ran at 1x, our goal is >= 50x) of the realistic twin (every effect on: MuJoCo
multibody, hydraulics, sensors, ground truth incl. the companion mj_inverse, log rows), best of
N repeats on CPU time (the machine is shared; wall-clock figures are printed too), for the
streaming path (``Twin.samples``, what ``measure_rtf`` and the demo use) and for ``Twin.run``;
then where the time goes per step: MuJoCo's mj_step1 + mj_step2 alone on the twin's own model and
state, the rest of the physics loop (hydraulics, recording the raw state), and the log rows made
from the record (sensor models, truth channels, the batched companion mj_inverse).

``--baseline GITREF`` (e.g. ``HEAD``) also measures the twin package as it is in that commit
(extracted with ``git show`` into a temporary directory, imported under another name), in the
same process, repeats interleaved with the current code's: a before/after in one run.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import importlib
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import mujoco

import loadtwin.twin as cur
from loadtwin.twin import Twin
from loadtwin.twin.simulate import STREAM_BLOCK

ROOT = Path(__file__).resolve().parents[4]  # the source tree (for --baseline GITREF)


def _baseline(ref: str) -> ModuleType:
    """The twin package at git ``ref``, importable as ``_twin_baseline``."""
    files = subprocess.run(
        ["git", "ls-tree", "-r", "--name-only", ref, "src/loadtwin/twin"],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    tmp = Path(tempfile.mkdtemp(prefix="twin-baseline-"))
    for f in files:
        data = subprocess.run(
            ["git", "show", f"{ref}:{f}"], cwd=ROOT, check=True, capture_output=True
        ).stdout
        rel = Path(f).relative_to("src/loadtwin/twin")
        out = tmp / "_twin_baseline" / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.suffix == ".py":
            text = data.decode("utf-8")
            text = re.sub(r"\bloadtwin\.twin\b", "_twin_baseline", text)
            out.write_text(text, encoding="utf-8")
        else:
            out.write_bytes(data)
    sys.path.insert(0, str(tmp))
    pkg = importlib.import_module("_twin_baseline")
    # its log has the columns of its own time: the schema's truth list may have grown since
    sim = importlib.import_module("_twin_baseline.simulate")
    row = next(iter(pkg.Twin("reference", "hold").samples(0.001)))
    sim.COLUMNS = sim.COLUMNS[: len(row)]  # type: ignore[attr-defined]
    return pkg


def _rtf_run(pkg: ModuleType, duration: float, scenario: str) -> float:
    """CPU real-time factor of ``Twin.run`` (no callback), settling excluded."""
    tw = pkg.Twin("reference", scenario, seed=0)
    tw.start()
    t0 = time.process_time()
    res = tw.run(duration)
    cpu = time.process_time() - t0
    return len(res.df) * tw.dt / cpu


def _breakdown(duration: float, scenario: str) -> tuple[float, float, float]:
    """Per step [s]: MuJoCo alone, the physics loop, the log rows (current code)."""

    def fresh() -> Twin:
        tw = Twin("reference", scenario, seed=0)
        tw.start()
        for _ in tw.samples(0.3 * duration):
            pass
        return tw

    a, b = fresh(), fresh()
    n = max(int(0.2 * duration / a.dt) // STREAM_BLOCK, 1) * STREAM_BLOCK
    d0 = copy.copy(a.data)
    m = a.model
    best = [1e9, 1e9, 1e9]
    for _ in range(3):
        d = copy.copy(d0)
        t0 = time.process_time()
        for _ in range(n):
            mujoco.mj_step1(m, d)
            mujoco.mj_step2(m, d)
        best[0] = min(best[0], (time.process_time() - t0) / n)
        t0 = time.process_time()
        for _ in range(n // STREAM_BLOCK):
            a.stepper.simulate(STREAM_BLOCK, a.controller)
        best[1] = min(best[1], (time.process_time() - t0) / n)
        t0 = time.process_time()
        sb = b.stepper
        for _ in range(n // STREAM_BLOCK):
            k0 = sb.k_next
            done, fail = sb.simulate(STREAM_BLOCK, b.controller)
            b.truth.rows(k0, done, fail, sb.record, sb.payload_events)
        best[2] = min(best[2], (time.process_time() - t0) / n)
    return best[0], best[1], best[2] - best[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per repeat")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenario", default="work-cycle")
    ap.add_argument("--baseline", metavar="GITREF", help="also measure the twin at this commit")
    a = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core

    pkgs: dict[str, ModuleType] = {"current": cur}
    if a.baseline:
        pkgs[f"baseline {a.baseline}"] = _baseline(a.baseline)
    cpu: dict[str, list[float]] = {k: [] for k in pkgs}
    wall: dict[str, list[float]] = {k: [] for k in pkgs}
    run: dict[str, list[float]] = {k: [] for k in pkgs}
    for _ in range(a.repeat):  # interleaved: the machine's load changes over time
        for k, p in pkgs.items():
            cpu[k].append(p.measure_rtf(a.duration, a.scenario))
            wall[k].append(p.measure_rtf(a.duration, a.scenario, clock="wall"))
            run[k].append(_rtf_run(p, a.duration, a.scenario))
    print(f"scenario {a.scenario}, {a.duration:g} s simulated x {a.repeat}, dt = 1 ms, one core")
    for k in pkgs:
        best = max(cpu[k])
        print(
            f"{k:>22}: real-time factor {best:.1f}x on CPU time, streaming samples() "
            f"(runs: {', '.join(f'{r:.1f}' for r in cpu[k])}); run(): {max(run[k]):.1f}x; "
            f"wall clock {max(wall[k]):.1f}x; against the real-time baseline 1x "
            f"(goal >= 50x: {'met' if best >= 50 else 'NOT met'})"
        )
    if a.baseline:
        k0 = f"baseline {a.baseline}"
        print(
            f"{'speed-up':>22}: {max(cpu['current']) / max(cpu[k0]):.2f}x (samples), "
            f"{max(run['current']) / max(run[k0]):.2f}x (run)"
        )
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    t_mj, t_loop, t_rows = _breakdown(a.duration, a.scenario)
    total = t_loop + t_rows
    print(
        f"per step (current, blocks of 100): {total * 1e6:.1f} us = MuJoCo mj_step "
        f"{t_mj * 1e6:.1f} us (alone it would run at {1e-3 / t_mj:.0f}x) + physics loop in "
        f"Python (hydraulics, recording) {(t_loop - t_mj) * 1e6:.1f} us + log rows (sensors, "
        f"truth, batched companion mj_inverse) {t_rows * 1e6:.1f} us"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
