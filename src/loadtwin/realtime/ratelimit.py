"""A loop rate limiter on ``time.perf_counter`` (after the loop-rate-limiters package).

``RateLimiter(frequency).sleep()`` at the end of each loop iteration keeps the loop at
``frequency`` [Hz]. Ticks follow an absolute schedule (``next += period``) so sleep overshoot
does not accumulate into drift; a loop that falls more than one period behind does not try to
catch up with a burst, it restarts the schedule from now. Lateness is logged at most once per
``warn_interval`` seconds, with the number of late iterations since the last message.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

__all__ = ["RateLimiter"]

log = logging.getLogger(__name__)


class RateLimiter:
    """Regulate a loop to a fixed frequency.

    Args:
        frequency: Desired loop frequency [Hz], > 0.
        warn: Log a warning (rate-limited) when an iteration ends late.
        warn_interval: Minimum time between two warnings [s].
        name: Name used in warnings.
        clock: Monotonic clock [s]; injectable for tests.
        sleep_fn: Sleep function [s]; injectable for tests.

    Attributes:
        late_count: Number of iterations that ended more than 10 % of a period late.
    """

    def __init__(
        self,
        frequency: float,
        warn: bool = True,
        *,
        warn_interval: float = 1.0,
        name: str = "rate limiter",
        clock: Callable[[], float] = time.perf_counter,
        sleep_fn: Callable[[float], None] = time.sleep,
    ) -> None:
        if not frequency > 0.0:
            raise ValueError(f"frequency must be > 0 Hz, got {frequency}")
        self._frequency = float(frequency)
        self._period = 1.0 / self._frequency
        self.warn = warn
        self.warn_interval = warn_interval
        self.name = name
        self._clock = clock
        self._sleep = sleep_fn
        self._next_tick = clock() + self._period
        self._slack = 0.0
        self._last_warn = -float("inf")
        self._late_since_warn = 0
        self.late_count = 0

    @property
    def frequency(self) -> float:
        """Loop frequency [Hz]."""
        return self._frequency

    @property
    def period(self) -> float:
        """Loop period [s]."""
        return self._period

    @property
    def dt(self) -> float:
        """Loop period [s] (alias of :attr:`period`, the integration step of the loop)."""
        return self._period

    @property
    def next_tick(self) -> float:
        """Clock time of the next scheduled tick [s]."""
        return self._next_tick

    @property
    def slack(self) -> float:
        """Time left before the tick at the last :meth:`sleep` call [s]; negative if late."""
        return self._slack

    def remaining(self) -> float:
        """Time until the next tick [s]; negative when late."""
        return self._next_tick - self._clock()

    def sleep(self) -> None:
        """Sleep until the next tick, then schedule the one after."""
        self._slack = self._next_tick - self._clock()
        if self._slack > 0.0:
            self._sleep(self._slack)
        elif self._slack < -0.1 * self._period:
            self._on_late()
        self._next_tick += self._period
        now = self._clock()
        if self._next_tick < now - self._period:  # more than a period behind: no burst
            self._next_tick = now + self._period

    def reset(self) -> None:
        """Restart the schedule: the next tick is one period from now."""
        self._next_tick = self._clock() + self._period

    def _on_late(self) -> None:
        self.late_count += 1
        self._late_since_warn += 1
        if not self.warn:
            return
        now = self._clock()
        if now - self._last_warn >= self.warn_interval:
            log.warning(
                "%s is late by %.3f ms at %.1f Hz (%d late iteration(s) since last warning)",
                self.name,
                -1e3 * self._slack,
                self._frequency,
                self._late_since_warn,
            )
            self._last_warn = now
            self._late_since_warn = 0
