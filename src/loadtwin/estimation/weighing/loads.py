"""Loads (a truck, a trailer, a hopper): buckets added toward a target, tickets, a day summary.

A :class:`LoadBook` takes the bucket records of
:class:`~loadtwin.estimation.weighing.BucketTracker` as they close. A clean bucket (no flag) is
added to the open load at once; a flagged one (a jerk,
a bucket that never settled, a short window, …) is **held** as pending: it is listed with its
flags but not in the total until the operator accepts it (:meth:`LoadBook.accept`) or
discards it (:meth:`LoadBook.discard`). A total is never silently wrong: it says how much is
pending. A bucket without a weight (emptied before it was weighed) is pending too.

:meth:`LoadBook.close` ends the load and returns its ticket (a dict: times, total, target,
buckets, job fields); :func:`write_ticket` writes it atomically as JSON and appends it to a
CSV of all tickets (the whole CSV rewritten through a temporary file and ``os.replace``: a
crash leaves the old file or the new one, never half of one). :func:`day_summary` sums
tickets per day.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from loadtwin.errors import LogFormatError
from loadtwin.estimation.weighing.events import BucketRecord
from loadtwin.files import write_text_atomic

__all__ = [
    "JOB_FIELDS",
    "Load",
    "LoadBook",
    "day_summary",
    "read_tickets_csv",
    "write_ticket",
]

JOB_FIELDS: tuple[str, ...] = ("material", "vehicle", "customer", "note")
"""Free-text job fields of a load (each at most 200 characters)."""

_MAX_FIELD = 200


@dataclass
class Load:
    """One load being filled.

    Attributes:
        number: Load number (from 1).
        target_kg: Target weight [kg] (NaN: none).
        buckets: Buckets in the total. pending: Flagged buckets awaiting a decision.
        discarded: Buckets the operator discarded (kept for the ticket).
        job: Job fields (:data:`JOB_FIELDS`).
        opened_at: Wall-clock time the load was opened (ISO 8601, UTC).
    """

    number: int
    target_kg: float = math.nan
    buckets: list[BucketRecord] = field(default_factory=list)
    pending: list[BucketRecord] = field(default_factory=list)
    discarded: list[BucketRecord] = field(default_factory=list)
    job: dict[str, str] = field(default_factory=dict)
    opened_at: str = ""

    @property
    def total_kg(self) -> float:
        """Sum of the accepted buckets [kg]."""
        return float(sum(b.weight_kg for b in self.buckets))

    @property
    def sigma_kg(self) -> float:
        """Uncertainty of the total [kg]: the buckets' sigmas added in quadrature (each
        bucket's error independent; a calibration bias would add linearly)."""
        return math.sqrt(sum(b.sigma_kg**2 for b in self.buckets if math.isfinite(b.sigma_kg)))

    @property
    def pending_kg(self) -> float:
        """Sum of the pending buckets that have a weight [kg]."""
        return float(sum(b.weight_kg for b in self.pending if math.isfinite(b.weight_kg)))

    @property
    def remaining_kg(self) -> float:
        """Target minus total [kg] (negative: over the target; NaN without a target)."""
        return self.target_kg - self.total_kg

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (the ``loads`` entries of ``loadtwin buckets --json``)."""

        def nan_none(x: float) -> float | None:
            return x if math.isfinite(x) else None

        return {
            "number": self.number,
            "total_kg": self.total_kg,
            "sigma_kg": self.sigma_kg,
            "target_kg": nan_none(self.target_kg),
            "remaining_kg": nan_none(self.remaining_kg),
            "pending_kg": self.pending_kg,
            "buckets": [b.index for b in self.buckets],
            "pending": [b.index for b in self.pending],
            "discarded": [b.index for b in self.discarded],
            "job": dict(self.job),
        }


class LoadBook:
    """The open load and the closed ones (module docstring).

    Args:
        target_kg: Target of the first load [kg] (None: none).
        clock: Wall-clock source for the tickets (default: now, UTC).
        close_within_kg: With a target, the load closes by itself (its ticket issued, the
            next load opened with the same target) once a bucket brings the total within this
            of the target or over it [kg]; None: only :meth:`close` closes a load. A log has
            no operator to press "close": ``loadtwin buckets`` and ``serve`` use the same rule.
        on_ticket: Called with each ticket as its load closes (e.g. to write it).

    Attributes:
        closed: The tickets of the closed loads, oldest first.
    """

    def __init__(
        self,
        target_kg: float | None = None,
        clock: Any = None,
        *,
        close_within_kg: float | None = None,
        on_ticket: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self._clock = clock or (lambda: datetime.now(UTC))
        self.closed: list[dict[str, Any]] = []
        self.close_within_kg = close_within_kg
        self.on_ticket = on_ticket
        self.load = self._new(1, target_kg)

    def _new(self, number: int, target_kg: float | None) -> Load:
        ld = Load(number=number, opened_at=self._clock().isoformat(timespec="seconds"))
        self.set_target(target_kg, ld)
        return ld

    def set_target(self, target_kg: float | None, load: Load | None = None) -> None:
        """Set (or clear, with None) the open load's target [kg].

        Raises:
            ValueError: Not a finite positive mass.
        """
        ld = load or self.load
        if target_kg is None:
            ld.target_kg = math.nan
            return
        t = float(target_kg)
        if not (math.isfinite(t) and t > 0):
            raise ValueError(f"target must be a positive mass [kg], got {target_kg!r}")
        ld.target_kg = t

    def set_job(self, **fields: str) -> None:
        """Set job fields of the open load (:data:`JOB_FIELDS`).

        Raises:
            ValueError: An unknown field or a value over 200 characters.
        """
        for k, v in fields.items():
            if k not in JOB_FIELDS:
                raise ValueError(f"unknown job field {k!r}; known: {', '.join(JOB_FIELDS)}")
            v = str(v)
            if len(v) > _MAX_FIELD:
                raise ValueError(f"job field {k!r}: at most {_MAX_FIELD} characters")
            self.load.job[k] = v

    def add(self, bucket: BucketRecord) -> bool:
        """A closed bucket: into the total if clean and weighed, else pending. Returns True
        when it went into the total."""
        if bucket.ok and math.isfinite(bucket.weight_kg):
            self.load.buckets.append(bucket)
            ld, tol = self.load, self.close_within_kg
            if tol is not None and math.isfinite(ld.target_kg) and ld.remaining_kg <= tol:
                self.close()
            return True
        self.load.pending.append(bucket)
        return False

    def _find(self, index: int) -> BucketRecord:
        for b in self.load.pending:
            if b.index == index:
                return b
        raise ValueError(f"bucket {index} is not pending in load {self.load.number}")

    def accept(self, index: int) -> None:
        """The operator accepts pending bucket ``index`` into the total.

        Raises:
            ValueError: Not pending, or it has no weight.
        """
        b = self._find(index)
        if not math.isfinite(b.weight_kg):
            raise ValueError(f"bucket {index} has no weight (emptied before it was weighed)")
        self.load.pending.remove(b)
        self.load.buckets.append(b)
        self.load.buckets.sort(key=lambda x: x.index)

    def discard(self, index: int) -> None:
        """The operator discards pending bucket ``index``. Raises ValueError if not pending."""
        b = self._find(index)
        self.load.pending.remove(b)
        self.load.discarded.append(b)

    def undo_last(self) -> BucketRecord | None:
        """Take the last bucket out of the total (it goes to ``discarded``); None if empty."""
        if not self.load.buckets:
            return None
        b = self.load.buckets.pop()
        self.load.discarded.append(b)
        return b

    def close(self, *, next_target_kg: float | None = None) -> dict[str, Any]:
        """Close the open load; returns its ticket and opens the next one (with the same
        target unless ``next_target_kg`` is given)."""
        ld = self.load
        ticket = {
            "ticket": ld.number,
            "opened_at": ld.opened_at,
            "closed_at": self._clock().isoformat(timespec="seconds"),
            **ld.summary(),
            "bucket_records": [b.as_dict() for b in ld.buckets],
            "pending_records": [b.as_dict() for b in ld.pending],
            "discarded_records": [b.as_dict() for b in ld.discarded],
        }
        self.closed.append(ticket)
        if self.on_ticket is not None:
            self.on_ticket(ticket)
        tgt = next_target_kg if next_target_kg is not None else ld.target_kg
        self.load = self._new(ld.number + 1, tgt if math.isfinite(tgt) else None)
        return ticket


# ------------------------------------------------------------------------------- files
_CSV_FIELDS = (
    "ticket",
    "opened_at",
    "closed_at",
    "total_kg",
    "sigma_kg",
    "target_kg",
    "remaining_kg",
    "pending_kg",
    "n_buckets",
    "n_pending",
    *JOB_FIELDS,
)


def _csv_row(ticket: Mapping[str, Any]) -> dict[str, Any]:
    job = ticket.get("job", {})
    row = {k: ticket.get(k) for k in _CSV_FIELDS if k not in JOB_FIELDS}
    row["n_buckets"] = len(ticket.get("buckets", []))
    row["n_pending"] = len(ticket.get("pending", []))
    for k in JOB_FIELDS:
        row[k] = job.get(k, "")
    return row


def write_ticket(ticket: Mapping[str, Any], directory: str | Path) -> tuple[Path, Path]:
    """Write ``ticket-NNNN.json`` and add the ticket to ``tickets.csv`` in ``directory``,
    each atomically. Returns both paths.

    Raises:
        OSError: The directory cannot be written (nothing already written is lost).
        loadtwin.errors.LogFormatError: ``tickets.csv`` exists but is not a tickets file.
    """
    d = Path(directory)
    jpath = d / f"ticket-{int(ticket['ticket']):04d}.json"
    write_text_atomic(jpath, json.dumps(ticket, indent=2, allow_nan=False) + "\n", newline="")
    cpath = d / "tickets.csv"
    rows = read_tickets_csv(cpath) if cpath.exists() else []
    rows.append(_csv_row(ticket))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(_CSV_FIELDS), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_text_atomic(cpath, buf.getvalue(), newline="")
    return jpath, cpath


def read_tickets_csv(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``tickets.csv``.

    Raises:
        loadtwin.errors.LogFormatError: Not a tickets file (names the file and the column).
    """
    p = Path(path)
    with p.open(encoding="utf-8", newline="") as f:
        r = csv.DictReader(f)
        if r.fieldnames is None or tuple(r.fieldnames) != _CSV_FIELDS:
            raise LogFormatError(f"{p}: not a tickets file (columns {r.fieldnames})")
        return list(r)


def day_summary(tickets: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Tickets summed per day (of ``closed_at``): loads, buckets, total [kg], per material."""
    days: dict[str, dict[str, Any]] = {}
    for t in tickets:
        day = str(t["closed_at"])[:10]
        d = days.setdefault(day, {"day": day, "loads": 0, "buckets": 0, "total_kg": 0.0})
        d["loads"] += 1
        n = t.get("n_buckets", None)
        d["buckets"] += int(n) if n is not None else len(t.get("buckets", []))
        d["total_kg"] += float(t["total_kg"])
        job = t.get("job") or {}
        mat = job.get("material", t.get("material", "")) or "-"
        per = d.setdefault("per_material_kg", {})
        per[mat] = per.get(mat, 0.0) + float(t["total_kg"])
    return [days[k] for k in sorted(days)]
