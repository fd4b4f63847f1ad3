"""The ``serve``, ``replay`` and ``demo`` commands: CLI wiring, results over UDP, clean stops.

Uses the real twin and the real estimator (a calibration from a 30 s twin calibration run,
made once per module); no browser here (``test_e2e_browser.py`` drives one).
"""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from loadtwin.cli import main
from loadtwin.commands.demo import demo_calibration, heavy_scenario
from loadtwin.commands.serve import load_estimator, start_service
from loadtwin.machine import load_machine
from loadtwin.realtime.packets import Status, decode_result
from loadtwin.realtime.pipeline import AssessmentPipeline

pytest.importorskip("mujoco")

MACHINE = load_machine()


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from loadtwin.estimation import make_estimator
    from loadtwin.twin import simulate

    d = tmp_path_factory.mktemp("serve")
    cal = simulate("calibration", MACHINE, seed=0, duration=30.0)
    make_estimator("dynamic", MACHINE).calibrate(cal.df, 0.0).save(d / "cal.json")
    simulate("tuerlinckx2025", MACHINE, seed=0, duration=4.0).write(d / "known.parquet")
    return {"cal": d / "cal.json", "log": d / "known.parquet", "dir": d}


class Receiver:
    """A UDP socket collecting result packets in a thread."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.results: list[Any] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.sock.getsockname()[1]}"

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                self.results.append(decode_result(self.sock.recv(256)))
            except TimeoutError:
                continue

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver()
    try:
        yield r
    finally:
        r.close()


def test_load_estimator_is_the_streaming_contract(runs: dict[str, Path]) -> None:
    est = load_estimator(runs["cal"], MACHINE)
    row = est.update(
        {
            "t": 0.0,
            "pitch": 0.0,
            "arm_angle": 0.0,
            "implement_angle": 0.0,
            "p_arm_cap": 5e6,
            "p_arm_rod": 1e6,
            "p_imp_cap": 2e6,
            "p_imp_rod": 1e6,
        }
    )
    assert {"payload_mass", "payload_mass_mvrms", "payload_sigma", "valid"} <= set(row)


def test_serve_cli_replay_cli_publish(
    runs: dict[str, Path],
    receiver: Receiver,
    free_udp_port: int,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``loadtwin serve`` (no display) answers every packet ``loadtwin replay`` sends, or
    sheds it when it falls more than 0.1 s behind (counted; on a loaded test machine)."""
    codes: list[int] = []
    rec = tmp_path / "run.mcap"
    argv = [
        "serve",
        "--calibration",
        str(runs["cal"]),
        "--udp",
        f"127.0.0.1:{free_udp_port}",
        "--publish",
        receiver.address,
        "--no-display",
        "--record",
        str(rec),
        "--duration",
        "8",
    ]
    th = threading.Thread(target=lambda: codes.append(main(argv)))
    th.start()
    time.sleep(1.0)  # the service binds
    assert (
        main(["replay", str(runs["log"]), "--to", f"127.0.0.1:{free_udp_port}", "--speed", "1"])
        == 0
    )
    th.join(15.0)
    assert codes == [0]
    out = capsys.readouterr()
    assert f"sensor packets to udp 127.0.0.1:{free_udp_port}" in out.out
    assert "operator display" not in out.out
    assert re.search(r"received 4000, accepted 4000, malformed 0", out.out), out.out
    assert "sent 4000/4000 packets" in out.err
    res = [r for r in receiver.results if not r.is_tick]
    shed = int(re.search(r"shed (\d+)", out.out)[1])  # type: ignore[index]
    seqs = [r.seq for r in res]
    assert len(res) + shed == 4000 and seqs == sorted(set(seqs)) and seqs[-1] == 3999
    assert res[-1].counter("shed") == shed and res[-1].counter("received") == 4000
    for r in res:  # behind or not: nothing older than 0.2 s is shown with a status
        assert r.age <= 0.2 or r.status is Status.UNKNOWN
    late = [r for r in res if r.t > 2.0]
    if shed:  # a loaded machine: the pipeline could not keep up with 1 kHz; checked above
        return
    assert all(r.status is not Status.UNKNOWN for r in late)
    assert all(abs(r.payload_mvrms - 475.0) < 3 * r.payload_sigma for r in late)
    assert all(math.isfinite(r.allowable_kg) and r.cog[2] > 0.5 for r in late)
    assert (tmp_path / "run-0000.mcap").stat().st_size > 10_000


