"""UDP adapter for :class:`~loadtwin.realtime.service.Service`: a plain thread, one socket.

The server binds ``host:port`` (default ``127.0.0.1:5005``), drains every datagram that is
ready, hands each to :meth:`Service.handle` with its sender and its reception time, and
publishes each result packet to ``publish`` (if given) from the same socket. On Linux the
reception time is the kernel's timestamp of the datagram (``SO_TIMESTAMPNS``), so the
service knows how long a packet waited in the socket queue, and the kernel's count of
datagrams dropped on a full socket buffer (``SO_RXQ_OVFL``) goes into the counters as
``kernel_drops``; elsewhere the time of ``recv`` is used and kernel drops read 0. Between
datagrams it wakes at least every ``tick`` seconds, and exactly at the next deadline of the
service (watchdog, reordering window), to call :meth:`Service.tick`, so a silent sensor stream
turns the status to unknown/stale within the watchdog timeout even when no packet arrives.
``on_result`` (for a display) and ``recorder`` get every
:class:`~loadtwin.realtime.service.ServiceUpdate`; both run in the server thread and must be
quick and thread-safe with respect to their readers. A recorder that raises ``OSError`` (a
full disk) is stopped and closed, counted in ``recorder_errors``, and the results carry
``Fault.RECORDER`` from then on; the service goes on. ``on_stats`` is called every
``stats_interval`` seconds (the periodic log line, the stats file).
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from types import TracebackType

from loadtwin.realtime.recorder import McapRecorder
from loadtwin.realtime.service import Service, ServiceUpdate

__all__ = ["UdpServer", "parse_hostport"]

log = logging.getLogger(__name__)

_MAX_DATAGRAM = 65535
_MAX_BATCH = 512  # datagrams handled per wake-up before the watchdog tick runs again
_LINUX = sys.platform.startswith("linux")
SO_TIMESTAMPNS = 35  # Linux <asm-generic/socket.h>; SCM_TIMESTAMPNS has the same value
SO_RXQ_OVFL = 40
_TIMESPEC = struct.Struct("=qq")
_U32 = struct.Struct("=I")
_ANC_SIZE = 128


def parse_hostport(text: str, *, allow_port_zero: bool = False) -> tuple[str, int]:
    """Parse ``'HOST:PORT'`` (IPv6 as ``'[::1]:PORT'``) into ``(host, port)``.

    Raises:
        ValueError: Missing host or port, a port that is not an integer in 1..65535 (0..65535
            with ``allow_port_zero``), or stray brackets.
    """
    s = text.strip()
    if s.startswith("["):
        close = s.find("]")
        if close < 0 or s[close + 1 : close + 2] != ":":
            raise ValueError(f"expected '[IPv6]:PORT', got {text!r}")
        host, port_s = s[1:close], s[close + 2 :]
    else:
        host, sep, port_s = s.rpartition(":")
        if not sep:
            raise ValueError(f"expected 'HOST:PORT' (e.g. '127.0.0.1:5005'), got {text!r}")
        if ":" in host:
            raise ValueError(f"write an IPv6 address in brackets, '[{host}]:{port_s}'")
    if not host:
        raise ValueError(f"missing host in {text!r} (e.g. '127.0.0.1:5005')")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"port {port_s!r} in {text!r} is not an integer") from None
    lo = 0 if allow_port_zero else 1
    if not lo <= port <= 65535:
        raise ValueError(f"port {port} in {text!r} is not in {lo}..65535")
    return host, port


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


class UdpServer:
    """Serve a :class:`Service` over UDP.

    Args:
        service: The service core.
        host, port: Address to bind; port 0 picks an ephemeral port (see :attr:`address`).
        publish: Where to send result packets, ``'HOST:PORT'`` or ``(host, port)``; None: don't.
        on_result: Called with each update (in the server thread).
        recorder: Records each update (in the server thread); closed by its owner, not here.
        tick: Longest wait between watchdog checks [s]; also bounds :meth:`stop` latency.
        clock: Monotonic receiver clock [s] passed to the service.
        rcvbuf: Requested socket receive buffer [bytes] (the OS may cap it).
        on_stats: Called every ``stats_interval`` seconds in the server thread.
        stats_interval: Period of ``on_stats`` [s].

    Attributes:
        publish_errors: Results that could not be sent.
        callback_errors: ``on_result`` or recorder calls that raised.
        kernel_timestamps: Whether the kernel stamps the datagrams (Linux).
    """

    def __init__(
        self,
        service: Service,
        host: str = "127.0.0.1",
        port: int = 5005,
        *,
        publish: str | tuple[str, int] | None = None,
        on_result: Callable[[ServiceUpdate], None] | None = None,
        recorder: McapRecorder | None = None,
        tick: float = 0.02,
        clock: Callable[[], float] = time.monotonic,
        rcvbuf: int = 1 << 22,
        on_stats: Callable[[], None] | None = None,
        stats_interval: float = 10.0,
    ) -> None:
        self.service = service
        self.on_result = on_result
        self.recorder = recorder
        self.tick = tick
        self.clock = clock
        self.publish = parse_hostport(publish) if isinstance(publish, str) else publish
        self.publish_errors = 0
        self.callback_errors = 0
        self.on_stats = on_stats
        self.stats_interval = stats_interval
        self.kernel_timestamps = False
        self._sock = socket.socket(_family(host), socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            if _LINUX:
                with contextlib.suppress(OSError):
                    self._sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                    self.kernel_timestamps = True
                with contextlib.suppress(OSError):
                    self._sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self._sock.bind((host, port))
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        if self.publish is not None and _family(self.publish[0]) != self._sock.family:
            self._sock.close()
            raise ValueError(f"publish address {self.publish} is not of the bind address family")
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)``."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def running(self) -> bool:
        """True while the background thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> UdpServer:
        """Serve in a daemon thread; returns self."""
        if self._closed:
            raise RuntimeError("server is closed")
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._loop, name=f"loadtwin-udp-{self.address[1]}", daemon=True
            )
            self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Serve in the calling thread until :meth:`stop` or Ctrl-C, then close."""
        try:
            self._loop()
        except KeyboardInterrupt:
            log.info("interrupted, stopping")
        finally:
            self._close()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop serving (within ``tick``), join the thread and close the socket."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._close()

    def __enter__(self) -> UdpServer:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _close(self) -> None:
        if not self._closed:
            self._closed = True
            self._sock.close()

    def _recv_batch(self) -> tuple[list[tuple[bytes, float, object]], bool]:
        """Datagrams ready now: ``(data, reception time, sender)``, and whether more wait."""
        sock, clock, svc = self._sock, self.clock, self.service
        out: list[tuple[bytes, float, object]] = []
        for _ in range(_MAX_BATCH):
            try:
                data, anc, _flags, addr = sock.recvmsg(_MAX_DATAGRAM, _ANC_SIZE)
            except (BlockingIOError, InterruptedError):
                return out, False
            except ConnectionRefusedError:  # ICMP from an earlier publish; ignore
                continue
            recv = clock()
            for level, kind, cdata in anc:
                if level != socket.SOL_SOCKET:
                    continue
                if kind == SO_TIMESTAMPNS and len(cdata) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(cdata)
                    waited = time.time() - (sec + 1e-9 * nsec)
                    if 0.0 < waited < 3600.0:
                        recv -= waited
                elif kind == SO_RXQ_OVFL and len(cdata) >= _U32.size:
                    svc.external["kernel_drops"] = _U32.unpack_from(cdata)[0]
            out.append((data, recv, addr))
        return out, True

    def _loop(self) -> None:
        sock, service, clock = self._sock, self.service, self.clock
        next_stats = clock() + self.stats_interval
        while not self._stop.is_set():
            timeout = self.tick
            deadline = service.next_deadline()
            if deadline is not None:
                timeout = min(timeout, max(0.0, deadline - clock()))
            try:
                ready, _, _ = select.select([sock], [], [], timeout)
            except (OSError, ValueError):  # socket closed under us by stop()
                break
            if ready:
                try:
                    batch, more = self._recv_batch()
                except OSError:
                    if self._stop.is_set():
                        return
                    raise
                last = len(batch) - 1
                for k, (data, recv, addr) in enumerate(batch):
                    service.handle(data, recv, now=clock(), source=addr, backlog=more or k < last)
                    self._emit()
            service.tick(clock())
            self._emit()
            if self.recorder is not None:
                try:
                    self.recorder.maybe_flush()
                except OSError as e:
                    self._recorder_failed(e)
            if self.on_stats is not None and clock() >= next_stats:
                next_stats = clock() + self.stats_interval
                try:
                    self.on_stats()
                except Exception:
                    log.exception("stats callback failed")

    def _emit(self) -> None:
        updates = self.service.drain()
        if not updates:
            return
        ext = self.service.external
        for update in updates:
            if self.publish is not None:
                try:
                    self._sock.sendto(update.result.to_bytes(), self.publish)
                except OSError as e:
                    self.publish_errors += 1
                    ext["publish_errors"] = self.publish_errors
                    if self.publish_errors == 1:
                        log.warning("cannot publish to %s:%d: %s", *self.publish, e)
            if self.recorder is not None:
                try:
                    self.recorder.record(update)
                except OSError as e:  # e.g. disk full: stop recording, keep serving
                    self._recorder_failed(e)
                except Exception:
                    self.callback_errors += 1
                    ext["callback_errors"] = self.callback_errors
                    if self.callback_errors == 1:
                        log.exception("recorder failed")
            if self.on_result is not None:
                try:
                    self.on_result(update)
                except Exception:  # a display bug must not stop the service
                    self.callback_errors += 1
                    ext["callback_errors"] = self.callback_errors
                    if self.callback_errors == 1:
                        log.exception("result callback failed")

    def _recorder_failed(self, e: OSError) -> None:
        rec, self.recorder = self.recorder, None
        self.service.external["recorder_errors"] += 1
        self.service.recorder_failed = True
        log.error("recording stopped: %s; the service goes on without it", e)
        if rec is not None:
            abort = getattr(rec, "abort", None)
            with contextlib.suppress(Exception):
                (abort if callable(abort) else rec.close)()
