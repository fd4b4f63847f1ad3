"""A CAN bus as the service's sensor source, and a log replayed as CAN frames (python-can).

:class:`CanServer` is the CAN counterpart of :class:`~loadtwin.realtime.udp.UdpServer`: a thread
reads frames from a python-can bus (``interface`` is the kind of bus: ``socketcan``,
``virtual``, ``pcan``, ...; ``channel`` its name: ``can0``), decodes them with a
:class:`~loadtwin.io.can.CanCodec` (DBC + map file), fuses them into samples
(:class:`~loadtwin.io.fusion.Fuser`, one per ``sample_on`` frame, stamped with that frame's
timestamp) and hands each sample to :meth:`Service.handle_packet
<loadtwin.realtime.service.Service.handle_packet>` as a sensor packet with a sequence number
of its own. A channel that is missing, stale (older than its timeout), NaN (J1939 error /
not-available code) or outside its schema range is sent as NaN and flagged: the result is
status unknown with ``Fault.STALE`` and the channel's bit in ``fault_channels``. Frames older
than the newest one are dropped and counted (``out_of_order``), unless older by more than
:data:`RESTART_AFTER`: that is the sender starting again (every value is forgotten, counted in
``restarts``; the pipeline resets itself on the time going back). Results are published over UDP,
recorded and passed to the display exactly as the UDP server does, and the watchdog tick runs
between frames (a silent bus turns the status stale within the watchdog timeout).

:func:`replay_can` sends a log as frames (:meth:`CanCodec.frames`: each message at its cycle
time), paced by the log's ``t`` / ``speed``; every frame carries the log time as its timestamp
(a ``virtual`` bus opened with ``preserve_timestamps`` hands it on, so a receiver in the same
process fuses exactly the log's times; real buses stamp on reception).
"""

from __future__ import annotations

import contextlib
import logging
import math
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from loadtwin.errors import LoadtwinError
from loadtwin.io.can import CanCodec
from loadtwin.io.channelmap import load_map
from loadtwin.io.fusion import FusedSample
from loadtwin.io.schema import SENSOR_CHANNELS, SENSOR_NAMES
from loadtwin.realtime.packets import SEQ_MOD, SensorPacket
from loadtwin.realtime.replay import load_log

if TYPE_CHECKING:
    from loadtwin.realtime.recorder import McapRecorder
    from loadtwin.realtime.service import Service, ServiceUpdate

__all__ = ["CanInput", "CanReplayStats", "CanServer", "open_bus", "replay_can", "run_can_replay"]

log = logging.getLogger(__name__)

RESTART_AFTER = 1.0
"""A frame this much older than the newest [s] is the sender restarting, not a late frame."""

_LO = tuple(c.lo for c in SENSOR_CHANNELS)
_HI = tuple(c.hi for c in SENSOR_CHANNELS)


def open_bus(interface: str, channel: str, bitrate: int | None = None, **kwargs: Any) -> Any:
    """A python-can bus: ``can.Bus(interface=..., channel=..., bitrate=...)``.

    A ``virtual`` bus (in-process, for tests and demos) is opened with
    ``preserve_timestamps=True`` and no bitrate.

    Raises:
        OSError: The interface cannot be opened (python-can's error in the message).
    """
    import can

    kw = dict(kwargs)
    if interface == "virtual":
        kw.setdefault("preserve_timestamps", True)
    elif bitrate is not None:
        kw.setdefault("bitrate", bitrate)
    try:
        return can.Bus(interface=interface, channel=channel, **kw)
    except (can.CanError, ValueError, ImportError, OSError) as e:
        raise OSError(f"cannot open CAN interface {interface!r} channel {channel!r}: {e}") from e


@dataclass
class CanInput:
    """What ``--can-interface --can-channel --dbc --map`` name; :meth:`open` builds it.

    Attributes:
        interface: python-can interface (``socketcan``, ``virtual``, ...).
        channel: Bus name (``can0``; any name for ``virtual``).
        dbc: DBC file (``'reference'``: the shipped one).
        map: Map file with a ``[can]`` section (``'reference-can'``: the shipped one).
    """

    interface: str
    channel: str
    dbc: str | Path = "reference"
    map: str | Path = "reference-can"

    def codec(self) -> CanCodec:
        """The DBC + map codec (errors name the map file's line)."""
        return CanCodec(self.dbc, load_map(self.map))


