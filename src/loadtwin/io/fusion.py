"""Fuse multi-rate channel updates (CAN frames, ROS messages) into log samples.

Each update is ``(t, source, {channel: value [SI]})``: a frame or message of ``source`` (a DBC
message name, a ROS topic) stamped ``t`` [s] carrying some channels. The fuser keeps the newest
value of every channel with the time it arrived. An update of the **trigger** source (the map's
``sample_on``, normally the fastest message) makes one sample at its time ``t``:

* ``values``: every sensor channel in ``SENSOR_NAMES`` order [SI]; NaN for a channel that has
  never arrived (**missing**), whose newest value is older than its timeout (**stale**) or
  arrived as NaN (the sender's "error" / "not available" code);
* ``latency``: per channel, ``t`` minus the time its value arrived [s] (NaN if missing): how
  old each value is when the sample is made;
* ``faults``: bit ``k`` set when ``SENSOR_NAMES[k]`` is missing, stale or NaN (a sensor fault).

Updates must come in time order (equal times are fine). One earlier than the newest update so
far is **out of order**: with ``strict`` the fuser raises :class:`OutOfOrderError` (files:
the importer names the frame); otherwise it drops the update and counts it (live buses). A live
fuser given ``restart_after`` takes a jump back by more than that many seconds as the sender
restarting (a replay started again): it forgets every value (each channel is missing until it
arrives again) and goes on from the new time, counted in ``restarts``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from loadtwin.io.schema import SENSOR_NAMES

__all__ = ["FusedSample", "Fuser", "OutOfOrderError"]

_INDEX = {n: k for k, n in enumerate(SENSOR_NAMES)}


class OutOfOrderError(ValueError):
    """An update is older than the newest one already fused.

    Attributes:
        t: Its time [s].
        newest: The newest time seen before it [s].
        source: Its source.
    """

    def __init__(self, t: float, newest: float, source: str) -> None:
        self.t, self.newest, self.source = t, newest, source
        super().__init__(f"{source} at t = {t!r} s comes after t = {newest!r} s (out of order)")


@dataclass(frozen=True)
class FusedSample:
    """One fused sample.

    Attributes:
        t: Sample time: the trigger update's time [s].
        values: One value per ``SENSOR_NAMES`` channel [SI]; NaN when missing or stale.
        latency: Age of each channel's value at ``t`` [s]; NaN when missing.
        faults: Bit ``k`` set when ``SENSOR_NAMES[k]`` is missing or stale.
    """

    t: float
    values: tuple[float, ...]
    latency: tuple[float, ...]
    faults: int

    def as_dict(self) -> dict[str, float]:
        """``{'t': t, channel: value, ...}``: the sample dict of a log row or UDP packet."""
        d = {"t": self.t}
        d.update(zip(SENSOR_NAMES, self.values, strict=True))
        return d

    def fault_names(self) -> tuple[str, ...]:
        """Names of the faulted channels."""
        return tuple(n for k, n in enumerate(SENSOR_NAMES) if self.faults >> k & 1)


class Fuser:
    """Fuse updates into samples; see the module docstring.

    Args:
        trigger: Source whose updates make samples.
        timeouts: Per channel, the age after which its value is stale [s]; every sensor
            channel must have one.
        strict: Raise on an out-of-order update (else drop and count it).
        restart_after: Without ``strict``: a jump back by more than this [s] is a restart.

    Attributes:
        out_of_order: Updates dropped for coming out of order (``strict=False``).
        restarts: Jumps back taken as a restart.
        samples: Samples made.
    """

    def __init__(
        self,
        trigger: str,
        timeouts: Mapping[str, float],
        *,
        strict: bool,
        restart_after: float | None = None,
    ) -> None:
        missing = [n for n in SENSOR_NAMES if n not in timeouts]
        if missing:
            raise ValueError(f"no timeout for channel {missing[0]!r}")
        self.trigger = trigger
        self.timeouts = tuple(float(timeouts[n]) for n in SENSOR_NAMES)
        self.strict = strict
        self.restart_after = restart_after
        self.restarts = 0
        n = len(SENSOR_NAMES)
        self._vals = [math.nan] * n
        self._at = [-math.inf] * n
        self._newest = -math.inf
        self.out_of_order = 0
        self.samples = 0

    def update(self, t: float, source: str, values: Mapping[str, float]) -> FusedSample | None:
        """Take one update; return a sample when ``source`` is the trigger.

        Raises:
            OutOfOrderError: ``t`` before the newest update, with ``strict``.
        """
        if t < self._newest:
            if self.strict:
                raise OutOfOrderError(t, self._newest, source)
            if self.restart_after is not None and self._newest - t > self.restart_after:
                self.restarts += 1
                self._vals = [math.nan] * len(self._vals)
                self._at = [-math.inf] * len(self._at)
            else:
                self.out_of_order += 1
                return None
        self._newest = t
        for name, v in values.items():
            k = _INDEX[name]
            self._vals[k] = v
            self._at[k] = t
        if source != self.trigger:
            return None
        return self.sample(t)

    def sample(self, t: float) -> FusedSample:
        """The sample at time ``t`` [s] from the newest values."""
        vals: list[float] = []
        lat: list[float] = []
        faults = 0
        for k, (v, at, to) in enumerate(zip(self._vals, self._at, self.timeouts, strict=True)):
            age = t - at
            if at == -math.inf or age > to or not math.isfinite(v):
                faults |= 1 << k
                vals.append(math.nan)
            else:
                vals.append(v)
            lat.append(age if at > -math.inf else math.nan)
        self.samples += 1
        return FusedSample(t=t, values=tuple(vals), latency=tuple(lat), faults=faults)
