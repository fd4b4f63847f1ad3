"""RateLimiter with a fake clock: no real sleeping, no timing assertions."""

from __future__ import annotations

import logging

import pytest

from loadtwin.realtime.ratelimit import RateLimiter


class FakeClock:
    """A clock that only moves when slept on or advanced by hand."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        assert dt > 0
        self.sleeps.append(dt)
        self.t += dt


def make(freq: float, clock: FakeClock, **kw: object) -> RateLimiter:
    return RateLimiter(freq, clock=clock, sleep_fn=clock.sleep, **kw)  # type: ignore[arg-type]


def test_properties() -> None:
    clk = FakeClock()
    rl = make(200.0, clk)
    assert rl.frequency == 200.0
    assert rl.period == pytest.approx(0.005) and rl.dt == rl.period
    assert rl.next_tick == pytest.approx(100.005)
    assert rl.remaining() == pytest.approx(0.005)


@pytest.mark.parametrize("freq", [0.0, -1.0, float("nan")])
def test_rejects_bad_frequency(freq: float) -> None:
    with pytest.raises(ValueError):
        RateLimiter(freq)


def test_keeps_absolute_schedule_with_work() -> None:
    clk = FakeClock()
    rl = make(100.0, clk)
    for _ in range(50):
        clk.t += 0.003  # 3 ms of work in a 10 ms period
        rl.sleep()
        assert rl.slack == pytest.approx(0.007)
    assert clk.t == pytest.approx(100.0 + 50 * 0.01)
    assert rl.late_count == 0


def test_sleep_overshoot_does_not_drift() -> None:
    clk = FakeClock()
    rl = RateLimiter(100.0, clock=clk, sleep_fn=lambda dt: setattr(clk, "t", clk.t + dt + 0.001))
    for _ in range(100):
        rl.sleep()
    # each sleep overshoots by 1 ms, but the schedule is absolute: the next sleep is shorter
    assert clk.t == pytest.approx(100.0 + 100 * 0.01 + 0.001)


def test_late_iteration_does_not_burst_and_warns_rate_limited(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clk = FakeClock()
    rl = make(100.0, clk, warn_interval=1.0, name="loop")
    with caplog.at_level(logging.WARNING, logger="loadtwin.realtime.ratelimit"):
        for _ in range(10):
            clk.t += 0.05  # 50 ms of work: 5 periods late each time
            rl.sleep()
            assert rl.slack < 0
            assert rl.next_tick == pytest.approx(clk.t + 0.01)  # restart, no catch-up burst
    assert rl.late_count == 10
    assert clk.sleeps == []
    assert len(caplog.records) == 1  # 0.5 s of lateness, one warning per second at most
    assert "loop is late" in caplog.records[0].getMessage()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="loadtwin.realtime.ratelimit"):
        for _ in range(20):
            clk.t += 0.05
            rl.sleep()
    assert len(caplog.records) == 1
    assert "late iteration(s)" in caplog.records[0].getMessage()


def test_warn_false_is_silent(caplog: pytest.LogCaptureFixture) -> None:
    clk = FakeClock()
    rl = make(100.0, clk, warn=False)
    with caplog.at_level(logging.WARNING):
        clk.t += 1.0
        rl.sleep()
    assert rl.late_count == 1 and not caplog.records


def test_slightly_late_is_not_counted() -> None:
    clk = FakeClock()
    rl = make(100.0, clk)
    clk.t += 0.0105  # 0.5 ms late: within 10 % of a period
    rl.sleep()
    assert rl.late_count == 0
    assert rl.next_tick == pytest.approx(100.02)


def test_reset() -> None:
    clk = FakeClock()
    rl = make(10.0, clk)
    clk.t += 5.0
    rl.reset()
    assert rl.remaining() == pytest.approx(0.1)