class CanServer:
    """Serve a :class:`Service` from a CAN bus; see the module docstring.

    Args:
        service: The service core.
        bus: A python-can bus (closed by :meth:`stop` when ``own_bus``).
        codec: DBC + map.
        publish: Where to send result packets over UDP, or None.
        on_result: Called with each update (in the server thread).
        recorder: Records each update; closed by its owner.
        tick: Longest wait between watchdog checks [s].
        clock: Monotonic receiver clock [s].
        own_bus: Shut the bus down on :meth:`stop`.
        name: How :attr:`address` names the bus.

    Attributes:
        frames: Frames received; ``unknown``: of ids not in the map.
        samples: Samples handed to the service.
        faulted_samples: Samples with a channel flagged.
        latency_max: Largest age of each channel's value in a sample [s].
        publish_errors, callback_errors: As :class:`~loadtwin.realtime.udp.UdpServer`.
    """

    def __init__(
        self,
        service: Service,
        bus: Any,
        codec: CanCodec,
        *,
        publish: tuple[str, int] | None = None,
        on_result: Callable[[ServiceUpdate], None] | None = None,
        recorder: McapRecorder | None = None,
        tick: float = 0.02,
        clock: Callable[[], float] = time.monotonic,
        own_bus: bool = True,
        name: str = "can",
    ) -> None:
        self.service = service
        self.bus = bus
        self.codec = codec
        self.fuser = codec.fuser(strict=False, restart_after=RESTART_AFTER)
        self.publish = publish
        self.on_result = on_result
        self.recorder = recorder
        self.tick = tick
        self.clock = clock
        self.own_bus = own_bus
        self.name = name
        self.frames = self.unknown = self.samples = self.faulted_samples = 0
        self.latency_max = dict.fromkeys(SENSOR_NAMES, math.nan)
        self.last_sample: FusedSample | None = None
        self.publish_errors = self.callback_errors = 0
        self._seq = 0
        self._sock: socket.socket | None = None
        if publish is not None:
            fam = socket.AF_INET6 if ":" in publish[0] else socket.AF_INET
            self._sock = socket.socket(fam, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    @property
    def address(self) -> str:
        """The bus, as ``interface:channel`` text."""
        return self.name

    @property
    def out_of_order(self) -> int:
        """Frames dropped for being older than the newest one."""
        return self.fuser.out_of_order

    @property
    def restarts(self) -> int:
        """Jumps back in time taken as the sender restarting."""
        return self.fuser.restarts

    @property
    def running(self) -> bool:
        """True while the thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> CanServer:
        """Serve in a daemon thread; returns self."""
        if self._closed:
            raise RuntimeError("server is closed")
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="loadtwin-can", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop (within ``tick``), join the thread, shut the bus down if owned."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if not self._closed:
            self._closed = True
            if self._sock is not None:
                self._sock.close()
            if self.own_bus:
                with contextlib.suppress(Exception):
                    self.bus.shutdown()

    def handle_frame(self, frame_id: int, extended: bool, data: bytes, timestamp: float) -> bool:
        """Decode and fuse one frame; returns True when it made a published result."""
        self.frames += 1
        dec = self.codec.decode(frame_id, extended, data)
        if dec is None:
            self.unknown += 1
            return False
        name, vals = dec
        s = self.fuser.update(timestamp, name, vals)
        if s is None:
            return False
        return self.handle_sample(s)

    def handle_sample(self, s: FusedSample) -> bool:
        """Hand one fused sample to the service; returns True when a result was published."""
        self.last_sample = s
        faults = s.faults
        vals = list(s.values)
        for k, v in enumerate(vals):
            if not _LO[k] <= v <= _HI[k]:  # NaN fails too
                vals[k] = math.nan
                faults |= 1 << k
        lm = self.latency_max
        for n, a in zip(SENSOR_NAMES, s.latency, strict=True):
            if math.isfinite(a) and not a <= lm[n]:
                lm[n] = a
        self.samples += 1
        self.faulted_samples += faults != 0
        pkt = SensorPacket(seq=self._seq, t=s.t, values=tuple(vals))
        self._seq = (self._seq + 1) % SEQ_MOD
        res = self.service.handle_packet(pkt, self.clock(), channel_faults=faults)
        if res is None:
            return False
        self._emit()
        return True

    def _loop(self) -> None:
        service, clock, bus = self.service, self.clock, self.bus
        while not self._stop.is_set():
            timeout = self.tick
            deadline = service.next_deadline()
            if deadline is not None:
                timeout = min(timeout, max(0.0, deadline - clock()))
            try:
                msg = bus.recv(timeout)
            except Exception:  # the bus went away (shut down, interface error)
                if self._stop.is_set():
                    return
                log.exception("CAN receive failed")
                time.sleep(self.tick)
                msg = None
            while msg is not None:
                if not (msg.is_error_frame or msg.is_remote_frame):
                    self.handle_frame(
                        msg.arbitration_id, msg.is_extended_id, msg.data, float(msg.timestamp)
                    )
                try:
                    msg = bus.recv(0.0)
                except Exception:
                    msg = None
                if self._stop.is_set():
                    return
            if service.tick(clock()) is not None:
                self._emit()

    def _emit(self) -> None:
        update = self.service.last_update
        if update is None:
            return
        if self._sock is not None and self.publish is not None:
            try:
                self._sock.sendto(update.result.to_bytes(), self.publish)
            except OSError as e:
                self.publish_errors += 1
                if self.publish_errors == 1:
                    log.warning("cannot publish to %s:%d: %s", *self.publish, e)
        for fn in (self.recorder.record if self.recorder else None, self.on_result):
            if fn is None:
                continue
            try:
                fn(update)
            except Exception:  # a display bug must not stop the service
                self.callback_errors += 1
                if self.callback_errors == 1:
                    log.exception("result callback failed")


@dataclass(frozen=True)
class CanReplayStats:
    """What a CAN replay did.

    Attributes:
        rows: Log rows.
        frames: Frames sent.
        send_errors: Frames the bus refused.
        wall_s: Wall time [s].
        log_s: Time span of the log [s].
    """

    rows: int
    frames: int
    send_errors: int
    wall_s: float
    log_s: float


def replay_can(
    log: pd.DataFrame,
    bus: Any,
    codec: CanCodec,
    speed: float = 1.0,
    *,
    stop: threading.Event | None = None,
    resolution: float = 1e-3,
    clock: Callable[[], float] = time.perf_counter,
    sleep_fn: Callable[[float], None] = time.sleep,
) -> CanReplayStats:
    """Send a log as CAN frames on ``bus``, paced by ``t`` / ``speed`` (0 or inf: as fast as
    possible); see the module docstring.

    Raises:
        ValueError: ``speed`` negative or NaN.
    """
    import can

    if math.isnan(speed) or speed < 0.0:
        raise ValueError(f"speed must be >= 0 (0 or inf: as fast as possible), got {speed}")
    fast = speed == 0.0 or math.isinf(speed)
    t = log["t"].to_numpy(dtype=float)
    t0 = float(t[0]) if len(t) else 0.0
    frames = errors = 0
    start = clock()
    for _, ti, name, data in codec.frames(log):
        if stop is not None and stop.is_set():
            break
        if not fast:
            wait = (ti - t0) / speed - (clock() - start)
            if wait > resolution:
                sleep_fn(wait)
        fid, ext = codec.frame_id(name)
        try:
            bus.send(can.Message(timestamp=ti, arbitration_id=fid, is_extended_id=ext, data=data))
            frames += 1
        except can.CanError:
            errors += 1
    log_s = float(t[-1] - t0) if len(t) else 0.0
    return CanReplayStats(len(t), frames, errors, clock() - start, log_s)


def run_can_replay(path: str, source: CanInput, speed: float) -> int:
    """CLI entry of ``loadtwin replay LOG --can-interface ...``: prints the bus load and a
    summary to stderr.

    Returns:
        Exit code: 0 done, 1 bus error, 2 bad arguments, log, DBC or map, 130 interrupted.
    """
    prog = "loadtwin replay"
    try:
        if math.isnan(speed) or speed < 0.0:
            raise ValueError(f"--speed must be >= 0 (0 or inf: as fast as possible), got {speed}")
        codec = source.codec()
        df = load_log(path)
    except (ValueError, OSError, LoadtwinError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    rates = _log_rates(df, codec)
    print(f"{prog}: {codec.bus_load(rates=rates).line()}", file=sys.stderr)
    try:
        bus = open_bus(source.interface, source.channel, codec.bitrate)
    except OSError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 1
    try:
        st = replay_can(df, bus, codec, speed)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    finally:
        bus.shutdown()
    print(
        f"{prog}: sent {st.frames} frames ({st.rows} rows) on {source.interface} "
        f"{source.channel} ({st.log_s:.3f} s of log in {st.wall_s:.3f} s, "
        f"{st.send_errors} send errors)",
        file=sys.stderr,
    )
    return 1 if st.send_errors else 0


def _log_rates(df: pd.DataFrame, codec: CanCodec) -> dict[str, float]:
    """Frame rate of each message when ``df`` is replayed [Hz]: its cycle time, or the log's
    rate when the log is slower."""
    t = df["t"].to_numpy(dtype=float)
    d = np.diff(t)
    row_hz = 1.0 / float(np.median(d)) if d.size and np.median(d) > 0 else math.inf
    out: dict[str, float] = {}
    for name, m in codec.messages.items():
        out[name] = min(row_hz, 1.0 / m.cycle) if m.cycle > 0 else row_hz
    return out
