"""Operator status levels ``ok`` / ``warning`` / ``danger`` / ``unknown`` with hysteresis.

The paper's display turns the COG red "when the COG approaches the boundary" (Tuerlinckx et
al. 2025, section 4.3) without numbers; the thresholds below are this project's engineering
defaults, not taken from a standard:

* margin (minimum static margin [m]): ``warning`` below 0.15 m, ``danger`` below 0.05 m
  (band 0.03 m). With a floating front axle the stability triangle leaves only about 0.32 m
  of lateral margin to the empty reference machine's COG, so larger margins would warn during
  ordinary work; the forward tip is caught earlier by the load ratio;
* load ratio (conservative payload / capacity of the chosen allowable-weight rule [-]):
  ``warning`` above 0.70, ``danger`` above 0.90.

The level is the worse of the two. Hysteresis (classic two-threshold Schmitt-trigger logic
plus a dwell time, as in alarm management practice, e.g. ISA-18.2 "deadband" and "off-delay"):

* a **worse** level is taken immediately (no delay on alarms);
* a **better** level is taken only once the quantities have cleared the thresholds by the
  band (``margin >= threshold + margin_band``, ``ratio <= threshold − ratio_band``) on every
  sample for at least ``hold_time`` [s] (timestamps given by the caller); the new level is
  the worst level that the band-shifted thresholds gave during that hold;
* ``unknown`` is returned for any invalid sample: ``valid`` False, a used quantity NaN,
  infinite margin, a NaN timestamp or one that goes backwards. It is never ``ok`` on bad
  data. After the fault the monitor resumes from the level it had before (the hold timer
  restarts), so a fault cannot be used as a shortcut from ``danger`` to ``ok``;
* the first valid sample starts at the band-shifted level (conservative start).

With a margin noise smaller than the band, the level cannot flicker: once it rose at a
threshold it needs the band to come back, and a single excursion restarts the hold.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np


class Status(StrEnum):
    """Operator status level."""

    OK = "ok"
    WARNING = "warning"
    DANGER = "danger"
    UNKNOWN = "unknown"


_LEVELS = (Status.OK, Status.WARNING, Status.DANGER)


@dataclass(frozen=True)
class StatusThresholds:
    """Thresholds, bands and hold time of :class:`StatusMonitor` (defaults: module docstring).

    A threshold set to None disables that criterion; with both margin thresholds None the
    margin is ignored (it may be None), likewise for the load ratio.

    Attributes:
        margin_warning: Warning below this minimum margin [m].
        margin_danger: Danger below this minimum margin [m] (< ``margin_warning``).
        ratio_warning: Warning above this load ratio [-].
        ratio_danger: Danger above this load ratio [-] (> ``ratio_warning``).
        margin_band: Hysteresis band on the margin [m], >= 0.
        ratio_band: Hysteresis band on the load ratio [-], >= 0.
        hold_time: Time [s] the quantities must stay clear before a better level, >= 0.
    """

    # With a floating front axle the stability triangle leaves only ~0.32 m of lateral margin
    # to the empty reference machine's COG on level ground, so 0.30 m would warn during
    # ordinary work; the forward tip is caught earlier by the load ratio.
    margin_warning: float | None = 0.15
    margin_danger: float | None = 0.05
    ratio_warning: float | None = 0.70
    ratio_danger: float | None = 0.90
    margin_band: float = 0.03
    ratio_band: float = 0.05
    hold_time: float = 1.0

    def __post_init__(self) -> None:
        for name in ("margin_band", "ratio_band", "hold_time"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        for name in ("margin_warning", "margin_danger", "ratio_warning", "ratio_danger"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name} must be finite or None, got {v}")
        mw, md = self.margin_warning, self.margin_danger
        if mw is not None and md is not None and not md < mw:
            raise ValueError(f"margin_danger ({md}) must be below margin_warning ({mw})")
        rw, rd = self.ratio_warning, self.ratio_danger
        if rw is not None and rd is not None and not rd > rw:
            raise ValueError(f"ratio_danger ({rd}) must be above ratio_warning ({rw})")

    @property
    def uses_margin(self) -> bool:
        """Whether any margin threshold is set."""
        return self.margin_warning is not None or self.margin_danger is not None

    @property
    def uses_ratio(self) -> bool:
        """Whether any load-ratio threshold is set."""
        return self.ratio_warning is not None or self.ratio_danger is not None


class StatusMonitor:
    """Streaming status with hysteresis; one instance per stream (not thread-safe).

    ``update`` is allocation-free pure Python (a few float comparisons), cheap at 1 kHz.

    Args:
        thresholds: The thresholds (defaults: :class:`StatusThresholds`).
    """

    def __init__(self, thresholds: StatusThresholds | None = None) -> None:
        self.thresholds = StatusThresholds() if thresholds is None else thresholds
        self._level = -1  # index into _LEVELS; −1 before the first valid sample
        self._hold_start = math.nan  # [s] start of the current hold, NaN if none
        self._hold_worst = 0
        self._t_last = -math.inf  # [s] last valid timestamp
        self._status = Status.UNKNOWN

    @property
    def status(self) -> Status:
        """The last status returned by :meth:`update` (``unknown`` before the first)."""
        return self._status

    def reset(self) -> None:
        """Forget all state (back to ``unknown``, no hysteresis memory)."""
        self._level = -1
        self._hold_start = math.nan
        self._hold_worst = 0
        self._t_last = -math.inf
        self._status = Status.UNKNOWN

    def _raw(self, margin: float, ratio: float, shift: float) -> int:
        """Level index from the thresholds, moved by ``shift`` times the bands."""
        th = self.thresholds
        level = 0
        if th.margin_danger is not None and margin < th.margin_danger + shift * th.margin_band:
            return 2
        if th.ratio_danger is not None and ratio > th.ratio_danger - shift * th.ratio_band:
            return 2
        if th.margin_warning is not None and margin < th.margin_warning + shift * th.margin_band:
            level = 1
        if th.ratio_warning is not None and ratio > th.ratio_warning - shift * th.ratio_band:
            level = 1
        return level

    def update(
        self,
        margin: float | None,
        load_ratio: float | None,
        valid: bool = True,
        *,
        t: float,
    ) -> Status:
        """Feed one sample and return the status.

        Args:
            margin: Minimum static margin [m] (None allowed only if no margin threshold).
            load_ratio: Conservative payload / capacity [-] (None allowed only if no ratio
                threshold; +inf is valid and means ``danger``).
            valid: False for a sensor fault or any other reason to distrust the sample.
            t: Timestamp [s], non-decreasing.

        Returns:
            The status after this sample.
        """
        th = self.thresholds
        m = math.nan if margin is None else float(margin)
        r = math.nan if load_ratio is None else float(load_ratio)
        bad = (
            not valid
            or not t >= self._t_last  # NaN or backwards
            or (th.uses_margin and not math.isfinite(m))
            or (th.uses_ratio and (math.isnan(r) or r == -math.inf))
        )
        if bad:
            self._hold_start = math.nan
            self._status = Status.UNKNOWN
            return self._status
        self._t_last = t
        entry = self._raw(m, r, 0.0)
        release = self._raw(m, r, 1.0)
        if self._level < 0:
            self._level = release
        elif entry > self._level:
            self._level = entry
            self._hold_start = math.nan
        elif release < self._level:
            if math.isnan(self._hold_start):
                self._hold_start = t
                self._hold_worst = release
            elif release > self._hold_worst:
                self._hold_worst = release
            if t - self._hold_start >= th.hold_time:
                self._level = self._hold_worst
                self._hold_start = math.nan
        else:
            self._hold_start = math.nan
        self._status = _LEVELS[self._level]
        return self._status


def status_sequence(
    t: Any,
    margin: Any | None,
    load_ratio: Any | None = None,
    valid: Any | None = None,
    thresholds: StatusThresholds | None = None,
) -> list[Status]:
    """Status of every sample of a recorded sequence: the same :class:`StatusMonitor` path.

    Args:
        t: ``(N,)`` timestamps [s].
        margin: ``(N,)`` minimum margins [m], or None if no margin threshold is used.
        load_ratio: ``(N,)`` load ratios [-], or None if no ratio threshold is used.
        valid: ``(N,)`` booleans, or None for all valid.
        thresholds: As for :class:`StatusMonitor`.

    Returns:
        ``N`` statuses, equal to feeding the samples one by one to a fresh monitor.

    Raises:
        ValueError: Arrays that are not 1-D or of different lengths.
    """
    ts = _column(t, "t", None)
    n = len(ts)
    ms = _column(margin, "margin", n)
    rs = _column(load_ratio, "load_ratio", n)
    vs: Sequence[Any] = [True] * n if valid is None else _column(valid, "valid", n)
    monitor = StatusMonitor(thresholds)
    return [monitor.update(ms[i], rs[i], bool(vs[i]), t=ts[i]) for i in range(n)]


def _column(value: Any, name: str, n: int | None) -> list[Any]:
    if value is None:
        if n is None:
            raise ValueError(f"{name} is required")
        return [None] * n
    arr = np.asarray(value)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = "(N,)" if n is None else f"({n},)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    return list(arr.tolist())
