"""Crash-safe recording: ``kill -9`` at random times, then every file opens with the
standard ``mcap`` reader (closed segments as they are, the live one after ``recover``), and at
most 100 ms of messages before the kill are missing. Also a full disk and ``record recover``.
"""

from __future__ import annotations

import errno
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

import pytest
from mcap.reader import make_reader

from loadtwin.cli import main
from loadtwin.realtime.packets import ResultPacket, SensorPacket
from loadtwin.realtime.recorder import McapRecorder, recover, segment_path

CHILD = r"""
import sys, time
from loadtwin.realtime.packets import ResultPacket, SensorPacket
from loadtwin.realtime.recorder import McapRecorder
rec = McapRecorder(sys.argv[1], segment_s=float(sys.argv[2]))
pkt = SensorPacket(0, 0.0, (0.0,) * 15)
res = ResultPacket(0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, (0.0, 0.0, 0.0))
print("ready", flush=True)
i = 0
while True:  # ~1 kHz of sensor + result messages until killed
    rec.record_sensor(SensorPacket(i, i * 1e-3, pkt.values))
    rec.record_result(ResultPacket(i, i * 1e-3, 1.0, 1.0, 1.0, 1.0, 1.0, (0.0, 0.0, 0.0)))
    i += 1
    time.sleep(0.001)
"""

TRIES = 20
MAX_LOST_NS = 100_000_000  # 100 ms


def _messages(path: Path) -> list[int]:
    with open(path, "rb") as f:
        return [m.log_time for _, _, m in make_reader(f).iter_messages()]


def test_kill_9_at_random_times_loses_at_most_100_ms(tmp_path: Path) -> None:
    rng = random.Random(15)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    worst = 0
    for k in range(TRIES):
        base = tmp_path / f"run{k}.mcap"
        proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(base), "0.4"],
            stdout=subprocess.PIPE,
            env=env,
            text=True,
        )
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        ready_ns = time.time_ns()  # nothing recorded before this can be missing
        time.sleep(rng.uniform(0.0, 1.2))
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        segs = sorted(tmp_path.glob(f"run{k}-*.mcap"))
        assert segs and segs[0] == segment_path(base, 0)
        last = 0
        for s in segs[:-1]:  # closed segments: the standard reader opens them as they are
            times = _messages(s)
            assert times
            last = max(last, *times)
        live = segs[-1]
        with pytest.raises(Exception):  # noqa: B017 - the live one has no footer
            _messages(live)
        out, stats = recover(live)
        times = _messages(out)
        assert len(times) == stats.messages
        if times:
            last = max(last, *times)
        lost = kill_ns - max(last, ready_ns)
        worst = max(worst, lost)
        assert lost <= MAX_LOST_NS, f"try {k}: {lost / 1e6:.1f} ms lost ({len(segs)} segments)"
    print(f"\nkill -9, {TRIES} tries: at most {worst / 1e6:.1f} ms of messages lost")


class FullDisk:
    """A binary stream that fails with ENOSPC after ``room`` bytes."""

    def __init__(self, room: int) -> None:
        self.room = room
        self.n = 0

    def write(self, b: bytes) -> int:
        if self.n + len(b) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.n += len(b)
        return len(b)

    def tell(self) -> int:
        return self.n

    def flush(self) -> None:
        return None


def test_full_disk_stops_the_recorder_cleanly() -> None:
    stream: IO[bytes] = FullDisk(20_000)  # type: ignore[assignment]
    rec = McapRecorder(stream, flush_s=1e-9)
    res = ResultPacket(0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, (0.0, 0.0, 0.0))
    with pytest.raises(OSError) as ei:
        for i in range(10_000):
            rec.record_result(res)
            rec.record_sensor(SensorPacket(i, 0.0, (0.0,) * 15))
    assert ei.value.errno == errno.ENOSPC and rec.error is not None
    with pytest.raises(OSError):
        rec.record_result(res)
    rec.close()  # no crash at shutdown
    rec.close()


def test_full_disk_in_the_server_shows_a_fault_and_serving_goes_on() -> None:
    import socket

    from loadtwin.realtime.link import LinkConfig
    from loadtwin.realtime.packets import Fault, decode_result, encode_sensor
    from loadtwin.realtime.service import Service
    from loadtwin.realtime.udp import UdpServer
    from realtime_helpers import DummyPipeline, plausible_samples

    vals = plausible_samples(600, seed=1)
    rec = McapRecorder(FullDisk(30_000), flush_s=1e-9)  # type: ignore[arg-type]
    svc = Service(DummyPipeline(), link=LinkConfig(lag_s=60, max_age_s=60))
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    got = []
    try:
        with UdpServer(svc, "127.0.0.1", 0, publish=rx.getsockname(), recorder=rec) as srv:
            for i in range(600):
                tx.sendto(encode_sensor(i, 1e-3 * i, vals[i]), srv.address)
                if i % 20 == 0:
                    time.sleep(0.003)
            end = time.monotonic() + 10
            while (not got or got[-1].seq < 599) and time.monotonic() < end:
                try:
                    r = decode_result(rx.recv(512))
                except TimeoutError:
                    continue
                if not r.is_tick:
                    got.append(r)
            assert srv.recorder is None
    finally:
        rx.close()
        tx.close()
    assert got[-1].seq == 599 and svc.counters().accepted == 600  # served to the end
    assert Fault.RECORDER not in got[0].faults and Fault.RECORDER in got[-1].faults
    assert got[-1].counter("recorder_errors") == 1 and svc.counters().recorder_errors == 1


def test_record_recover_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "live.mcap"
    rec = McapRecorder(p, flush_s=1e-9)
    for i in range(50):
        rec.record_sensor(SensorPacket(i, i * 1e-3, (0.0,) * 15))
    rec.abort()  # as after a crash: no footer
    with p.open("ab") as f:
        f.write(b"\x05\x40\x00")  # and a torn record at the end
    assert main(["record", "recover", str(p), "-o", str(tmp_path / "ok.mcap")]) == 0
    assert len(_messages(tmp_path / "ok.mcap")) == 50
    assert "50 messages" in capsys.readouterr().out
    (tmp_path / "text.mcap").write_text("not mcap")
    assert main(["record", "recover", str(tmp_path / "text.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert main(["record", "recover", str(tmp_path / "missing.mcap")]) == 2
