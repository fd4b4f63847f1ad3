"""The service's latency from a packet's send to its published result, and its CPU share.

Measured in a fresh Python process
(``python -m loadtwin.studies.bench.latency CAL.json MACHINE S S0``), as ``loadtwin serve``
runs: the service's own heap, not the benchmark's.

:func:`loadtwin.studies.bench.roundtrip.measure_latency` at 1 kHz on 127.0.0.1 with the real service
(:class:`~loadtwin.realtime.service.Service` around
:class:`~loadtwin.realtime.pipeline.AssessmentPipeline` and the ``dynamic`` calibration file),
then the same with :class:`TransportPipeline` (no physics): the baseline
is the transport itself (encode, two UDP hops, decode, result encoding, the load generator and
receiver threads), so ``p99_ratio`` is what the pipeline adds.

``measure_latency`` sends its own samples (``plausible_samples``: every channel jittered on
every packet, the attitude too), so the stability helper's polygon cache misses on every packet:
the pipeline's worst case (twin data changes attitude at the IMU rate, 100 Hz).
``stability_evaluated_fraction`` counts the results with a finite margin (the rest are
``unknown``: estimator not yet valid, no payload).

Diagnostics of the tail: the 1-minute load average at the start, the cyclic GC's collections
and longest pause during the run, and the process's involuntary context switches (preempted by
other processes: on a shared 2-core machine the p99 follows the machine's load, not the code).

``cpu_share`` is the whole process's CPU time over the wall time (service, sender and receiver
threads; 1.0 = one core).
"""

from __future__ import annotations

import gc
import json
import math
import os
import resource
import subprocess
import sys
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from loadtwin.estimation import load_calibration
from loadtwin.machine import load_machine
from loadtwin.realtime.pipeline import AssessmentPipeline
from loadtwin.realtime.service import PipelineResult, Service
from loadtwin.studies.bench.config import Size
from loadtwin.studies.bench.fixtures import Fixtures
from loadtwin.studies.bench.report import jsonable
from loadtwin.studies.bench.roundtrip import LatencyStats, measure_latency

RATE_HZ = 1000.0


class _Counting:
    """A pipeline wrapper counting the results with stability numbers."""

    def __init__(self, inner: AssessmentPipeline) -> None:
        self.inner = inner
        self.calls = 0
        self.evaluated = 0

    def process(self, sample: Mapping[str, float]) -> PipelineResult:
        r = self.inner.process(sample)
        self.calls += 1
        if math.isfinite(r.min_margin):
            self.evaluated += 1
        return r


_POLYGON = np.array([(2.5, 0.9), (2.5, -0.9), (0.0, -0.9), (0.0, 0.9)])  # [m]


class TransportPipeline:
    """The baseline's pipeline: a result of the same shape as the real one, made from the
    sample's readings without any physics (so the baseline is the transport and the result
    encoding)."""

    def process(self, sample: Mapping[str, float]) -> PipelineResult:
        """A result echoing ``sample`` (``payload_mass = p_arm_cap / 1e4``, margins fixed)."""
        mass = sample["p_arm_cap"] / 1e4
        return PipelineResult(
            payload_mass=mass,
            payload_mvrms=mass,
            payload_sigma=10.0,
            valid=True,
            min_margin=0.5,
            allowable_kg=1000.0,
            cog=np.array([1.0, 0.0, 1.2]),
            status="ok",
            margins={"front": 0.5, "left": 0.8, "right": 0.8},
            arm_angle=sample["arm_angle"],
            implement_angle=sample["implement_angle"],
            pitch=sample["pitch"],
            roll=sample["roll"],
            axle_roll=sample["axle_roll"],
            support_polygon=_POLYGON,
        )


def _stats(st: LatencyStats) -> dict[str, Any]:
    return {
        "p50_ms": st.p50_ms,
        "p99_ms": st.p99_ms,
        "max_ms": st.max_ms,
        "sent": st.sent,
        "received": st.received,
        "cpu_share": st.cpu_share,
    }


def measure(
    calibration: str, machine_name: str, latency_s: float, dummy_s: float
) -> dict[str, Any]:
    """Both runs in this process (:func:`bench_latency` calls it in a fresh one)."""
    machine = load_machine(machine_name)
    made: list[_Counting] = []

    def real() -> Service:
        p = _Counting(AssessmentPipeline(machine, load_calibration(calibration, machine)))
        made.append(p)
        return Service(p)

    pauses: list[tuple[int, float]] = []
    t_gc = [0.0]

    def on_gc(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            t_gc[0] = time.perf_counter()
        else:
            pauses.append((int(info.get("generation", -1)), time.perf_counter() - t_gc[0]))

    gc.collect()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    gc.callbacks.append(on_gc)
    try:
        st = measure_latency(real, rate_hz=RATE_HZ, duration_s=latency_s)
    finally:
        gc.callbacks.remove(on_gc)
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    dummy = measure_latency(
        lambda: Service(TransportPipeline()), rate_hz=RATE_HZ, duration_s=dummy_s
    )
    calls = sum(p.calls for p in made)
    out = _stats(st)
    out.update(
        {
            "rate_hz": RATE_HZ,
            "duration_s": latency_s,
            "process": "fresh Python process (python -m loadtwin.studies.bench.latency)",
            "samples": "measure_latency's plausible_samples (attitude jittered on every packet)",
            "load_average_1min": load,
            "gc_collections": len(pauses),
            "gc_gen2_collections": sum(1 for g, _ in pauses if g == 2),
            "gc_max_pause_ms": max(p for _, p in pauses) * 1e3 if pauses else 0.0,
            "involuntary_context_switches": ru1.ru_nivcsw - ru0.ru_nivcsw,
            "voluntary_context_switches": ru1.ru_nvcsw - ru0.ru_nvcsw,
            "stability_evaluated_fraction": (sum(p.evaluated for p in made) / calls)
            if calls
            else None,
            "baseline": "transport only: Service(TransportPipeline()), same rate",
            "baseline_stats": _stats(dummy),
            "p50_ratio": st.p50_ms / dummy.p50_ms if dummy.p50_ms > 0 else None,
            "p99_ratio": st.p99_ms / dummy.p99_ms if dummy.p99_ms > 0 else None,
            "cpu_share_ratio": st.cpu_share / dummy.cpu_share if dummy.cpu_share > 0 else None,
        }
    )
    return out


def bench_latency(fx: Fixtures, size: Size, timeout: float = 300.0) -> dict[str, Any]:
    """The latency section in a fresh process (as ``loadtwin serve`` runs: the service alone,
    not the benchmark's heap)."""
    cal = fx.calibration_file("dynamic")
    cmd = [
        sys.executable,
        "-m",
        "loadtwin.studies.bench.latency",
        str(cal),
        str(fx.machine),
        repr(size.latency_s),
        repr(size.latency_dummy_s),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        tail = (p.stderr or p.stdout).strip().splitlines()[-5:]
        raise RuntimeError(f"latency child failed (exit {p.returncode}): " + " | ".join(tail))
    res: dict[str, Any] = json.loads(lines[-1])
    return res


def main(argv: list[str] | None = None) -> int:
    a = sys.argv[1:] if argv is None else argv
    if len(a) != 4:
        print(
            "usage: python -m loadtwin.studies.bench.latency CAL.json MACHINE SECONDS "
            "DUMMY_SECONDS",
            file=sys.stderr,
        )
        return 2
    res = measure(a[0], a[1], float(a[2]), float(a[3]))
    print(json.dumps(jsonable(res), allow_nan=False), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
