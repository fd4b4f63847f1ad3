"""A whole log through the bucket detector and the load book, sample by sample: the code
``serve`` runs per packet, over arrays (``loadtwin buckets``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loadtwin.estimation.weighing.events import BucketRecord, BucketTracker, WeighingConfig
from loadtwin.estimation.weighing.loads import LoadBook

__all__ = ["WeighRun", "weigh_estimate", "weigh_log"]


@dataclass
class WeighRun:
    """The buckets and loads of one log.

    Attributes:
        buckets: Every bucket record, oldest first. loads: The load book (closed tickets and
            the open load). shown: The payload shown per sample [kg]. state: The detector's
            state per sample.
    """

    buckets: list[BucketRecord]
    loads: LoadBook
    shown: NDArray[np.float64]
    state: list[str] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        """``{"buckets": [...], "loads": [...]}`` (``loadtwin buckets --json``): the closed
        loads' tickets, then the open load if it has buckets."""
        loads = [
            {k: v for k, v in t.items() if not k.endswith("_records")} for t in self.loads.closed
        ]
        ld = self.loads.load
        if ld.buckets or ld.pending or ld.discarded:
            loads.append({**ld.summary(), "open": True})
        return {"buckets": [b.as_dict() for b in self.buckets], "loads": loads}


def weigh_log(
    t: ArrayLike,
    mass: ArrayLike,
    sigma: ArrayLike,
    valid: ArrayLike,
    arm_angle: ArrayLike,
    implement_angle: ArrayLike,
    config: WeighingConfig,
    *,
    target_kg: float | None = None,
) -> WeighRun:
    """Run the detector over a log: time [s], the estimator's per-sample payload and sigma
    [kg] and validity, the arm and implement angle readings [rad]. Loads close at their
    target as in ``serve`` (``close_within_kg`` = the fill threshold)."""
    tt = np.asarray(t, dtype=float)
    cols = [np.asarray(x, dtype=float) for x in (mass, sigma, arm_angle, implement_angle)]
    ok = np.asarray(valid, dtype=bool)
    n = tt.size
    if any(c.shape != (n,) for c in cols) or ok.shape != (n,):
        raise ValueError("weigh_log: every column must have one value per sample")
    tracker = BucketTracker(config)
    book = LoadBook(target_kg, close_within_kg=config.fill_threshold)
    shown = np.full(n, math.nan)
    states: list[str] = []
    m, s, a, i = (c.tolist() for c in cols)
    tl, vl = tt.tolist(), ok.tolist()
    for k in range(n):
        ws = tracker.update(tl[k], m[k], s[k], vl[k], a[k], i[k])
        if ws.closed is not None:
            book.add(ws.closed)
        shown[k] = ws.shown_kg
        states.append(ws.state)
    return WeighRun(tracker.buckets, book, shown, states)


def weigh_estimate(
    log: Any, estimate: Any, config: WeighingConfig, *, target_kg: float | None = None
) -> WeighRun:
    """:func:`weigh_log` over a log's angle channels (a DataFrame with ``t``, ``arm_angle``,
    ``implement_angle``) and an estimator's output for it (``payload_mass``,
    ``payload_sigma``, ``valid``)."""
    return weigh_log(
        log["t"],
        estimate["payload_mass"],
        estimate["payload_sigma"],
        estimate["valid"],
        log["arm_angle"],
        log["implement_angle"],
        config,
        target_kg=target_kg,
    )
