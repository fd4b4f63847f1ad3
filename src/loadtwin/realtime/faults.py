"""Fault injection between a sender and the service: drop, duplicate, reorder, delay,
corrupt, spoof, stall. For tests and benchmarks of the link, on 127.0.0.1 only.

Two forms with the same :class:`FaultPlan`:

* :func:`inject` (no sockets, deterministic): a list of ``(send time [s], datagram)`` in, a
  list of :class:`Arrival` (arrival time, datagram, sender) out, to be fed to
  :meth:`Service.handle <loadtwin.realtime.service.Service.handle>` by :func:`feed`.
* :class:`FaultProxy` (live): a UDP proxy thread; ``loadtwin replay --to`` the proxy, the
  proxy forwards to ``serve`` with the plan's faults applied, and :meth:`FaultProxy.spoof`
  sends extra datagrams from a second socket (another sender).

Faults, each drawn independently per packet from a seeded generator:

* ``drop``: the packet is lost (probability).
* ``duplicate``: the packet arrives twice (probability).
* ``swap``: the packet and the next one arrive in the other order (probability).
* ``corrupt``: one byte of the packet is flipped (probability).
* ``delay``: every packet arrives this much later [s] (a constant network delay).
* ``stall_at``, ``stall_s``: the link stalls at this send time for this long; the packets of
  the stall arrive all at once when it ends (a blocked sender or a congested link).
"""

from __future__ import annotations

import contextlib
import heapq
import random
import socket
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from loadtwin.realtime.service import Service, ServiceUpdate

__all__ = ["GENUINE", "SPOOFER", "Arrival", "FaultPlan", "FaultProxy", "feed", "inject"]

GENUINE = ("127.0.0.1", 40001)
"""Sender address :func:`inject` gives the genuine packets."""

SPOOFER = ("127.0.0.1", 40666)
"""Sender address of the spoofed packets in :func:`inject` (another sender)."""


@dataclass(frozen=True)
class FaultPlan:
    """What goes wrong on the link (module docstring). All zero: a perfect link."""

    drop: float = 0.0
    duplicate: float = 0.0
    swap: float = 0.0
    corrupt: float = 0.0
    delay: float = 0.0
    stall_at: float | None = None
    stall_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "swap", "corrupt"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {p}")
        if self.delay < 0 or self.stall_s < 0:
            raise ValueError("delay and stall_s must be >= 0")


@dataclass(frozen=True)
class Arrival:
    """One datagram as it reaches the receiver.

    Attributes:
        time: Arrival time [s, the send times' clock].
        data: The datagram.
        source: Sender address.
    """

    time: float
    data: bytes
    source: tuple[str, int] = GENUINE


def _corrupt(data: bytes, rng: random.Random) -> bytes:
    if not data:
        return data
    b = bytearray(data)
    k = rng.randrange(len(b))
    b[k] ^= 1 << rng.randrange(8)
    return bytes(b)


def inject(
    packets: Sequence[tuple[float, bytes]],
    plan: FaultPlan,
    *,
    spoofed: Iterable[Arrival] = (),
) -> list[Arrival]:
    """Apply ``plan`` to ``packets`` (``(send time [s], datagram)``, in send order).

    Args:
        packets: The genuine packets.
        plan: The faults.
        spoofed: Extra datagrams of other senders, merged in by arrival time.

    Returns:
        The arrivals in arrival order (a swap exchanges two neighbours' positions; equal
        times keep the list order).
    """
    rng = random.Random(plan.seed)
    out: list[Arrival] = []
    for t, data in packets:
        if plan.drop and rng.random() < plan.drop:
            continue
        d = _corrupt(data, rng) if plan.corrupt and rng.random() < plan.corrupt else data
        at = t + plan.delay
        if plan.stall_at is not None and plan.stall_at <= t < plan.stall_at + plan.stall_s:
            at = plan.stall_at + plan.stall_s + plan.delay
        out.append(Arrival(at, d))
        if plan.duplicate and rng.random() < plan.duplicate:
            out.append(Arrival(at, d))
    if plan.swap:
        k = 0
        while k < len(out) - 1:
            if rng.random() < plan.swap:
                a, b = out[k], out[k + 1]
                out[k], out[k + 1] = (
                    Arrival(a.time, b.data, b.source),
                    Arrival(b.time, a.data, a.source),
                )
                k += 2
            else:
                k += 1
    spoof = sorted(spoofed, key=lambda a: a.time)
    if spoof:
        out = list(heapq.merge(out, spoof, key=lambda a: a.time))
    return out


