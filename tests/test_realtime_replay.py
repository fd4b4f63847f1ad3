"""Log replay: pacing with a fake clock, batching, address parsing, the CLI entry."""

from __future__ import annotations

import importlib.util
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import loadtwin.realtime.replay as rp
from loadtwin.errors import LogFormatError
from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.realtime.packets import decode_sensor
from loadtwin.realtime.replay import load_log, parse_hostport, replay, run_replay
from realtime_helpers import plausible_samples


def log_df(n: int, dt: float, t0: float = 5.0) -> pd.DataFrame:
    df = pd.DataFrame(plausible_samples(n, seed=5), columns=list(SENSOR_NAMES))
    df.insert(0, "t", t0 + dt * np.arange(n))
    df["true_payload_mass"] = 500.0  # extra columns are ignored
    return df


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += dt


class Sink:
    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.sent: list[tuple[float, bytes]] = []

    def __call__(self, data: bytes) -> None:
        self.sent.append((self.clock.t, data))


def fake_replay(df: pd.DataFrame, **kw: object) -> tuple[rp.ReplayStats, Sink, FakeClock]:
    clk = FakeClock()
    sink = Sink(clk)
    st = replay(df, send=sink, clock=clk, sleep_fn=clk.sleep, **kw)  # type: ignore[arg-type]
    return st, sink, clk


