"""UdpServer end to end on 127.0.0.1 (ephemeral ports), and the latency probe."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from loadtwin.errors import PacketError
from loadtwin.realtime.link import LinkConfig
from loadtwin.realtime.packets import Fault, ResultPacket, Status, decode_result, encode_sensor
from loadtwin.realtime.recorder import RESULTS_TOPIC, SENSORS_TOPIC, McapRecorder
from loadtwin.realtime.service import Service, ServiceUpdate
from loadtwin.realtime.stream import SensorWatchdog, SequenceTracker
from loadtwin.realtime.udp import UdpServer
from loadtwin.studies.bench.roundtrip import measure_latency
from realtime_helpers import DummyPipeline, plausible_samples

VALS = plausible_samples(400, seed=11)


def pkt(i: int) -> bytes:
    return encode_sensor(i, 0.001 * i, VALS[i])


@pytest.fixture
def rx() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.1)
    yield s
    s.close()


@pytest.fixture
def tx() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield s
    s.close()


def receive(rx: socket.socket, n: int, timeout: float = 5.0) -> list[ResultPacket]:
    """Up to n non-tick results (tick results are skipped)."""
    out: list[ResultPacket] = []
    end = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        try:
            r = decode_result(rx.recv(2048))
        except TimeoutError:
            continue
        if not r.is_tick:
            out.append(r)
    return out


def make_service() -> Service:
    # no shedding: these tests count every packet, on a machine that may be loaded
    return Service(
        DummyPipeline(),
        SensorWatchdog(),
        SequenceTracker(),
        link=LinkConfig(lag_s=60, max_age_s=60),
    )


def test_end_to_end_200_packets_with_malformed_interleaved(
    rx: socket.socket, tx: socket.socket, tmp_path: Path
) -> None:
    bad = {
        20: b"",
        50: b"hello",
        100: encode_sensor(100, math.nan, VALS[0]),
        150: b"NOPE" + pkt(0)[4:],
        175: pkt(0)[:-1],
        199: pkt(0)[:4] + struct.pack("<H", 7) + pkt(0)[6:],
    }
    updates: list[ServiceUpdate] = []
    svc = make_service()
    rec = McapRecorder(tmp_path / "e2e.mcap")
    host, port = rx.getsockname()
    with UdpServer(
        svc, "127.0.0.1", 0, publish=f"{host}:{port}", on_result=updates.append, recorder=rec
    ) as srv:
        assert srv.running and srv.address[0] == "127.0.0.1" and srv.address[1] > 0
        for i in range(200):
            if i in bad:
                tx.sendto(bad[i], srv.address)
            tx.sendto(pkt(i), srv.address)
            if i % 25 == 0:
                time.sleep(0.002)  # let the loopback breathe: this is not a load test
        results = receive(rx, 200)
    rec.close()
    assert not srv.running
    assert [r.seq for r in results] == list(range(200))
    assert all(r.status is Status.OK and r.faults == Fault.NONE for r in results)
    assert results[7].payload_mass == pytest.approx(VALS[7][11] / 1e4)
    c = svc.counters()
    assert c.received == 206 and c.accepted == 200 and c.malformed_total == 6
    assert dict(c.malformed) == {
        "size": 2,
        "magic": 2,
        "version": 1,
        "nan": 1,
        "range": 0,
        "auth": 0,
    }
    assert len([u for u in updates if not u.result.is_tick]) == 200
    with open(tmp_path / "e2e.mcap", "rb") as fh:
        counts = {SENSORS_TOPIC: 0, RESULTS_TOPIC: 0}
        for _, ch, _ in make_reader(fh).iter_messages():
            counts[ch.topic] += 1
    assert counts[SENSORS_TOPIC] == 200 and counts[RESULTS_TOPIC] == len(updates)


def test_silent_sensor_published_as_stale_without_packets(
    rx: socket.socket, tx: socket.socket
) -> None:
    ticks: list[ServiceUpdate] = []
    got = threading.Event()

    def on_result(u: ServiceUpdate) -> None:
        if u.result.is_tick:
            ticks.append(u)
            got.set()

    with UdpServer(
        make_service(), "127.0.0.1", 0, publish=rx.getsockname(), on_result=on_result
    ) as srv:
        for i in range(20):
            tx.sendto(pkt(i), srv.address)
        assert len(receive(rx, 20)) == 20
        t_last = time.monotonic()
        assert got.wait(5.0)
        waited = time.monotonic() - t_last
        r = None
        while r is None or not r.is_tick:
            r = decode_result(rx.recv(2048))
    # deadline-driven: not before the 0.2 s timeout; the upper bound is loose on purpose
    # (the exact 200 ms behaviour is tested with injected clocks in test_realtime_service)
    assert 0.15 < waited < 2.0
    assert r.status is Status.UNKNOWN and r.faults & Fault.STALE and r.seq == 19
    assert ticks[0].sensor is None


def test_serve_forever_and_stop_from_another_thread() -> None:
    srv = UdpServer(make_service(), "127.0.0.1", 0, tick=0.01)
    th = threading.Thread(target=srv.serve_forever)
    th.start()
    time.sleep(0.05)
    srv.stop()
    th.join(2.0)
    assert not th.is_alive()
    with pytest.raises(RuntimeError):
        srv.start()


def test_callback_errors_do_not_stop_the_server(rx: socket.socket, tx: socket.socket) -> None:
    def bad_callback(u: ServiceUpdate) -> None:
        raise RuntimeError("display bug")

    with UdpServer(
        make_service(), "127.0.0.1", 0, publish=rx.getsockname(), on_result=bad_callback
    ) as srv:
        for i in range(5):
            tx.sendto(pkt(i), srv.address)
        assert len(receive(rx, 5)) == 5
    assert srv.callback_errors == 5


def test_bad_publish_address() -> None:
    with pytest.raises(ValueError, match="HOST:PORT"):
        UdpServer(make_service(), "127.0.0.1", 0, publish="localhost")


def test_measure_latency_smoke() -> None:
    stats = measure_latency(make_service, rate_hz=500.0, duration_s=0.2)
    assert stats.sent == 100
    assert stats.received > 0
    assert stats.received <= stats.sent
    assert math.isfinite(stats.p50_ms) and stats.p50_ms <= stats.p99_ms <= stats.max_ms
    assert stats.cpu_share >= 0.0


def test_results_decode_as_packets(rx: socket.socket, tx: socket.socket) -> None:
    with UdpServer(make_service(), "127.0.0.1", 0, publish=rx.getsockname()) as srv:
        tx.sendto(pkt(0), srv.address)
        (r,) = receive(rx, 1)
    with pytest.raises(PacketError):
        decode_result(pkt(0))
    assert r.seq == 0