def feed(
    service: Service,
    arrivals: Iterable[Arrival],
    *,
    cost: float = 0.0,
    tick: float = 0.002,
    pause_at: float | None = None,
    pause_s: float = 0.0,
) -> list[ServiceUpdate]:
    """Feed arrivals to a service on a simulated receiver clock; all published updates.

    The receiver needs ``cost`` seconds [s] per sample it runs through the pipeline (each
    published result; 0: instantly; a shed or dropped packet costs nothing), so with ``cost``
    above the packet period a backlog builds up exactly as in a slow service; between
    arrivals it runs :meth:`Service.tick` every ``tick`` seconds. The service sees
    ``recv_time`` = arrival time, ``now`` = the simulated processing time and ``backlog`` =
    whether the next arrival is already waiting. ``pause_at``, ``pause_s``: the receiver
    itself stops for ``pause_s`` at that time (descheduled, a long pause), while the packets
    keep arriving.
    """
    arr = list(arrivals)
    out: list[ServiceUpdate] = []
    now = arr[0].time if arr else 0.0
    for k, a in enumerate(arr):
        while now + tick < a.time:  # idle: watchdog and reordering timeouts
            now += tick
            service.tick(now)
            out.extend(service.drain())
        now = max(now, a.time)
        if pause_at is not None and now >= pause_at:
            now += pause_s
            pause_at = None
        waiting = k + 1 < len(arr) and arr[k + 1].time <= now
        service.handle(a.data, a.time, now=now, source=a.source, backlog=waiting)
        new = service.drain()
        now += cost * len(new)
        out.extend(new)
    for _ in range(200):  # let the stream go stale and flush held packets
        now += tick
        service.tick(now)
        out.extend(service.drain())
    return out


class FaultProxy:
    """A UDP proxy on 127.0.0.1 applying a :class:`FaultPlan` to live traffic.

    Args:
        target: Where to forward (the service's UDP address).
        plan: The faults (``delay`` and stalls are applied in real time).
        host: Address to listen on (port 0: any free port, see :attr:`address`).

    Attributes:
        forwarded, dropped, duplicated, swapped, corrupted: What the proxy did.
    """

    def __init__(
        self,
        target: tuple[str, int],
        plan: FaultPlan = FaultPlan(),
        host: str = "127.0.0.1",
        port: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.target = target
        self.plan = plan
        self.clock = clock
        self._rng = random.Random(plan.seed)
        self._in = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):
            self._in.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self._in.bind((host, port))
        self._in.settimeout(0.01)
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._out.bind((host, 0))
        self._spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._spoof.bind((host, 0))
        self.forwarded = self.dropped = self.duplicated = self.swapped = self.corrupted = 0
        self._queue: list[tuple[float, int, bytes]] = []
        self._n = 0
        self._held: bytes | None = None
        self._t0: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="loadtwin-faultproxy", daemon=True)

    @property
    def address(self) -> tuple[str, int]:
        """Where senders send to."""
        h, p = self._in.getsockname()[:2]
        return str(h), int(p)

    @property
    def sender_address(self) -> tuple[str, int]:
        """The proxy's forwarding address (the genuine sender as the service sees it)."""
        h, p = self._out.getsockname()[:2]
        return str(h), int(p)

    def start(self) -> FaultProxy:
        self._thread.start()
        return self

    def spoof(self, datagram: bytes) -> None:
        """Send a datagram to the target from another socket (a second sender)."""
        self._spoof.sendto(datagram, self.target)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        for s in (self._in, self._out, self._spoof):
            with contextlib.suppress(OSError):
                s.close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _schedule(self, data: bytes, now: float) -> None:
        p = self.plan
        at = now + p.delay
        rel = now - (self._t0 if self._t0 is not None else now)
        if p.stall_at is not None and p.stall_at <= rel < p.stall_at + p.stall_s:
            at = (self._t0 or now) + p.stall_at + p.stall_s + p.delay
        self._n += 1
        heapq.heappush(self._queue, (at, self._n, data))

    def _run(self) -> None:
        p, rng = self.plan, self._rng
        while not self._stop.is_set():
            now = self.clock()
            while self._queue and self._queue[0][0] <= now:
                _, _, data = heapq.heappop(self._queue)
                with contextlib.suppress(OSError):
                    self._out.sendto(data, self.target)
                    self.forwarded += 1
            wait = 0.01 if not self._queue else min(0.01, max(1e-4, self._queue[0][0] - now))
            try:
                self._in.settimeout(wait)
                data = self._in.recv(65535)
            except TimeoutError:
                if self._held is not None:  # nothing followed: send the held one
                    self._schedule(self._held, self.clock())
                    self._held = None
                continue
            except OSError:
                break
            now = self.clock()
            if self._t0 is None:
                self._t0 = now
            if p.drop and rng.random() < p.drop:
                self.dropped += 1
                continue
            if p.corrupt and rng.random() < p.corrupt:
                data = _corrupt(data, rng)
                self.corrupted += 1
            copies = 2 if p.duplicate and rng.random() < p.duplicate else 1
            self.duplicated += copies - 1
            if self._held is not None:
                for _ in range(copies):
                    self._schedule(data, now)
                self._schedule(self._held, now)
                self._held = None
                self.swapped += 1
                continue
            if p.swap and rng.random() < p.swap:
                self._held = data
                continue
            for _ in range(copies):
                self._schedule(data, now)