# ------------------------------------------------------------------ parse_hostport


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("127.0.0.1:5005", ("127.0.0.1", 5005)),
        (" localhost:1 ", ("localhost", 1)),
        ("[::1]:65535", ("::1", 65535)),
    ],
)
def test_parse_hostport(text: str, expected: tuple[str, int]) -> None:
    assert parse_hostport(text) == expected


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "HOST:PORT"),
        ("127.0.0.1", "HOST:PORT"),
        (":5005", "missing host"),
        ("127.0.0.1:", "not an integer"),
        ("h:abc", "not an integer"),
        ("h:0", "1..65535"),
        ("h:70000", "1..65535"),
        ("::1:5005", "brackets"),
        ("[::1]5005", "IPv6"),
    ],
)
def test_parse_hostport_errors(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_hostport(text)


def test_parse_hostport_port_zero_allowed_on_request() -> None:
    assert parse_hostport("127.0.0.1:0", allow_port_zero=True) == ("127.0.0.1", 0)


# ------------------------------------------------------------------ pacing


def test_paced_by_log_time() -> None:
    df = log_df(100, dt=0.01)
    st, sink, _ = fake_replay(df, speed=1.0)
    assert st.sent == st.rows == 100 and st.send_errors == 0
    assert st.log_s == pytest.approx(0.99)
    pkts = [decode_sensor(d) for _, d in sink.sent]
    assert [p.seq for p in pkts] == list(range(100))
    np.testing.assert_array_equal([p.t for p in pkts], df["t"].to_numpy())
    np.testing.assert_array_equal(pkts[3].array(), df.loc[3, list(SENSOR_NAMES)].to_numpy(float))
    send_times = np.array([t for t, _ in sink.sent]) - 1000.0
    target = df["t"].to_numpy() - 5.0
    assert np.all(send_times >= target - 1e-3 - 1e-12)  # never more than `resolution` early
    assert np.all(send_times <= target + 1e-12)  # fake sleeps are exact: never late
    assert st.batches == 100


def test_speed_scales_time() -> None:
    st, sink, _ = fake_replay(log_df(101, dt=0.01), speed=4.0)
    assert sink.sent[-1][0] - 1000.0 == pytest.approx(0.25, abs=1e-3)
    assert st.wall_s == pytest.approx(0.25, abs=1e-3)


def test_fast_rows_are_batched() -> None:
    # 10 kHz log, 1 ms resolution: about 10 packets per wake-up
    st, _, clk = fake_replay(log_df(2000, dt=1e-4), speed=1.0, resolution=1e-3)
    assert st.sent == 2000
    assert 150 <= st.batches <= 250
    assert len(clk.sleeps) <= st.batches
    assert min(clk.sleeps) > 1e-3


@pytest.mark.parametrize("speed", [0.0, float("inf")])
def test_as_fast_as_possible(speed: float) -> None:
    st, _, clk = fake_replay(log_df(2500, dt=0.01), speed=speed)
    assert st.sent == 2500 and clk.sleeps == []
    assert st.batches == 3  # at most 1000 per batch


def test_start_seq_wraps() -> None:
    _, sink, _ = fake_replay(log_df(4, dt=0.01), speed=0.0, start_seq=2**32 - 2)
    assert [decode_sensor(d).seq for _, d in sink.sent] == [2**32 - 2, 2**32 - 1, 0, 1]


def test_bad_rows_are_sent_as_they_are() -> None:
    df = log_df(3, dt=0.01)
    df.loc[1, "p_arm_cap"] = np.nan
    _, sink, _ = fake_replay(df, speed=0.0)
    assert len(sink.sent) == 3


def test_stop_event() -> None:
    stop = threading.Event()
    stop.set()
    st, sink, _ = fake_replay(log_df(10, dt=0.01), stop=stop)
    assert st.sent == 0 and sink.sent == []


@pytest.mark.parametrize("speed", [-1.0, float("nan")])
def test_bad_speed(speed: float) -> None:
    with pytest.raises(ValueError, match="speed"):
        fake_replay(log_df(3, dt=0.01), speed=speed)


# ------------------------------------------------------------------ files and CLI


@pytest.fixture
def udp_sink() -> Iterator[socket.socket]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    yield s
    s.close()


def drain(s: socket.socket) -> list[bytes]:
    out = []
    try:
        while True:
            out.append(s.recv(2048))
            s.settimeout(0.2)
    except TimeoutError:
        return out


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_run_replay_over_udp(
    tmp_path: Path, udp_sink: socket.socket, suffix: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / f"log{suffix}"
    df = log_df(150, dt=0.001)
    if suffix == ".csv":
        df.to_csv(path, index=False, float_format="%.17g")
    else:
        df.to_parquet(path)
    host, port = udp_sink.getsockname()
    assert run_replay(str(path), f"{host}:{port}", speed=10.0) == 0
    got = [decode_sensor(d) for d in drain(udp_sink)]
    assert [p.seq for p in got] == list(range(150))
    assert got[-1].t == pytest.approx(df["t"].iloc[-1])
    assert "sent 150/150" in capsys.readouterr().err


def test_run_replay_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "ok.parquet"
    log_df(3, dt=0.01).to_parquet(good)
    assert run_replay(str(good), "nonsense", 1.0) == 2
    assert "HOST:PORT" in capsys.readouterr().err
    assert run_replay(str(tmp_path / "missing.parquet"), "127.0.0.1:9", 1.0) == 2
    assert run_replay(str(good), "127.0.0.1:9", -2.0) == 2
    bad = tmp_path / "bad.parquet"
    log_df(3, dt=0.01).drop(columns=["p_imp_rod"]).to_parquet(bad)
    assert run_replay(str(bad), "127.0.0.1:9", 1.0) == 2
    assert "p_imp_rod" in capsys.readouterr().err


def test_load_log_pandas_fallback(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec

    def no_logs(name: str, *a: object) -> object:
        return None if name == "loadtwin.io.logs" else real(name, *a)  # type: ignore[arg-type]

    monkeypatch.setattr(importlib.util, "find_spec", no_logs)
    df = log_df(5, dt=0.01)
    df.to_parquet(tmp_path / "a.pq")
    df.to_csv(tmp_path / "a.csv", index=False)
    assert len(load_log(tmp_path / "a.pq")) == 5
    assert len(load_log(tmp_path / "a.csv")) == 5
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(LogFormatError, match="unknown log type"):
        load_log(tmp_path / "a.txt")
    df.drop(columns=["t"]).to_csv(tmp_path / "b.csv", index=False)
    with pytest.raises(LogFormatError) as ei:
        load_log(tmp_path / "b.csv")
    assert ei.value.field == "t"
    with pytest.raises(FileNotFoundError):
        load_log(tmp_path / "nope.csv")
