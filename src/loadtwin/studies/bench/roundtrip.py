"""Round-trip latency of the UDP service on 127.0.0.1, for the benchmark command.

:func:`measure_latency` runs a :class:`~loadtwin.realtime.udp.UdpServer` in a thread on an
ephemeral port, sends sensor packets at ``rate_hz`` (paced by
:class:`~loadtwin.realtime.ratelimit.RateLimiter`), keeps its own send time per ``seq``,
receives the result packets (published to another ephemeral port) and matches them by ``seq``.
Latency is receive time minus send time on ``time.perf_counter``: encode, two UDP hops on the
loopback, decode, the pipeline and the result encoding. Watchdog-tick results are ignored.

``cpu_share`` is ``time.process_time`` delta / wall delta over the run: the whole process,
i.e. the service *and* the load generator and receiver threads (an upper bound on the
service's own share; 1.0 = one core busy).
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from loadtwin.errors import PacketError
from loadtwin.io.schema import SENSOR_CHANNELS
from loadtwin.realtime.packets import decode_result, encode_sensor
from loadtwin.realtime.ratelimit import RateLimiter
from loadtwin.realtime.service import Service
from loadtwin.realtime.stream import Counters
from loadtwin.realtime.udp import UdpServer

__all__ = ["LatencyStats", "measure_latency", "plausible_samples"]

_TYPICAL = {
    "acc_z": 9.81,
    "p_arm_cap": 80.0e5,
    "p_arm_rod": 10.0e5,
    "p_imp_cap": 40.0e5,
    "p_imp_rod": 8.0e5,
    "arm_angle": 0.3,
    "implement_angle": -0.2,
}
"""Typical readings [SI] around which :func:`plausible_samples` jitters (other channels: 0)."""


def plausible_samples(n: int, seed: int = 0) -> np.ndarray:
    """``n`` in-range sensor samples with small noise on every channel, shape (n, N) [SI]."""
    rng = np.random.default_rng(seed)
    base = np.array([_TYPICAL.get(c.name, 0.0) for c in SENSOR_CHANNELS])
    scale = np.array([1e-3 * (c.hi - c.lo) for c in SENSOR_CHANNELS])
    lo = np.array([c.lo for c in SENSOR_CHANNELS])
    hi = np.array([c.hi for c in SENSOR_CHANNELS])
    out: np.ndarray = np.clip(base + scale * rng.standard_normal((n, len(base))), lo, hi)
    return out


@dataclass(frozen=True)
class LatencyStats:
    """Latency over one run (NaN percentiles when nothing came back).

    Attributes:
        p50_ms, p99_ms, max_ms: Round-trip latency percentiles and maximum [ms].
        sent: Sensor packets sent.
        received: Result packets matched to a sent ``seq``.
        cpu_share: Process CPU time / wall time over the run [-] (1.0 = one core).
        counters: The service's counts at the end (``shed``, ``kernel_drops``: the sent
            packets that were not answered, and why).
    """

    p50_ms: float
    p99_ms: float
    max_ms: float
    sent: int
    received: int
    cpu_share: float
    counters: Counters


def measure_latency(
    service_factory: Callable[[], Service],
    rate_hz: float = 1000.0,
    duration_s: float = 2.0,
    *,
    drain_s: float = 0.5,
) -> LatencyStats:
    """Measure the service's round-trip latency over UDP on 127.0.0.1.

    Args:
        service_factory: Builds a fresh :class:`Service` (with its pipeline) for the run.
        rate_hz: Sensor packet rate [Hz].
        duration_s: Sending time [s]; ``round(rate_hz * duration_s)`` packets are sent.
        drain_s: Longest wait for outstanding results after the last send [s]; the wait ends
            as soon as every sent packet is answered or counted as shed or dropped.
    """
    n = max(1, round(rate_hz * duration_s))
    packets = [encode_sensor(i, i / rate_hz, row) for i, row in enumerate(plausible_samples(n))]
    send_t = np.full(n, np.nan)
    recv_t = np.full(n, np.nan)
    done = threading.Event()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server: UdpServer | None = None
    got = [0]

    def receive() -> None:
        while not done.is_set():
            try:
                data = rx.recv(2048)
            except (TimeoutError, BlockingIOError):
                continue
            except OSError:
                return
            now = time.perf_counter()
            try:
                res = decode_result(data)
            except PacketError:
                continue
            if not res.is_tick and res.seq < n and math.isnan(recv_t[res.seq]):
                recv_t[res.seq] = now
                got[0] += 1

    try:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(0.05)
        server = UdpServer(service_factory(), "127.0.0.1", 0, publish=rx.getsockname()[:2])
        dest = server.address
        receiver = threading.Thread(target=receive, name="loadtwin-latency-rx", daemon=True)
        receiver.start()
        server.start()
        limiter = RateLimiter(rate_hz, warn=False)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        limiter.reset()
        for i, data in enumerate(packets):
            send_t[i] = time.perf_counter()
            tx.sendto(data, dest)
            limiter.sleep()
        end = time.perf_counter() + drain_s
        while time.perf_counter() < end:
            c = server.service.counters()
            if got[0] + c.shed + c.kernel_drops >= n:
                break
            time.sleep(0.005)
        wall1, cpu1 = time.perf_counter(), time.process_time()
        done.set()
        receiver.join(1.0)
    finally:
        done.set()
        if server is not None:
            server.stop()
            counters = server.service.counters()
        rx.close()
        tx.close()
    lat = (recv_t - send_t)[np.isfinite(recv_t)] * 1e3
    if lat.size:
        p50, p99, mx = (float(x) for x in (*np.percentile(lat, [50.0, 99.0]), lat.max()))
    else:
        p50 = p99 = mx = math.nan
    return LatencyStats(
        p50_ms=p50,
        p99_ms=p99,
        max_ms=mx,
        sent=n,
        received=int(lat.size),
        cpu_share=(cpu1 - cpu0) / max(wall1 - wall0, 1e-9),
        counters=counters,
    )
