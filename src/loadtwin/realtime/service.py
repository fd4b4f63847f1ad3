"""The real-time service core, independent of sockets.

:class:`Service` turns datagrams into results, in this order:

1. **Source and authentication** (:class:`~loadtwin.realtime.link.SourceGate`): datagrams
   from another sender than the trusted one are dropped and counted; with a key, a wrong or
   missing HMAC tag is malformed (reason ``auth``).
2. **Decode**: malformed datagrams are counted by reason and dropped.
3. **Reordering window**: a packet arriving ahead of a missing one is held (at most
   ``reorder_window`` packets, at most ``reorder_timeout`` of receiver time) so that the
   missing one, if it is only late, still goes first; then the packets are released in
   sequence order.
4. **Sequence** (:class:`~loadtwin.realtime.stream.SequenceTracker`): duplicates and late
   packets are dropped; far jumps need ``confirm`` consecutive packets.
5. **Lag**: each datagram carries its reception time; when a packet is older than ``lag_s``
   on processing and newer ones are queued behind it, it is shed (tracked, not processed) so
   the service catches up; results are flagged ``LAGGING`` while the data is older than
   ``lag_s`` or for ``lag_hold_s`` after shedding; data older than ``max_age_s`` gives
   status ``unknown`` with ``Fault.LAG``, except ``danger``, which stays ``danger`` (late
   news of a tipping risk is still a tipping risk; it is never hidden behind unknown).
6. **Gap bridging**: a run of at most ``bridge_max`` missing samples is interpolated between
   its neighbours (or the last one held) and each bridged sample goes through the pipeline
   as well, its result flagged ``BRIDGED`` with the sigma widened by
   ``bridge_sigma_factor``; so one lost packet costs one sample, not the estimator's settling
   time. Longer gaps reach the pipeline as gaps.
7. **Pipeline and watchdog**: the pipeline's result with the sensor faults folded in (status
   ``unknown`` plus fault bits when a sensor is stale, frozen or stuck), the flags, the data's
   age and the counters (result packet version 2).

One datagram may produce several results (bridged samples, released packets); they are
queued for the transport (:meth:`Service.drain`). The pipeline is anything with
``process(sample) -> PipelineResult``; the physics lives there, not here.

Adapters: :class:`~loadtwin.realtime.udp.UdpServer` (sockets and the watchdog tick) and
:class:`~loadtwin.realtime.recorder.McapRecorder` (MCAP recording); both import this module,
not the other way round.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from loadtwin.errors import PacketError
from loadtwin.realtime.link import LinkConfig, SourceGate
from loadtwin.realtime.packets import (
    SEQ_MOD,
    Fault,
    ResultFlag,
    ResultPacket,
    SensorPacket,
    Status,
    decode_sensor,
)
from loadtwin.realtime.stream import (
    MALFORMED_REASONS,
    Counters,
    SensorWatchdog,
    SequenceTracker,
    SeqVerdict,
    StuckDetector,
    WatchdogStatus,
)

__all__ = [
    "Pipeline",
    "PipelineResult",
    "Service",
    "ServiceUpdate",
]

log = logging.getLogger(__name__)

_NAN3 = (math.nan, math.nan, math.nan)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class PipelineResult:
    """What a pipeline returns for one sample (SI units).

    Attributes:
        payload_mass: Payload mass estimate [kg].
        payload_mvrms: The pipeline's moving-window payload figure [kg].
        payload_sigma: Standard deviation of the payload estimate [kg].
        valid: Whether the payload estimate is trustworthy (e.g. the filter has converged).
        min_margin: Smallest stability margin over the support polygon's edges [m].
        allowable_kg: Payload that may still be added before the margin is used up [kg].
        cog: Whole-vehicle centre of gravity, world frame, shape (3,) [m] (any array-like is
            accepted and stored as a read-only float64 array).
        status: ``'ok'``, ``'warning'``, ``'danger'`` or ``'unknown'``.
        margins: Margin per support-polygon edge or tip axis, by name [m].
        arm_angle, implement_angle: Sensor readings used for the display [rad].
        pitch, roll, axle_roll: Attitude used for the display, ISO 8855 [rad].
        support_polygon: Support polygon vertices (x, y), world frame, shape (K, 2) [m].
        extra: Anything else a display may want (free-form, JSON-friendly).
    """

    payload_mass: float
    payload_mvrms: float
    payload_sigma: float
    valid: bool
    min_margin: float
    allowable_kg: float
    cog: np.ndarray
    status: str
    margins: Mapping[str, float] = field(default_factory=dict)
    arm_angle: float | None = None
    implement_angle: float | None = None
    pitch: float | None = None
    roll: float | None = None
    axle_roll: float | None = None
    support_polygon: np.ndarray | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        cog = np.array(self.cog, dtype=np.float64).reshape(3)
        object.__setattr__(self, "cog", _readonly(cog))
        if self.support_polygon is not None:
            poly = np.array(self.support_polygon, dtype=np.float64).reshape(-1, 2)
            object.__setattr__(self, "support_polygon", _readonly(poly))


@runtime_checkable
class Pipeline(Protocol):
    """The estimator chain behind the service (payload, stability)."""

    def process(self, sample: Mapping[str, float]) -> PipelineResult:
        """Process one sample: ``{'t': [s], channel: value [SI], ...}``."""
        ...


@dataclass(frozen=True, eq=False)
class ServiceUpdate:
    """Everything about one published result, for displays and recorders.

    Attributes:
        result: The result packet as published.
        sensor: The sensor packet it answers (None for a watchdog-tick result).
        pipeline: The pipeline's full output (None on a pipeline error or tick).
        recv_time: Receiver time of the datagram's reception or of the tick [s, monotonic].
    """

    result: ResultPacket
    sensor: SensorPacket | None
    pipeline: PipelineResult | None
    recv_time: float


class Service:
    """Datagrams in, results out (module docstring). Thread-safe (one lock); no sockets.

    Args:
        pipeline: The estimator chain.
        watchdog: Sensor watchdog (default: 0.2 s timeout, default freeze times).
        tracker: Sequence tracker (default settings).
        stale_repeat: While stale, :meth:`tick` re-emits the stale result every this many
            seconds [s] (the first one as soon as the stream turns stale).
        link: Reordering, bridging and lag settings (default ``LinkConfig()``).
        gate: Trusted-source filter (default: pin the first sender, no key).
        stuck: Stuck-pressure detector (default ``StuckDetector()``; None: off).

    Attributes:
        external: Counts kept by the transport and folded into :meth:`counters`
            (``kernel_drops``, ``recorder_errors``, ``publish_errors``, ``callback_errors``).
        recorder_failed: Set by the transport when the recorder stopped; results then carry
            ``Fault.RECORDER``.
        window_restarts: Times the pipeline was reset because a frozen or stuck fault
            cleared (its averaging windows must not mix the faulty data into new results).
    """

    def __init__(
        self,
        pipeline: Pipeline,
        watchdog: SensorWatchdog | None = None,
        tracker: SequenceTracker | None = None,
        *,
        stale_repeat: float = 0.5,
        link: LinkConfig | None = None,
        gate: SourceGate | None = None,
        stuck: StuckDetector | bool | None = True,
    ) -> None:
        self.pipeline = pipeline
        self.watchdog = watchdog if watchdog is not None else SensorWatchdog()
        self.tracker = tracker if tracker is not None else SequenceTracker()
        self.stale_repeat = stale_repeat
        self.link = link if link is not None else LinkConfig()
        self.gate = gate if gate is not None else SourceGate()
        self.stuck: StuckDetector | None = (
            StuckDetector()
            if stuck is True
            else (stuck if isinstance(stuck, StuckDetector) else None)
        )
        self.external: dict[str, int] = dict.fromkeys(
            ("kernel_drops", "recorder_errors", "publish_errors", "callback_errors"), 0
        )
        self.recorder_failed = False
        self._lock = threading.Lock()
        self._received = 0
        self._malformed = dict.fromkeys(MALFORMED_REASONS, 0)
        self._pipeline_errors = 0
        self._published = 0
        self._shed = 0
        self._bridged = 0
        self._reordered = 0
        self._shed_until = -math.inf
        self._last: ServiceUpdate | None = None
        self._last_tick_emit = -math.inf
        self._pending: dict[int, tuple[SensorPacket, float]] = {}
        self._outbox: list[ServiceUpdate] = []
        self._prev: SensorPacket | None = None  # last processed packet (for bridging)
        self._faulted = False
        self.window_restarts = 0

    @property
    def last_update(self) -> ServiceUpdate | None:
        """The latest published update (result, sensor packet, pipeline output)."""
        return self._last

    def drain(self) -> list[ServiceUpdate]:
        """Take the updates produced since the last call, oldest first (for the transport)."""
        with self._lock:
            out, self._outbox = self._outbox, []
            return out

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Hold the stream while the caller changes the pipeline's state (an operator's zero,
        a new load): no packet is processed meanwhile."""
        with self._lock:
            yield

    def counters(self) -> Counters:
        """Snapshot of the counts."""
        with self._lock:
            return self._counters()

    def _counters(self) -> Counters:
        tr, wd, ex = self.tracker, self.watchdog, self.external
        return Counters(
            received=self._received,
            accepted=tr.accepted,
            malformed=dict(self._malformed),
            late=tr.late,
            duplicate=tr.duplicate,
            lost=tr.lost,
            resyncs=tr.resyncs,
            pipeline_errors=self._pipeline_errors,
            published=self._published,
            stale_events=wd.stale_events,
            frozen_events=wd.frozen_events,
            untrusted_source=self.gate.untrusted,
            kernel_drops=ex["kernel_drops"],
            rejected_jumps=tr.rejected_jumps,
            shed=self._shed,
            bridged=self._bridged,
            reordered=self._reordered,
            stuck_events=self.stuck.events if self.stuck is not None else 0,
            recorder_errors=ex["recorder_errors"],
            publish_errors=ex["publish_errors"],
            callback_errors=ex["callback_errors"],
        )

    def _packet_counters(self) -> tuple[int, ...]:
        tr, wd, ex, m = self.tracker, self.watchdog, self.external, self._malformed
        return (
            self._received,
            tr.accepted,
            m["size"],
            m["magic"],
            m["version"],
            m["nan"],
            m["range"],
            m["auth"],
            self.gate.untrusted,
            tr.duplicate,
            tr.late,
            tr.lost,
            ex["kernel_drops"],
            tr.resyncs,
            tr.rejected_jumps,
            self._shed,
            self._bridged,
            self._reordered,
            self._pipeline_errors,
            self._published + 1,  # this result included
            wd.stale_events,
            wd.frozen_events,
            self.stuck.events if self.stuck is not None else 0,
            ex["recorder_errors"],
            ex["publish_errors"],
            ex["callback_errors"],
        )

    def next_deadline(self) -> float | None:
        """Receiver time at which :meth:`tick` must run (a silent stream, a held packet) [s]."""
        d = self.watchdog.deadline()
        if self._pending:
            held = min(r for _, r in self._pending.values()) + self.link.reorder_timeout
            d = held if d is None else min(d, held)
        return d

    def handle(
        self,
        datagram: bytes | bytearray | memoryview,
        recv_time: float,
        *,
        now: float | None = None,
        source: object = None,
        backlog: bool = False,
    ) -> ResultPacket | None:
        """Process one datagram received at ``recv_time`` [s, monotonic].

        Args:
            datagram: The datagram's bytes.
            recv_time: Its reception time [s, receiver's monotonic clock].
            now: Receiver time of processing [s] (default ``recv_time``: no queueing delay).
            source: Sender address ``(host, port)`` (None: not known, always trusted).
            backlog: True when newer datagrams are already queued behind this one (the
                transport knows): an old packet may then be shed.

        Returns:
            The last result this datagram produced (see :meth:`drain` for all of them), or
            None (malformed, untrusted, late, duplicate, held for reordering, shed).
        """
        now = recv_time if now is None else now
        with self._lock:
            n0 = len(self._outbox)
            self._received += 1
            try:
                data = self.gate.admit(datagram, source, now)
                if data is None:
                    return None
                pkt = decode_sensor(data)
            except PacketError as e:
                self._malformed[e.reason] = self._malformed.get(e.reason, 0) + 1
                return None
            self.gate.accepted(source, now)
            self._ingest(pkt, recv_time, now, backlog)
            return self._outbox[-1].result if len(self._outbox) > n0 else None

    def handle_packet(
        self, pkt: SensorPacket, recv_time: float, *, channel_faults: int = 0
    ) -> ResultPacket | None:
        """Process a sensor packet decoded by another source (the CAN bus) at ``recv_time``.

        The steps of :meth:`handle` after the wire decode (sequence, watchdog, pipeline);
        channel values may be NaN (not available). ``channel_faults`` (bit ``k``:
        ``SENSOR_NAMES[k]``) marks channels the source found missing, stale or invalid: the
        result then has status unknown, :data:`Fault.STALE` and those bits in
        ``fault_channels``.
        """
        with self._lock:
            n0 = len(self._outbox)
            self._received += 1
            self._deliver(pkt, recv_time, recv_time, False, channel_faults=channel_faults)
            return self._outbox[-1].result if len(self._outbox) > n0 else None

    def tick(self, now: float) -> ResultPacket | None:
        """Run the watchdog and the reordering timeout at receiver time ``now`` [s].

        Returns:
            The last result produced: a held packet released, or a stale result (status
            unknown, :data:`Fault.STALE`, tick flag, last known numbers) when the stream has
            just turned stale or every ``stale_repeat`` seconds while it stays stale; None
            when nothing was produced.
        """
        with self._lock:
            n0 = len(self._outbox)
            if self._pending:
                self._release(now, force=False)
            was_stale = self.watchdog.status.stale
            wd = self.watchdog.check(now)
            if wd.stale and not (was_stale and now - self._last_tick_emit < self.stale_repeat):
                if self._pending:
                    self._release(now, force=True)
                self._last_tick_emit = now
                last = self._last
                if last is not None:  # stale before any result: nothing to repeat
                    prev = last.result
                    res = ResultPacket(
                        seq=prev.seq,
                        t=prev.t,
                        payload_mass=prev.payload_mass,
                        payload_mvrms=prev.payload_mvrms,
                        payload_sigma=prev.payload_sigma,
                        min_margin=prev.min_margin,
                        allowable_kg=prev.allowable_kg,
                        cog=prev.cog,
                        status=Status.UNKNOWN,
                        faults=(prev.faults & ~(Fault.FROZEN | Fault.STUCK)) | wd.faults,
                        fault_channels=wd.fault_channels,
                        flags=int(ResultFlag.TICK),
                        age=now - last.recv_time,
                        counters=self._packet_counters(),
                    )
                    self._publish(ServiceUpdate(res, None, last.pipeline, last.recv_time))
            return self._outbox[-1].result if len(self._outbox) > n0 else None

    # --- internals (called with the lock held) ----------------------------------------------
    def _ingest(self, pkt: SensorPacket, recv: float, now: float, backlog: bool) -> None:
        newest = self.tracker.newest
        cfg = self.link
        if newest is not None and cfg.reorder_window > 0:
            ahead = (pkt.seq - newest) % SEQ_MOD
            if 2 <= ahead <= cfg.reorder_window + cfg.bridge_max + 1:
                if pkt.seq in self._pending:
                    self.tracker.duplicate += 1
                    return
                self._pending[pkt.seq] = (pkt, recv)
                self._release(now, force=False)
                return
            if ahead == 1 and self._pending:
                self._reordered += 1
        self._deliver(pkt, recv, now, backlog)
        if self._pending:
            self._release(now, force=False)

    def _release(self, now: float, *, force: bool) -> None:
        pend, cfg = self._pending, self.link
        while pend:
            newest = self.tracker.newest
            nxt = 0 if newest is None else (newest + 1) % SEQ_MOD
            if nxt in pend:
                pkt, recv = pend.pop(nxt)
                self._deliver(pkt, recv, now, False)
                continue
            ref = 0 if newest is None else newest
            first = min(pend, key=lambda s: (s - ref) % SEQ_MOD)
            oldest_recv = min(r for _, r in pend.values())
            if force or len(pend) > cfg.reorder_window or now - oldest_recv >= cfg.reorder_timeout:
                pkt, recv = pend.pop(first)
                self._deliver(pkt, recv, now, False)
                continue
            break

    def _deliver(
        self, pkt: SensorPacket, recv: float, now: float, backlog: bool, *, channel_faults: int = 0
    ) -> None:
        tr, cfg = self.tracker, self.link
        prev_seq, resyncs = tr.newest, tr.resyncs
        if tr.accept(pkt.seq) is not SeqVerdict.ACCEPTED:
            return
        wd = self.watchdog.observe(pkt, recv)
        if channel_faults:  # channels the source (CAN) found missing, stale or invalid
            wd = WatchdogStatus(
                stale=True, frozen=wd.frozen, fault_channels=wd.fault_channels | channel_faults
            )
        age = now - recv
        if backlog and age > cfg.lag_s:  # behind: skip to the newest packets
            self._shed += 1
            self._shed_until = now + cfg.lag_hold_s
            self._prev = None
            return
        prev = self._prev
        gap = 0 if prev_seq is None or tr.resyncs != resyncs else (pkt.seq - prev_seq) % SEQ_MOD - 1
        if prev is not None and 0 < gap <= cfg.bridge_max and pkt.t > prev.t:
            self._bridge(prev, pkt, gap, recv, now, wd)
        sample = pkt.as_dict()
        stuck = self.stuck.observe(sample) if self.stuck is not None else 0
        faulted = bool(wd.frozen) or bool(stuck)
        if self._faulted and not faulted:  # a fault cleared: restart the averaging windows
            self._restart_pipeline()
        self._faulted = faulted
        out = self._process(sample)
        res = self._result(pkt.seq, pkt.t, out, wd, age, now, stuck=stuck)
        self._publish(ServiceUpdate(res, pkt, out, recv))
        self._prev = pkt

    def _bridge(
        self,
        a: SensorPacket,
        b: SensorPacket,
        gap: int,
        recv: float,
        now: float,
        wd: WatchdogStatus,
    ) -> None:
        hold = self.link.bridge_mode == "hold"
        va, vb = a.values, b.values
        for i in range(1, gap + 1):
            f = i / (gap + 1)
            t = a.t + f * (b.t - a.t)
            vals = va if hold else tuple(x + f * (y - x) for x, y in zip(va, vb, strict=True))
            pkt = SensorPacket(seq=(a.seq + i) % SEQ_MOD, t=t, values=vals)
            out = self._process(pkt.as_dict())
            self._bridged += 1
            res = self._result(pkt.seq, t, out, wd, now - recv, now, bridged=True)
            self._publish(ServiceUpdate(res, pkt, out, recv))

    def _restart_pipeline(self) -> None:
        reset = getattr(self.pipeline, "reset", None)
        if callable(reset):
            reset()
        self.window_restarts += 1

    def _process(self, sample: dict[str, float]) -> PipelineResult | None:
        try:
            return self.pipeline.process(sample)
        except Exception:  # a live service must keep running; counted and logged
            self._pipeline_errors += 1
            if self._pipeline_errors == 1 or self._pipeline_errors % 1000 == 0:
                log.exception("pipeline failed (%d failures so far)", self._pipeline_errors)
            return None

    def _publish(self, update: ServiceUpdate) -> ResultPacket:
        self._last = update
        self._published += 1
        self._outbox.append(update)
        if len(self._outbox) > 10_000:  # no transport draining: keep the newest
            del self._outbox[:5_000]
        return update.result

    def _result(
        self,
        seq: int,
        t: float,
        out: PipelineResult | None,
        wd: WatchdogStatus,
        age: float,
        now: float,
        *,
        bridged: bool = False,
        stuck: int = 0,
    ) -> ResultPacket:
        cfg = self.link
        faults = wd.faults
        chans = wd.fault_channels | stuck
        if stuck:
            faults |= Fault.STUCK
        if self.recorder_failed:
            faults |= Fault.RECORDER
        flags = ResultFlag.BRIDGED if bridged else ResultFlag.NONE
        if age > cfg.lag_s or now < self._shed_until:
            flags |= ResultFlag.LAGGING
        too_old = age > cfg.max_age_s
        if too_old:
            faults |= Fault.LAG
        counters = self._packet_counters()
        if out is None:
            faults |= Fault.PIPELINE_ERROR
            return ResultPacket(
                seq=seq,
                t=t,
                payload_mass=math.nan,
                payload_mvrms=math.nan,
                payload_sigma=math.nan,
                min_margin=math.nan,
                allowable_kg=math.nan,
                cog=_NAN3,
                status=Status.UNKNOWN,
                faults=faults,
                fault_channels=chans,
                flags=int(flags),
                age=age,
                counters=counters,
            )
        if not out.valid:
            faults |= Fault.INVALID_ESTIMATE
        ok = wd.ok and not stuck
        status = Status.from_name(out.status) if ok else Status.UNKNOWN
        if too_old and status is not Status.DANGER:  # late data is never shown as ok
            status = Status.UNKNOWN
        extra = out.extra
        event = 0
        if extra:
            if extra.get("steady"):
                flags |= ResultFlag.STEADY
            if extra.get("extrapolated"):
                flags |= ResultFlag.EXTRAPOLATED
            event = int(extra.get("event", 0) or 0)
            if event:
                flags |= ResultFlag.EVENT
        sigma = float(out.payload_sigma)
        if bridged:
            sigma *= cfg.bridge_sigma_factor
        c = out.cog
        return ResultPacket(
            seq=seq,
            t=t,
            payload_mass=float(out.payload_mass),
            payload_mvrms=float(out.payload_mvrms),
            payload_sigma=sigma,
            min_margin=float(out.min_margin),
            allowable_kg=float(out.allowable_kg),
            cog=(float(c[0]), float(c[1]), float(c[2])),
            status=status,
            faults=faults,
            fault_channels=chans,
            flags=int(flags),
            event=event,
            age=age,
            counters=counters,
        )
