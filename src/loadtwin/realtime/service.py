"""The real-time service core, independent of sockets.

:class:`Service` turns one datagram into at most one result: decode (malformed datagrams are
counted by reason and dropped), order by sequence number (late and duplicate packets are
counted and dropped), watch the sensors, run the pipeline and fold the sensor faults into the
result (status ``unknown`` plus fault bits when a sensor is stale or frozen). The pipeline is
anything with ``process(sample) -> PipelineResult``; the physics lives there, not here.

Adapters: :class:`~loadtwin.realtime.udp.UdpServer` (sockets and the watchdog tick) and
:class:`~loadtwin.realtime.recorder.McapRecorder` (MCAP recording), re-exported here.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from loadtwin.errors import PacketError
from loadtwin.realtime.packets import (
    RESULT_FLAG_TICK,
    Fault,
    ResultPacket,
    SensorPacket,
    Status,
    decode_sensor,
)
from loadtwin.realtime.recorder import McapRecorder
from loadtwin.realtime.stream import (
    MALFORMED_REASONS,
    Counters,
    SensorWatchdog,
    SequenceTracker,
    SeqVerdict,
    WatchdogStatus,
)
from loadtwin.realtime.udp import UdpServer

__all__ = [
    "McapRecorder",
    "Pipeline",
    "PipelineResult",
    "Service",
    "ServiceUpdate",
    "UdpServer",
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
        recv_time: Receiver time of the datagram or tick [s, monotonic].
    """

    result: ResultPacket
    sensor: SensorPacket | None
    pipeline: PipelineResult | None
    recv_time: float


class Service:
    """Datagram in, result out. Thread-safe (one lock); no sockets.

    Args:
        pipeline: The estimator chain.
        watchdog: Sensor watchdog (default: 0.2 s timeout, default freeze times).
        tracker: Sequence tracker (default settings).
        stale_repeat: While stale, :meth:`tick` re-emits the stale result every this many
            seconds [s] (the first one as soon as the stream turns stale).
    """

    def __init__(
        self,
        pipeline: Pipeline,
        watchdog: SensorWatchdog | None = None,
        tracker: SequenceTracker | None = None,
        *,
        stale_repeat: float = 0.5,
    ) -> None:
        self.pipeline = pipeline
        self.watchdog = watchdog if watchdog is not None else SensorWatchdog()
        self.tracker = tracker if tracker is not None else SequenceTracker()
        self.stale_repeat = stale_repeat
        self._lock = threading.Lock()
        self._received = 0
        self._malformed = dict.fromkeys(MALFORMED_REASONS, 0)
        self._pipeline_errors = 0
        self._published = 0
        self._last: ServiceUpdate | None = None
        self._last_tick_emit = -math.inf

    @property
    def last_update(self) -> ServiceUpdate | None:
        """The latest published update (result, sensor packet, pipeline output)."""
        return self._last

    def counters(self) -> Counters:
        """Snapshot of the counts."""
        with self._lock:
            tr, wd = self.tracker, self.watchdog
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
            )

    def next_deadline(self) -> float | None:
        """Receiver time at which :meth:`tick` must run to flag a silent stream [s]."""
        return self.watchdog.deadline()

    def handle(
        self, datagram: bytes | bytearray | memoryview, recv_time: float
    ) -> ResultPacket | None:
        """Process one datagram received at ``recv_time`` [s, monotonic].

        Returns:
            The result to publish, or None when the datagram was malformed, late or a
            duplicate (each counted).
        """
        with self._lock:
            self._received += 1
            try:
                pkt = decode_sensor(datagram)
            except PacketError as e:
                self._malformed[e.reason] = self._malformed.get(e.reason, 0) + 1
                return None
            if self.tracker.accept(pkt.seq) is not SeqVerdict.ACCEPTED:
                return None
            wd = self.watchdog.observe(pkt, recv_time)
            try:
                out: PipelineResult | None = self.pipeline.process(pkt.as_dict())
            except Exception:  # a live service must keep running; counted and logged
                self._pipeline_errors += 1
                if self._pipeline_errors == 1 or self._pipeline_errors % 1000 == 0:
                    log.exception("pipeline failed (%d failures so far)", self._pipeline_errors)
                out = None
            res = self._result(pkt, out, wd)
            return self._publish(ServiceUpdate(res, pkt, out, recv_time))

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
            self._received += 1
            if self.tracker.accept(pkt.seq) is not SeqVerdict.ACCEPTED:
                return None
            wd = self.watchdog.observe(pkt, recv_time)
            if channel_faults:
                wd = WatchdogStatus(
                    stale=True, frozen=wd.frozen, fault_channels=wd.fault_channels | channel_faults
                )
            try:
                out: PipelineResult | None = self.pipeline.process(pkt.as_dict())
            except Exception:  # a live service must keep running; counted and logged
                self._pipeline_errors += 1
                if self._pipeline_errors == 1 or self._pipeline_errors % 1000 == 0:
                    log.exception("pipeline failed (%d failures so far)", self._pipeline_errors)
                out = None
            res = self._result(pkt, out, wd)
            return self._publish(ServiceUpdate(res, pkt, out, recv_time))

    def tick(self, now: float) -> ResultPacket | None:
        """Run the watchdog at receiver time ``now`` [s] without a packet.

        Returns:
            A stale result (status unknown, :data:`Fault.STALE`, tick flag, last known
            numbers) when the stream has just turned stale or every ``stale_repeat`` seconds
            while it stays stale; otherwise None.
        """
        with self._lock:
            was_stale = self.watchdog.status.stale
            wd = self.watchdog.check(now)
            if not wd.stale:
                return None
            if was_stale and now - self._last_tick_emit < self.stale_repeat:
                return None
            self._last_tick_emit = now
            last = self._last
            if last is None:  # stale before any result: nothing to repeat
                return None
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
                faults=(prev.faults & ~Fault.FROZEN) | wd.faults,
                fault_channels=wd.fault_channels,
                flags=RESULT_FLAG_TICK,
            )
            return self._publish(ServiceUpdate(res, None, last.pipeline, now))

    def _publish(self, update: ServiceUpdate) -> ResultPacket:
        self._last = update
        self._published += 1
        return update.result

    @staticmethod
    def _result(pkt: SensorPacket, out: PipelineResult | None, wd: WatchdogStatus) -> ResultPacket:
        faults = wd.faults
        if out is None:
            faults |= Fault.PIPELINE_ERROR
            return ResultPacket(
                seq=pkt.seq,
                t=pkt.t,
                payload_mass=math.nan,
                payload_mvrms=math.nan,
                payload_sigma=math.nan,
                min_margin=math.nan,
                allowable_kg=math.nan,
                cog=_NAN3,
                status=Status.UNKNOWN,
                faults=faults,
                fault_channels=wd.fault_channels,
            )
        if not out.valid:
            faults |= Fault.INVALID_ESTIMATE
        status = Status.from_name(out.status) if wd.ok else Status.UNKNOWN
        c = out.cog
        return ResultPacket(
            seq=pkt.seq,
            t=pkt.t,
            payload_mass=float(out.payload_mass),
            payload_mvrms=float(out.payload_mvrms),
            payload_sigma=float(out.payload_sigma),
            min_margin=float(out.min_margin),
            allowable_kg=float(out.allowable_kg),
            cog=(float(c[0]), float(c[1]), float(c[2])),
            status=status,
            faults=faults,
            fault_channels=wd.fault_channels,
        )
