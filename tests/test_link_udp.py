"""The link over real sockets on 127.0.0.1: replay → FaultProxy → UdpServer, kernel drops in the
counters, a second sender through the proxy's spoof socket."""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Mapping

import numpy as np
import pandas as pd
import pytest

from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.realtime.faults import FaultPlan, FaultProxy
from loadtwin.realtime.link import LinkConfig
from loadtwin.realtime.packets import ResultPacket, decode_result, encode_sensor
from loadtwin.realtime.replay import replay
from loadtwin.realtime.service import PipelineResult, Service
from loadtwin.realtime.udp import UdpServer
from realtime_helpers import DummyPipeline, plausible_samples

N = 2000


def _log(n: int) -> pd.DataFrame:
    vals = plausible_samples(n, seed=4)
    df = pd.DataFrame(vals, columns=list(SENSOR_NAMES))
    df.insert(0, "t", np.arange(n) * 1e-3)
    return df


def _collect(rx: socket.socket, until_seq: int, timeout: float = 10.0) -> list[ResultPacket]:
    out: list[ResultPacket] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            r = decode_result(rx.recv(512))
        except TimeoutError:
            if out and out[-1].seq >= until_seq:
                break
            continue
        if not r.is_tick:
            out.append(r)
    return out


def _counter_seen(rx: socket.socket, name: str, value: int, timeout: float) -> bool:
    """Whether a result packet with counter ``name`` equal to ``value`` arrives in time."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            r = decode_result(rx.recv(512))
        except TimeoutError:
            continue
        if r.counter(name) == value:
            return True
    return False


@pytest.fixture
def rx() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.3)
    yield s  # type: ignore[misc]
    s.close()


def test_replay_through_faulty_proxy(rx: socket.socket) -> None:
    svc = Service(DummyPipeline(), link=LinkConfig(lag_s=60, max_age_s=60))
    with UdpServer(svc, "127.0.0.1", 0, publish=rx.getsockname()) as srv:
        plan = FaultPlan(drop=0.01, swap=0.01, duplicate=0.005, corrupt=0.005, seed=3)
        with FaultProxy(srv.address, plan) as proxy:
            replay(_log(N), *proxy.address, speed=1.0)
            for i in range(3):  # a second sender
                proxy.spoof(encode_sensor(10_000 + i, 0.0, plausible_samples(1)[0]))
            res = _collect(rx, N - 1, timeout=20.0)
            # the spoofs come after the last genuine packet: the stale results the watchdog
            # publishes then carry the counters
            spoofs_published = _counter_seen(rx, "untrusted_source", 3, timeout=5.0)
    c = svc.counters()
    print(
        f"\nproxy: dropped {proxy.dropped}, swapped {proxy.swapped}, duplicated "
        f"{proxy.duplicated}, corrupted {proxy.corrupted}; service: lost {c.lost}, "
        f"bridged {c.bridged}, reordered {c.reordered}, duplicate {c.duplicate}, "
        f"malformed {c.malformed_total}, untrusted {c.untrusted_source}, late {c.late}"
    )
    info = (proxy.dropped, proxy.swapped, proxy.corrupted, c, len(res))
    assert proxy.dropped > 0 and proxy.swapped > 0, info
    assert c.untrusted_source == 3, info
    # lost beyond the proxy's drops: the loaded machine's own socket overflows (long gaps,
    # not bridged)
    assert c.reordered >= 1 and c.bridged > 0, info
    seqs = [r.seq for r in res]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), info
    # every sample has a result (real or bridged) but for corrupted packets that were not
    # bridged (a corrupted seq field, or one at the very end)
    assert len(res) + (c.lost - c.bridged) >= N - 2 * proxy.corrupted - 2, info
    assert spoofs_published


class SlowPipeline(DummyPipeline):
    def process(self, sample: Mapping[str, float]) -> PipelineResult:
        time.sleep(0.002)
        return super().process(sample)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_RXQ_OVFL is Linux only")
def test_kernel_drops_are_counted_live(rx: socket.socket) -> None:
    svc = Service(SlowPipeline())
    vals = plausible_samples(5000, seed=2)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with UdpServer(svc, "127.0.0.1", 0, publish=rx.getsockname(), rcvbuf=4096) as srv:
            for i in range(5000):
                tx.sendto(encode_sensor(i, i * 1e-3, vals[i]), srv.address)
            time.sleep(1.0)
            res = _collect(rx, 4999, timeout=3.0)
    finally:
        tx.close()
    c = svc.counters()
    print(f"\nsmall socket buffer, slow pipeline: kernel drops {c.kernel_drops}, shed {c.shed}")
    assert c.kernel_drops > 0
    assert max(r.counter("kernel_drops") for r in res) > 0  # live, in the result packets
