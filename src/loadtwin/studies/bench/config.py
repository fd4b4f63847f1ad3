"""How much each section of ``loadtwin bench`` measures: ``full``, ``quick`` and ``smoke``.

``full`` is the benchmark (2-3 minutes on a shared 2-core machine, warm log cache); ``quick``
keeps the 1-hour batch log but repeats less and uses the shorter reproduction logs (about one
minute);
``smoke`` is for the tests: every section runs through the same code on tiny inputs, so the
JSON is complete but its figures mean little.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

ONE_HOUR = 3_600_000
"""Samples of a 1-hour log at 1 kHz."""


@dataclass(frozen=True)
class Size:
    """The amounts of one benchmark size.

    Attributes:
        name: ``full``, ``quick`` or ``smoke``.
        twin_duration_s: Simulated seconds per real-time-factor run. twin_repeat: Runs (best).
        batch_samples: Samples of the batch log (tiled, continuous time).
        batch_repeat: Batch runs per method (best; the first run is reported too).
        batch_stream_samples: Samples of the same estimator's ``update`` loop (the baseline).
        stream_samples: Samples of the pipeline run (None: the whole test log).
        stream_repeat: Pipeline runs (best).
        baseline_samples: Samples of the NumPy baseline pipeline (it is slow).
        latency_s: Sending time of the latency run [s]; latency_dummy_s: of the transport-only
            baseline run with the dummy pipeline.
        cal_duration_s, test_duration_s: Twin reproduction logs, ``calibration`` and
            ``tuerlinckx2025`` scenarios (None: the scenario's own, 60 s).
        lift_duration_s: ``yung2016`` logs (None: the scenario's own).
        lift_phase: The lift the lift methods calibrate on (Yung et al.: high speed, mid angle).
        startup_runs: Runs of each command of the start-up section (median).
        capacity_rates_hz: Packet rates of the capacity ladder [Hz]; capacity_s: sending
            time per rate [s].
    """

    name: str
    twin_duration_s: float
    twin_repeat: int
    batch_samples: int
    batch_repeat: int
    batch_stream_samples: int
    stream_samples: int | None
    stream_repeat: int
    baseline_samples: int
    latency_s: float
    latency_dummy_s: float
    cal_duration_s: float | None
    test_duration_s: float | None
    lift_duration_s: float | None
    lift_phase: str
    startup_runs: int
    capacity_rates_hz: tuple[float, ...]
    capacity_s: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


YUNG_PHASE = "high-speed mid-angle: lift"
YUNG_FIRST_PHASE = "low-speed max-angle: lift"

SIZES: dict[str, Size] = {
    "full": Size(
        name="full",
        twin_duration_s=60.0,
        twin_repeat=3,
        batch_samples=ONE_HOUR,
        batch_repeat=3,
        batch_stream_samples=20_000,
        stream_samples=None,
        stream_repeat=3,
        baseline_samples=20_000,
        latency_s=10.0,
        latency_dummy_s=5.0,
        cal_duration_s=None,
        test_duration_s=None,
        lift_duration_s=None,
        lift_phase=YUNG_PHASE,
        startup_runs=9,
        capacity_rates_hz=(1000.0, 1500.0, 2000.0, 3000.0, 4000.0, 6000.0, 8000.0),
        capacity_s=6.0,
    ),
    "quick": Size(
        name="quick",
        twin_duration_s=5.0,
        twin_repeat=2,
        batch_samples=ONE_HOUR,
        batch_repeat=2,
        batch_stream_samples=5_000,
        stream_samples=None,
        stream_repeat=1,
        baseline_samples=5_000,
        latency_s=3.0,
        latency_dummy_s=2.0,
        cal_duration_s=30.0,
        test_duration_s=34.0,
        lift_duration_s=None,
        lift_phase=YUNG_PHASE,
        startup_runs=5,
        capacity_rates_hz=(1000.0, 1500.0, 2000.0, 3000.0, 4000.0),
        capacity_s=3.0,
    ),
    "smoke": Size(
        name="smoke",
        twin_duration_s=0.5,
        twin_repeat=1,
        batch_samples=30_000,
        batch_repeat=1,
        batch_stream_samples=1_000,
        stream_samples=3_000,
        stream_repeat=1,
        baseline_samples=2_500,
        latency_s=0.5,
        latency_dummy_s=0.3,
        cal_duration_s=12.0,
        test_duration_s=12.0,
        lift_duration_s=18.0,
        lift_phase=YUNG_FIRST_PHASE,
        startup_runs=1,
        capacity_rates_hz=(500.0,),
        capacity_s=0.5,
    ),
}