def test_serve_prints_display_url_and_binds_localhost(runs: dict[str, Path]) -> None:
    with start_service(
        MACHINE, load_estimator(runs["cal"], MACHINE), udp=("127.0.0.1", 0), http=("127.0.0.1", 0)
    ) as s:
        assert s.udp_address[0] == "127.0.0.1"
        assert s.url is not None and s.url.startswith("http://127.0.0.1:")
        assert isinstance(s.pipeline, AssessmentPipeline) and s.bridge is not None
    assert not s.server.running


def test_serve_bad_arguments(runs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--calibration", str(runs["dir"] / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err
    assert main(["serve", "--calibration", str(runs["cal"]), "--udp", "nonsense"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["serve", "--calibration", str(runs["cal"]), "--rule", "nope"])


def _start(argv: list[str], env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "loadtwin.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        # a child that does not exit can be made to print every thread's stack (SIGABRT)
        env={**os.environ, "PYTHONFAULTHANDLER": "1", **(env or {})},
        # Ctrl-C as from a terminal: a test run launched in the background (nohup, `&`, CI
        # runners) hands its children an ignored SIGINT, which Python keeps, and the child
        # then never sees the Ctrl-C these tests send (seen in a background full run)
        preexec_fn=_default_sigint,
    )


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


STOP_S = 60.0
"""Longest wait for a process to exit after SIGINT [s]. Idle it takes ~0.1 s; the bound is
generous for a loaded 2-core machine, and an overrun shows where the child hangs."""


def _communicate_after_stop(proc: subprocess.Popen[str]) -> str:
    """Wait for the stopped child; past :data:`STOP_S`, dump its threads' stacks and fail."""
    t0 = time.monotonic()
    try:
        out, _ = proc.communicate(timeout=STOP_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)  # faulthandler prints every thread's traceback
        out = _communicate_after_stop(proc)
        raise AssertionError(f"no exit {STOP_S:.0f} s after SIGINT; its threads:\n{out}") from None
    print(f"exited {time.monotonic() - t0:.2f} s after SIGINT")
    return out


def _wait_for(proc: subprocess.Popen[str], pattern: str, timeout: float) -> list[str]:
    """Lines of stdout until one matches ``pattern``."""
    assert proc.stdout is not None
    lines: list[str] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if re.search(pattern, line):
            return lines
    proc.kill()
    raise AssertionError(f"{pattern!r} not seen in: {''.join(lines)}")


def test_serve_ctrl_c_stops_cleanly(runs: dict[str, Path], free_port: int) -> None:
    proc = _start(
        [
            "serve",
            "--calibration",
            str(runs["cal"]),
            "--udp",
            "127.0.0.1:0",
            "--http",
            f"127.0.0.1:{free_port}",
        ]
    )
    try:
        lines = _wait_for(proc, r"running \(Ctrl-C to stop\)", 60.0)
        assert any(f"operator display at http://127.0.0.1:{free_port}/" in x for x in lines)
        proc.send_signal(signal.SIGINT)
        out = _communicate_after_stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "interrupted, stopping" in out and "received 0" in out
    assert "Traceback" not in out


TAIL = 300
"""Packets the demo's service may leave unprocessed at its stop: 0.3 s at 1 kHz (in flight,
queued; the loaded CI run that set this left 106)."""


def _demo_counts(out: str) -> tuple[int, int, int]:
    m = re.search(r"twin sent (\d+) packets; received (\d+), accepted (\d+)", out)
    assert m, out
    sent, received, accepted = (int(g) for g in m.groups())
    return sent, received, accepted


def test_demo_runs_by_itself_and_stops_on_ctrl_c(tmp_path: Path, free_port: int) -> None:
    """A fresh cache: the demo calibrates, then serves its whole ``--duration`` (the set-up
    not counted) and stops by itself; a second start uses the cache and Ctrl-C ends it."""
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    argv = ["demo", "--http", f"127.0.0.1:{free_port}", "--udp", "127.0.0.1:0"]
    proc = _start([*argv, "--no-browser-wait", "--duration", "5"], env)
    try:
        # the calibration alone takes longer than the duration (tens of seconds here)
        out, _ = proc.communicate(timeout=150.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "calibration saved to" in out and str(tmp_path / "cache" / "loadtwin") in out
    assert f"operator display at http://127.0.0.1:{free_port}/" in out
    assert "loading a truck: five buckets" in out
    sent, received, accepted = _demo_counts(out)
    # ~1 kHz for the 5 s after the display is up, less the twin's start (a model compile, up
    # to a few seconds on a loaded machine); the packets in flight or queued at the stop are
    # not processed: a time's worth, not a share (106 = 0.1 s seen in a loaded CI run)
    assert 1500 < sent < 5300 and sent - TAIL <= accepted <= received <= sent, out
    assert "Traceback" not in out
    assert len(list((tmp_path / "cache" / "loadtwin").glob("demo-calibration-*.json"))) == 1

    proc = _start([*argv, "--no-browser-wait", "--duration", "60"], env)
    try:
        lines = _wait_for(proc, r"loading a truck: five buckets", 60.0)
        assert "calibrating" not in "".join(lines)  # the cache
        time.sleep(3.0)
        proc.send_signal(signal.SIGINT)
        out = _communicate_after_stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "interrupted, stopping" in out and "Traceback" not in out
    sent, received, accepted = _demo_counts(out)
    assert sent > 1500 and sent - TAIL <= accepted <= received <= sent, out


def test_demo_calibration_is_cached(tmp_path: Path) -> None:
    said: list[str] = []
    p1 = demo_calibration(MACHINE, directory=tmp_path, duration=30.0, log=said.append)
    assert any("calibrating" in s for s in said)
    said.clear()
    p2 = demo_calibration(MACHINE, directory=tmp_path, duration=30.0, log=said.append)
    assert p1 == p2 and said == [] and MACHINE.hash in p1.name
    p1.write_text("{}")  # a broken cache file is replaced
    p3 = demo_calibration(MACHINE, directory=tmp_path, duration=30.0, log=said.append)
    assert p3 == p1 and any("unusable" in s for s in said)
    load_estimator(p3, MACHINE)


def test_demo_heavy_segment_is_a_valid_scenario() -> None:
    sc = heavy_scenario(2400.0)
    assert sc.payload == 2400.0 and not sc.start_loaded
    assert sc.initial_arm == -0.6 and sc.duration == pytest.approx(46.0)


def test_benchmark_latency_1khz(runs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    """Round trip over UDP at 1 kHz with the real pipeline (printed; no timing assertion).

    ``measure_latency``'s samples jitter every channel, the attitude too, so the stability
    helper's polygon cache misses on every packet: the worst case for the pipeline. How many
    packets are answered depends on the machine's load (a service that falls behind sheds);
    what must hold on any machine is the accounting: every packet sent is answered, or counted
    as shed or as dropped by the kernel, and none is both.
    """
    from loadtwin.realtime import Service
    from loadtwin.studies.bench.roundtrip import measure_latency

    def factory() -> Service:
        return Service(AssessmentPipeline(MACHINE, load_estimator(runs["cal"], MACHINE)))

    st = measure_latency(factory, rate_hz=1000.0, duration_s=2.0, drain_s=10.0)
    c = st.counters
    with capsys.disabled():
        print(
            f"\n[benchmark] serve round trip at 1 kHz, real pipeline: p50 {st.p50_ms:.2f} ms, "
            f"p99 {st.p99_ms:.2f} ms, max {st.max_ms:.1f} ms, {st.received}/{st.sent} "
            f"answered, {c.shed} shed, {c.kernel_drops} dropped by the kernel, "
            f"process CPU {st.cpu_share:.0%} of a core"
        )
    assert st.received > 0
    assert c.received + c.kernel_drops == st.sent
    assert c.accepted == c.received and c.lost == c.kernel_drops
    assert st.received + c.shed == c.accepted


def test_serve_sighup_stops_cleanly_and_writes_stats(runs: dict[str, Path], tmp_path: Path) -> None:
    stats = tmp_path / "stats.json"
    proc = _start(
        [
            "serve",
            "--calibration",
            str(runs["cal"]),
            "--udp",
            "127.0.0.1:0",
            "--no-display",
            "--stats",
            str(stats),
            "--stats-every",
            "0.3",
        ]
    )
    try:
        _wait_for(proc, r"running", 60.0)
        time.sleep(1.0)
        assert stats.exists()  # the periodic write
        proc.send_signal(signal.SIGHUP)
        out = _communicate_after_stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "interrupted, stopping" in out and "Traceback" not in out
    assert out.count("received 0, accepted 0") >= 2  # periodic log line and the summary
    import json

    doc = json.loads(stats.read_text())
    assert doc["received"] == 0 and "kernel_drops" in doc and "auth" in doc["malformed"]


def test_serve_refuses_remote_and_taken_ports(
    runs: dict[str, Path], free_udp_port: int, capsys: pytest.CaptureFixture[str]
) -> None:
    cal = ["serve", "--calibration", str(runs["cal"]), "--no-display", "--duration", "0.1"]
    assert main([*cal, "--udp", "0.0.0.0:0"]) == 1
    assert "0.0.0.0 (--udp) is not a loopback address" in capsys.readouterr().err
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", free_udp_port))
        assert main([*cal, "--udp", f"127.0.0.1:{free_udp_port}"]) == 1
    err = capsys.readouterr().err
    assert f"cannot bind udp 127.0.0.1:{free_udp_port} (--udp)" in err
