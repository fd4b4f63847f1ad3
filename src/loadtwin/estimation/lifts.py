"""Lift segmentation and per-lift accumulation, for the methods that average over a lift
(``interpolation``, ``static``). Batch and stream compute the same events and sums.

A *lift* starts when the arm's filtered angular rate θ̇3 rises above ``v_on`` and ends when it
falls below ``v_off`` (hysteresis, ``v_on > v_off``), at a bad sample, or when the arm passes
the top of the method's angle window (the weighing is complete there, whether or not the arm
goes on rising). While lifting, each
valid sample inside the method's angle window adds to the lift's sums; when the lift ends, the
lift counts if it covered at least ``min_span`` of arm angle with ``min_samples`` samples, and
its value (computed from its sums by the method) is emitted at that sample and held until the
next counted lift ends.

Batch: the hysteresis is the last-event rule (``lifting[n]`` iff the latest on-event is later
than the latest off-event), the sums are :func:`numpy.bincount` (a sequential sum in sample
order, like the stream's running sums).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from loadtwin.errors import CalibrationError
from loadtwin.estimation.base import PayloadEstimator
from loadtwin.estimation.model import SCALAR, VECTOR

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


@dataclass(frozen=True)
class LiftRule:
    """Settings of the lift detector.

    Attributes:
        v_on, v_off: Arm rate thresholds [rad/s] (start above ``v_on``, end below ``v_off``).
        min_span: Arm angle a lift must cover inside the window to count [rad].
        min_samples: Samples a lift must have inside the window to count.
        top: A lift ends when the arm angle exceeds this [rad] (None: no such end).
    """

    v_on: float = 0.03
    v_off: float = 0.01
    min_span: float = 0.15
    min_samples: int = 50
    top: float | None = None


@dataclass
class LiftBatch:
    """Per-sample lift state of a whole log.

    Attributes:
        lifting: Inside a lift. lift_id: Lift number (−1 outside lifts). end: A lift ended at
            this sample (``end_id`` its number). sums: per lift, each named sum (K lifts).
        count, lo, hi: per lift, the samples used and their angle range.
    """

    lifting: B
    lift_id: NDArray[np.int64]
    end: B
    end_id: NDArray[np.int64]
    sums: dict[str, F64]
    count: NDArray[np.int64]
    lo: F64
    hi: F64


def segment(rule: LiftRule, w: F64, ok: B, use: B, angle: F64, terms: dict[str, F64]) -> LiftBatch:
    """Lifts of a whole log.

    Args:
        w: Arm angular rate [rad/s]. ok: Sample valid. use: Sample inside the window (and
            usable) — adds to its lift. angle: Arm angle [rad] (for the span). terms: per-sample
            values to sum per lift (name → array).
    """
    n = w.size
    idx = np.arange(n)
    on = ok & (w > rule.v_on)
    off = ~ok | (w < rule.v_off)
    if rule.top is not None:
        above = angle > rule.top
        on = on & ~above
        off = off | above
    last_on = np.maximum.accumulate(np.where(on, idx, -1))
    last_off = np.maximum.accumulate(np.where(off, idx, -1))
    lifting = last_on > last_off
    prev = np.concatenate([[False], lifting[:-1]])
    start = lifting & ~prev
    end = prev & ~lifting
    lift_no = np.cumsum(start) - 1
    lift_id = np.where(lifting, lift_no, -1)
    end_id = np.where(end, lift_no, -1)
    k = int(start.sum())
    sel = lifting & use
    ids = lift_id[sel]
    sums: dict[str, F64] = {
        name: np.bincount(ids, weights=v[sel], minlength=k)[:k].astype(float)
        for name, v in terms.items()
    }
    count: NDArray[np.int64] = np.bincount(ids, minlength=k)[:k].astype(np.int64)
    lo = np.full(k, math.inf)
    hi = np.full(k, -math.inf)
    np.minimum.at(lo, ids, angle[sel])
    np.maximum.at(hi, ids, angle[sel])
    return LiftBatch(lifting, lift_id, end, end_id, sums, count, lo, hi)


def emitted(
    rule: LiftRule,
    lb: LiftBatch,
    value: Callable[[dict[str, F64], NDArray[np.int64]], Sequence[F64]],
    n_out: int,
) -> tuple[list[F64], B, B]:
    """Held per-sample outputs from per-lift values.

    Args:
        value: Maps the lifts' sums (and counts) to ``n_out`` arrays, one value per lift.

    Returns:
        (outputs held from each counted lift's end, has-value flag, counted-lift-ended flag).
    """
    n = lb.lifting.size
    if lb.count.size == 0:
        z = np.zeros(n, dtype=bool)
        return [np.full(n, np.nan) for _ in range(n_out)], z, z.copy()
    counted = (lb.count >= rule.min_samples) & (lb.hi - lb.lo >= rule.min_span)
    with np.errstate(all="ignore"):
        vals = value(lb.sums, lb.count)
    emit = lb.end & counted[np.maximum(lb.end_id, 0)]
    idx = np.arange(n)
    last = np.maximum.accumulate(np.where(emit, idx, -1))
    has = last >= 0
    src = lb.end_id[np.maximum(last, 0)]
    outs = [np.where(has, np.asarray(v, dtype=float)[src], np.nan) for v in vals]
    return outs, has, emit


class LiftStream:
    """Streaming form of :func:`segment` + :func:`emitted`."""

    def __init__(
        self,
        rule: LiftRule,
        names: Sequence[str],
        value: Callable[[dict[str, float], int], Sequence[float]],
        n_out: int,
    ) -> None:
        self.rule = rule
        self.names = tuple(names)
        self.value = value
        self.lifting = False
        self.sums = dict.fromkeys(self.names, 0.0)
        self.count = 0
        self.lo = math.inf
        self.hi = -math.inf
        self.held: tuple[float, ...] = (math.nan,) * n_out
        self.has = False

    def step(
        self, w: float, ok: bool, use: bool, angle: float, terms: dict[str, float]
    ) -> tuple[tuple[float, ...], bool, bool, bool]:
        """One sample → (held outputs, has value, emitted now, lifting)."""
        r = self.rule
        was = self.lifting
        above = r.top is not None and angle > r.top
        if ok and w > r.v_on and not above:
            self.lifting = True
        elif (not ok) or w < r.v_off or above:
            self.lifting = False
        emit = False
        ended = was and not self.lifting
        if ended and self.count >= r.min_samples and self.hi - self.lo >= r.min_span:
            self.held = tuple(self.value(self.sums, self.count))
            self.has = True
            emit = True
        if self.lifting and not was:
            self.sums = dict.fromkeys(self.names, 0.0)
            self.count = 0
            self.lo, self.hi = math.inf, -math.inf
        if self.lifting and use:
            for k in self.names:
                self.sums[k] = self.sums[k] + terms[k]
            self.count += 1
            self.lo = min(self.lo, angle)
            self.hi = max(self.hi, angle)
        return self.held, self.has, emit, self.lifting


# --- the shared estimator skeleton ------------------------------------------------------------


class LiftEstimator(PayloadEstimator):
    """Base of the methods that average over a lift (one value per lift, emitted at its end).

    Subclasses define :meth:`_per_sample` (per-sample terms, generic over the backend) and
    :meth:`_lift_value` (the lift's value and sigma from its sums).

    Args (beyond :class:`~loadtwin.estimation.base.PayloadEstimator`):
        lift_speed_on, lift_speed_off: Arm rate thresholds of a lift [rad/s].
        min_lift_span: Arm angle a lift must cover to count [rad].
        min_lift_samples: Samples a lift must have to count.
    """

    diag_names = ("payload_instant", "lifting", "lift_end")
    sum_names: tuple[str, ...] = ()

    def _rule(self, top: bool = True) -> LiftRule:
        w = getattr(self, "window_", None)
        return LiftRule(
            self.lift_speed_on,  # type: ignore[attr-defined]
            self.lift_speed_off,  # type: ignore[attr-defined]
            self.min_lift_span,  # type: ignore[attr-defined]
            self.min_lift_samples,  # type: ignore[attr-defined]
            float(w[1]) if (top and w is not None) else None,
        )

    def _calibration_window(self, phis: list[F64]) -> tuple[float, float]:
        """The angle window: the setting, or the range every calibration log's lifts cover
        (5th to 95th percentile), checked to span at least ``min_lift_span``."""

        aw = getattr(self, "angle_window", None)
        if aw is not None:
            lo, hi = (float(v) for v in aw)
        else:
            lo = max(float(np.percentile(p, 5)) for p in phis)
            hi = min(float(np.percentile(p, 95)) for p in phis)
        if not hi - lo >= self.min_lift_span:  # type: ignore[attr-defined]
            raise CalibrationError(
                f"the calibration lifts share only the arm angles [{lo:.3f}, {hi:.3f}] rad; lift "
                f"through at least {self.min_lift_span} rad of the same range"  # type: ignore[attr-defined]
            )
        return lo, hi

    @abc.abstractmethod
    def _per_sample(
        self, o: object, t2: object, t3: object, t4: object, w3: object, fa: object, ok: object
    ) -> tuple[object, object, dict[str, object], object]:
        """``(use, arm angle φ, {sum name: term}, instantaneous payload)``."""
        ...

    @abc.abstractmethod
    def _lift_value(self, sums: dict[str, object], count: object) -> tuple[object, object]:
        """``(payload, sigma)`` of a lift from its sums (generic arithmetic)."""
        ...

    def _batch(self, cols: dict[str, F64]) -> dict[str, NDArray[np.generic]]:
        o = self._frontend().batch(cols)
        with np.errstate(all="ignore"):
            use, phi, terms, inst = self._per_sample(VECTOR, o.t2, o.t3, o.t4, o.w3, o.fa, o.ok)
        use = np.asarray(use, dtype=bool) & o.ok
        lb = segment(
            self._rule(),
            o.w3,
            o.ok,
            use,
            np.asarray(phi, dtype=float),
            {k: np.asarray(v, dtype=float) for k, v in terms.items()},
        )
        outs, has, emit = emitted(self._rule(), lb, self._lift_value, 2)  # type: ignore[arg-type]
        return {
            "payload_mass": outs[0],
            "payload_sigma": outs[1],
            "valid": has,
            "payload_instant": np.where(lb.lifting & use, np.asarray(inst, dtype=float), np.nan),
            "lifting": lb.lifting,
            "lift_end": emit,
        }

    def _stream_init(self) -> object:
        return (
            self._frontend().stream(),
            LiftStream(self._rule(), self.sum_names, self._lift_value, 2),  # type: ignore[arg-type]
        )

    def _stream_step(self, st: Any, raw: list[float]) -> tuple[Any, ...]:
        fe: Any = st[0]
        lift: Any = st[1]
        r = fe.step(raw)
        if r is None:
            held, has, emit, lifting = lift.step(math.nan, False, False, math.nan, {})
            return (held[0], held[1], has, math.nan, lifting, emit)
        (t2, t3, t4, _w2, w3, _w4, _e2, _e3, _e4, fa, _fi, _pa, _pi), ok = r
        try:
            use, phi, terms, inst = self._per_sample(SCALAR, t2, t3, t4, w3, fa, ok)
        except ZeroDivisionError:
            use, phi, terms, inst = False, math.nan, {}, math.nan
        use = bool(use) and ok
        held, has, emit, lifting = lift.step(w3, ok, use, phi, terms)
        return (held[0], held[1], has, inst if (lifting and use) else math.nan, lifting, emit)
