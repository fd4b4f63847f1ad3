"""Stand-ins for the tests of the real-time glue (no physics).

:class:`DummyPipeline` satisfies :class:`~loadtwin.realtime.service.Pipeline` with cheap,
deterministic numbers derived from the sample, so a service can run end to end before the
real estimators exist. ``plausible_samples`` (in-range, noisy sensor samples) is the latency benchmark's
(:mod:`loadtwin.studies.bench.roundtrip`), re-exported here.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from loadtwin.realtime.service import PipelineResult
from loadtwin.studies.bench.roundtrip import plausible_samples

__all__ = ["DummyPipeline", "plausible_samples"]

_POLYGON = np.array([(2.5, 0.9), (2.5, -0.9), (0.0, -0.9), (0.0, 0.9)])  # [m]


class DummyPipeline:
    """A fake pipeline: ``payload_mass = p_arm_cap / 1e4`` [kg per Pa], status by threshold.

    Args:
        status: Fixed status string, or None: ``'ok'`` below 1000 kg, ``'warning'`` below
            2000 kg, ``'danger'`` above.
        valid: Value of ``PipelineResult.valid``.

    Attributes:
        calls: Number of samples processed.
        last_sample: The latest sample passed in.
    """

    def __init__(self, status: str | None = None, valid: bool = True) -> None:
        self.status = status
        self.valid = valid
        self.calls = 0
        self.last_sample: dict[str, float] = {}

    def process(self, sample: Mapping[str, float]) -> PipelineResult:
        """Return fake but deterministic numbers for one sample."""
        self.calls += 1
        self.last_sample = dict(sample)
        mass = sample["p_arm_cap"] / 1e4
        status = self.status or ("ok" if mass < 1000 else "warning" if mass < 2000 else "danger")
        return PipelineResult(
            payload_mass=mass,
            payload_mvrms=mass,
            payload_sigma=10.0,
            valid=self.valid,
            min_margin=0.5 - mass / 1e4,
            allowable_kg=max(0.0, 2000.0 - mass),
            cog=np.array([1.0, 0.0, 1.2]),
            status=status,
            margins={"front": 0.5 - mass / 1e4, "left": 0.8, "right": 0.8},
            arm_angle=sample["arm_angle"],
            implement_angle=sample["implement_angle"],
            pitch=sample["pitch"],
            roll=sample["roll"],
            axle_roll=sample["axle_roll"],
            support_polygon=_POLYGON,
        )
