"""Replay a sensor log as UDP sensor packets, paced by the log's timestamps.

Row ``i`` of the log is sent as a sensor packet with ``seq = start_seq + i`` at wall time
``start + (t[i] - t[0]) / speed``. Pacing follows an absolute schedule on
``time.perf_counter`` (no drift); the sender sleeps only when the next row is more than
``resolution`` (default 1 ms, about what ``time.sleep`` can honour) ahead, and otherwise sends
every row due within ``resolution`` in one batch, so logs sampled faster than the scheduler
can wake are replayed at the right average rate. ``speed`` 0 or ``inf`` sends as fast as
possible (a receiver's socket buffer may then overflow and drop packets).

Rows are sent as they are: a log row with NaN or an out-of-range value becomes a packet the
receiver rejects and counts, exactly as a faulty sender would.

``run_replay`` is the entry point behind ``loadtwin replay LOG --to HOST:PORT --speed X``.
Logs are read with ``loadtwin.io.logs.read_log`` when that module exists; otherwise Parquet
(``.parquet``/``.pq``) or CSV is read directly with pandas and only the required columns
(``t`` and ``SENSOR_NAMES``) are checked.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from loadtwin.errors import LoadtwinError, LogFormatError
from loadtwin.io.schema import REQUIRED_COLUMNS, SENSOR_NAMES
from loadtwin.realtime.packets import SEQ_MOD, encode_sensor
from loadtwin.realtime.udp import parse_hostport

__all__ = ["ReplayStats", "load_log", "parse_hostport", "replay", "run_replay"]

_MAX_BATCH = 1000  # rows sent per wake-up at most, so a stop request is seen promptly


@dataclass(frozen=True)
class ReplayStats:
    """What a replay did.

    Attributes:
        rows: Rows in the log.
        sent: Packets sent.
        send_errors: Packets the OS refused to send.
        batches: Wake-ups that sent at least one packet.
        wall_s: Wall time of the replay [s].
        log_s: Time span of the log replayed, ``t[last] - t[0]`` [s].
    """

    rows: int
    sent: int
    send_errors: int
    batches: int
    wall_s: float
    log_s: float


def load_log(path: str | Path) -> pd.DataFrame:
    """Read a log into a DataFrame with at least the columns ``t`` and ``SENSOR_NAMES``.

    Raises:
        FileNotFoundError: No such file.
        LogFormatError: Unknown file type or a required column is missing.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such log file")
    if importlib.util.find_spec("loadtwin.io.logs") is not None:
        read_log = importlib.import_module("loadtwin.io.logs").read_log
        obj = read_log(p)
        df = obj
        for attr in ("df", "data", "frame"):  # read_log may wrap the frame with metadata
            if not isinstance(df, pd.DataFrame):
                df = getattr(obj, attr, None)
        if not isinstance(df, pd.DataFrame):
            raise LogFormatError(f"read_log returned {type(obj).__name__}", path=p)
    elif p.suffix.lower() in (".parquet", ".pq"):
        df = pd.read_parquet(p)
    elif p.suffix.lower() == ".csv":
        df = pd.read_csv(p)
    else:
        raise LogFormatError("unknown log type (expected .parquet, .pq or .csv)", path=p)
    for col in REQUIRED_COLUMNS:
        if col not in df.columns:
            raise LogFormatError("required column missing", path=p, field=col)
    return df


def replay(
    log: pd.DataFrame | str | Path,
    host: str = "127.0.0.1",
    port: int = 5005,
    speed: float = 1.0,
    *,
    start_seq: int = 0,
    resolution: float = 1e-3,
    stop: threading.Event | None = None,
    send: Callable[[bytes], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
    sleep_fn: Callable[[float], None] = time.sleep,
) -> ReplayStats:
    """Stream a log as sensor packets to ``host:port``, paced by its ``t`` column / ``speed``.

    Args:
        log: DataFrame with columns ``t`` [s] and ``SENSOR_NAMES`` (SI), or a log file path.
        host, port: Destination.
        speed: Replay speed factor (2.0 = twice as fast); 0 or ``inf``: as fast as possible.
        start_seq: Sequence number of the first row (wraps modulo 2**32).
        resolution: Shortest sleep worth taking [s]; rows due sooner are sent in a batch.
        stop: Set it (from another thread) to end the replay early.
        send: Send function for tests; default: a UDP socket to ``host:port``.
        clock, sleep_fn: Injectable for tests.

    Raises:
        ValueError: ``speed`` negative or NaN.
    """
    if math.isnan(speed) or speed < 0.0:
        raise ValueError(f"speed must be >= 0 (0 or inf: as fast as possible), got {speed}")
    df = log if isinstance(log, pd.DataFrame) else load_log(log)
    t = df["t"].to_numpy(dtype=np.float64)
    vals = np.ascontiguousarray(df[list(SENSOR_NAMES)].to_numpy(dtype=np.float64))
    n = len(t)
    fast = speed == 0.0 or math.isinf(speed)
    finite = np.isfinite(t)
    t0 = float(t[finite][0]) if finite.any() else 0.0
    log_s = float(t[finite][-1] - t0) if finite.any() else 0.0
    # rows with a non-finite t are sent as soon as they come up
    offsets = np.zeros(n) if fast else np.where(finite, (t - t0) / speed, -np.inf)
    sock: socket.socket | None = None
    if send is None:
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        addr = (host, port)

        def send(data: bytes) -> None:
            assert sock is not None
            sock.sendto(data, addr)

    sent = errors = batches = 0
    start = clock()
    i = 0
    try:
        while i < n:
            if stop is not None and stop.is_set():
                break
            now = clock() - start
            wait = offsets[i] - now
            if wait > resolution:
                sleep_fn(wait)
                continue
            horizon = now + resolution
            j = i
            while j < n and j - i < _MAX_BATCH and (fast or offsets[j] <= horizon):
                try:
                    send(encode_sensor((start_seq + j) % SEQ_MOD, t[j], vals[j]))
                    sent += 1
                except OSError:
                    errors += 1
                j += 1
            batches += 1
            i = j
    finally:
        if sock is not None:
            sock.close()
    return ReplayStats(
        rows=n, sent=sent, send_errors=errors, batches=batches, wall_s=clock() - start, log_s=log_s
    )


def run_replay(path: str, to: str, speed: float) -> int:
    """CLI entry: replay log ``path`` to ``to`` (``'HOST:PORT'``) at ``speed``.

    Prints one summary line (or the error) to stderr.

    Returns:
        Exit code: 0 done, 1 network error, 2 bad arguments or log, 130 interrupted.
    """
    try:
        host, port = parse_hostport(to)
        if math.isnan(speed) or speed < 0.0:
            raise ValueError(f"--speed must be >= 0 (0 or inf: as fast as possible), got {speed}")
        df = load_log(path)
    except (ValueError, OSError, LoadtwinError) as e:
        print(f"loadtwin replay: {e}", file=sys.stderr)
        return 2
    try:
        st = replay(df, host, port, speed)
    except KeyboardInterrupt:
        print("loadtwin replay: interrupted", file=sys.stderr)
        return 130
    except OSError as e:
        print(f"loadtwin replay: {e}", file=sys.stderr)
        return 1
    print(
        f"loadtwin replay: sent {st.sent}/{st.rows} packets to {host}:{port} "
        f"({st.log_s:.3f} s of log in {st.wall_s:.3f} s, {st.send_errors} send errors)",
        file=sys.stderr,
    )
    return 1 if st.send_errors else 0
