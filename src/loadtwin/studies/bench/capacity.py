"""Capacity of the whole serve path: the highest sensor-packet rate ``loadtwin serve`` sustains
without lag, against the transport-only baseline (issue 15, item 3).

Each rate runs the product as a user does, three processes on 127.0.0.1:

* ``loadtwin serve`` (a fresh process: receive, decode, link, estimator, stability, weighing,
  publish, MCAP recording and the display bridge with its viser server, 30 Hz; no browser is
  connected: a cab's page renders on its own device, and on this machine a headless browser's
  software WebGL alone takes more than a core);
* ``loadtwin replay`` of a 1 kHz twin log at ``speed = rate / 1 kHz`` (its own process);
* this process receives the published result packets and reads each one's ``age`` (reception
  of the sensor datagram → its result [s], the service's own clock).

A rate *holds* when nothing was shed or dropped by the kernel, no packet was lost, and the 99th
percentile of the age is at most :data:`MAX_P99_AGE_S` (the service sheds beyond
``LinkConfig.lag_s``, 100 ms). The capacity is the highest rate of the ladder that holds with
every lower one. The baseline is the same ladder against ``Service(TransportPipeline())`` in a
fresh process (no physics, no display, no recording: :func:`transport_main`), so
``capacity / baseline`` is what the physics, display and recorder cost. Figures, never
assertions (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from loadtwin.errors import PacketError
from loadtwin.io.logs import Log, write_log
from loadtwin.realtime.packets import decode_result
from loadtwin.realtime.service import Service
from loadtwin.realtime.udp import UdpServer
from loadtwin.studies.bench.latency import TransportPipeline

__all__ = ["MAX_P99_AGE_S", "bench_capacity", "measure_capacity", "transport_main"]

MAX_P99_AGE_S = 0.05
"""A rate holds only while 99 % of the results are at most this old [s] (half the lag limit)."""

LOG_RATE_HZ = 1000.0
"""Sample rate of the replayed twin log [Hz]."""

_READY = re.compile(r"sensor packets to udp ([\d.]+):(\d+)")


class _Results:
    """Receives result packets on an ephemeral port, keeping each one's age [s]."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.address: tuple[str, int] = self.sock.getsockname()[:2]
        self.ages: list[float] = []
        self.results = 0
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="capacity-rx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._done.is_set():
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, BlockingIOError):
                continue
            except OSError:
                return
            try:
                r = decode_result(data)
            except PacketError:
                continue
            if r.is_tick:
                continue
            self.results += 1
            if math.isfinite(r.age):
                self.ages.append(r.age)

    def close(self) -> None:
        self._done.set()
        self._thread.join(1.0)
        self.sock.close()


