"""Operator weighing: buckets from fill/dump events, loads with a target, tickets.

:mod:`~loadtwin.estimation.weighing.events` detects the buckets in a stream of payload
estimates (the same code for ``loadtwin serve`` and ``loadtwin buckets``);
:mod:`~loadtwin.estimation.weighing.loads` adds them into loads (truck, trailer, hopper)
and writes the tickets.
"""

from loadtwin.estimation.weighing.batch import WeighRun, weigh_estimate, weigh_log
from loadtwin.estimation.weighing.events import (
    BUCKET_FLAGS,
    EVENT_CODES,
    BucketRecord,
    BucketTracker,
    WeighingConfig,
    WeighState,
    ZeroRefusedError,
)
from loadtwin.estimation.weighing.loads import LoadBook, day_summary, write_ticket

__all__ = [
    "BUCKET_FLAGS",
    "EVENT_CODES",
    "BucketRecord",
    "BucketTracker",
    "LoadBook",
    "WeighRun",
    "WeighState",
    "WeighingConfig",
    "ZeroRefusedError",
    "day_summary",
    "weigh_estimate",
    "weigh_log",
    "write_ticket",
]
