"""UDP adapter for :class:`~loadtwin.realtime.service.Service`: a plain thread, one socket.

The server binds ``host:port`` (default ``127.0.0.1:5005``), drains every datagram that is
ready, hands each to :meth:`Service.handle`, and publishes each result packet to
``publish`` (if given) from the same socket. Between datagrams it wakes at least every
``tick`` seconds, and exactly at the watchdog deadline, to call :meth:`Service.tick`, so a
silent sensor stream turns the status to unknown/stale within the watchdog timeout even when
no packet arrives. ``on_result`` (for a display) and ``recorder`` get every
:class:`~loadtwin.realtime.service.ServiceUpdate`; both run in the server thread and must be
quick and thread-safe with respect to their readers.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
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

    Attributes:
        publish_errors: Results that could not be sent.
        callback_errors: ``on_result`` or recorder calls that raised.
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
    ) -> None:
        self.service = service
        self.on_result = on_result
        self.recorder = recorder
        self.tick = tick
        self.clock = clock
        self.publish = parse_hostport(publish) if isinstance(publish, str) else publish
        self.publish_errors = 0
        self.callback_errors = 0
        self._sock = socket.socket(_family(host), socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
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

    def _loop(self) -> None:
        sock, service, clock = self._sock, self.service, self.clock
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
                for _ in range(_MAX_BATCH):
                    try:
                        data = sock.recv(_MAX_DATAGRAM)
                    except (BlockingIOError, InterruptedError):
                        break
                    except ConnectionRefusedError:  # ICMP from an earlier publish; ignore
                        continue
                    except OSError:
                        if self._stop.is_set():
                            return
                        raise
                    if service.handle(data, clock()) is not None:
                        self._emit()
            if service.tick(clock()) is not None:
                self._emit()

    def _emit(self) -> None:
        update = self.service.last_update
        if update is None:
            return
        if self.publish is not None:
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