def _start(cmd: list[str]) -> tuple[subprocess.Popen[str], tuple[str, int]]:
    """Start a server child and wait for the line that names its UDP port."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    assert proc.stdout is not None
    end = time.monotonic() + 60.0
    seen: list[str] = []
    addr: tuple[str, int] | None = None
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        m = _READY.search(line)
        if m:
            addr = (m.group(1), int(m.group(2)))
        if addr is not None and "running" in line:
            break
    if addr is None:
        proc.kill()
        raise RuntimeError("server child did not start: " + "".join(seen[-5:]).strip())
    threading.Thread(target=proc.stdout.read, daemon=True).start()  # keep its pipe drained
    return proc, addr


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        # SIGTERM, not SIGINT: a bench started in the background (nohup, `&`) passes an
        # ignored SIGINT on to its children, and both servers stop cleanly on SIGTERM
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _one_rate(
    server_cmd: list[str], stats: Path, log_path: Path, rate_hz: float, n: int
) -> dict[str, Any]:
    rx = _Results()
    proc, (host, port) = _start([*server_cmd, "--publish", f"{rx.address[0]}:{rx.address[1]}"])
    try:
        cpu0 = _cpu_s(proc.pid)
        t0 = time.perf_counter()
        sender = subprocess.run(
            [
                sys.executable,
                "-m",
                "loadtwin.cli",
                "replay",
                str(log_path),
                "--to",
                f"{host}:{port}",
                "--speed",
                repr(rate_hz / LOG_RATE_HZ),
            ],
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        wall = time.perf_counter() - t0
        cpu = _cpu_s(proc.pid) - cpu0
        end = time.perf_counter() + 2.0
        while rx.results < n and time.perf_counter() < end:
            time.sleep(0.02)
    finally:
        _stop(proc)
        rx.close()
    if sender.returncode != 0:
        raise RuntimeError(f"replay failed: {sender.stderr.strip()[-300:]}")
    c = json.loads(stats.read_text())
    ages = np.asarray(rx.ages) * 1e3
    p50, p99, mx = (
        (float(np.percentile(ages, 50)), float(np.percentile(ages, 99)), float(ages.max()))
        if ages.size
        else (math.nan, math.nan, math.nan)
    )
    shed, drops, lost = int(c.get("shed", 0)), int(c.get("kernel_drops", 0)), int(c.get("lost", 0))
    holds = shed == 0 and drops == 0 and lost == 0 and p99 <= MAX_P99_AGE_S * 1e3
    return {
        "rate_hz": rate_hz,
        "sent": n,
        "received": int(c.get("received", 0)),
        "results": rx.results,
        "shed": shed,
        "kernel_drops": drops,
        "lost": lost,
        "age_p50_ms": p50,
        "age_p99_ms": p99,
        "age_max_ms": mx,
        "server_cpu_share": cpu / wall if wall > 0 else None,
        "holds": bool(holds),
    }


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process [s] (Linux ``/proc``; NaN elsewhere)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


def _ladder(
    server_cmd: list[str], stats: Path, log: Log, rates: Sequence[float], duration_s: float
) -> dict[str, Any]:
    steps = []
    capacity = None
    with tempfile.TemporaryDirectory(prefix="loadtwin-capacity-") as tmp:
        for rate in rates:
            n = max(1, round(rate * duration_s))
            # the replayed log: n samples at 1 kHz of log time (speed = rate / 1 kHz)
            df = log.df.iloc[:n]
            if len(df) < n:  # tile a short log with continuous time
                reps = -(-n // len(log.df))
                df = log.df.loc[np.tile(log.df.index, reps)].iloc[:n].reset_index(drop=True)
                df["t"] = np.arange(n) / LOG_RATE_HZ
            path = Path(tmp) / f"replay-{int(rate)}.parquet"
            write_log(df, path, log.metadata)
            st = _one_rate(server_cmd, stats, path, float(rate), n)
            steps.append(st)
            if not st["holds"]:
                break
            capacity = float(rate)
    return {"capacity_hz": capacity, "steps": steps}


def measure_capacity(
    calibration: str | Path,
    machine: str | Path,
    log: Log,
    rates: Sequence[float],
    duration_s: float,
    *,
    baseline: bool = True,
) -> dict[str, Any]:
    """The capacity ladder of ``loadtwin serve`` (display and recorder on) and of the
    transport-only baseline; see the module docstring.

    Args:
        calibration: The ``dynamic`` calibration file serve loads.
        machine: Its machine (name or file).
        log: A 1 kHz twin log to replay (tiled when shorter than a step).
        rates: Packet rates to try, ascending [Hz]; the ladder stops at the first that fails.
        duration_s: Sending time per rate [s].
        baseline: Also run the transport-only ladder.
    """
    with tempfile.TemporaryDirectory(prefix="loadtwin-capacity-run-") as tmp:
        stats = Path(tmp) / "stats.json"
        serve = [
            sys.executable,
            "-m",
            "loadtwin.cli",
            "serve",
            "--machine",
            str(machine),
            "--calibration",
            str(calibration),
            "--udp",
            "127.0.0.1:0",
            "--http",
            "127.0.0.1:0",
            "--record",
            str(Path(tmp) / "run.mcap"),
            "--stats",
            str(stats),
        ]
        real = _ladder(serve, stats, log, rates, duration_s)
        base = None
        if baseline:
            transport = [
                sys.executable,
                "-m",
                "loadtwin.studies.bench.capacity",
                "--stats",
                str(stats),
            ]
            base = _ladder(transport, stats, log, rates, duration_s)
    cap, bcap = real["capacity_hz"], (base or {}).get("capacity_hz")
    return {
        "what": "loadtwin serve (display with no browser, MCAP recording, publish) fed by "
        "loadtwin replay, both fresh processes on 127.0.0.1",
        "holds_when": f"shed = kernel drops = lost = 0 and result age p99 <= "
        f"{MAX_P99_AGE_S * 1e3:.0f} ms",
        "duration_s": duration_s,
        "rates_hz": list(rates),
        "capacity_hz": cap,
        "steps": real["steps"],
        "baseline": "transport only: Service(TransportPipeline()) in a fresh process, no "
        "display, no recording; the same ladder and sender",
        "baseline_capacity_hz": bcap,
        "baseline_steps": (base or {}).get("steps"),
        "capacity_vs_transport": cap / bcap if cap and bcap else None,
        "ladder_top_reached": bool(real["steps"]) and real["steps"][-1]["holds"],
    }


def transport_main(argv: Sequence[str] | None = None) -> int:
    """The baseline's server child: ``Service(TransportPipeline())`` on an ephemeral UDP port
    until SIGINT or SIGTERM, then its counters as JSON to ``--stats FILE``."""
    p = argparse.ArgumentParser(prog="python -m loadtwin.studies.bench.capacity")
    p.add_argument("--stats", required=True)
    p.add_argument("--publish", required=True)
    a = p.parse_args(argv)
    host, port = a.publish.rsplit(":", 1)
    server = UdpServer(Service(TransportPipeline()), "127.0.0.1", 0, publish=(host, int(port)))
    server.start()
    h, pt = server.address
    print(f"transport: sensor packets to udp {h}:{pt}", flush=True)
    print("transport: running", flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.is_set():
        stop.wait(0.1)
    server.stop()
    Path(a.stats).write_text(json.dumps(server.service.counters().as_dict()))
    return 0


def bench_capacity(fx: Any, size: Any) -> dict[str, Any]:
    """The capacity section of ``loadtwin bench`` (the rates and duration of ``size``)."""
    return measure_capacity(
        fx.calibration_file("dynamic"),
        fx.machine,
        fx.test_log("dynamic"),
        size.capacity_rates_hz,
        size.capacity_s,
    )


if __name__ == "__main__":
    sys.exit(transport_main())
