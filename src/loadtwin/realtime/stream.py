"""Stream bookkeeping: packet order by sequence number, sensor watchdog, counters.

:class:`SequenceTracker` orders packets by their 32-bit wrapping sequence number (serial number
arithmetic, RFC 1982): the newest accepted ``seq`` is the reference; a packet ahead of it by at
most ``max_jump`` is accepted and the gap is counted as ``lost``; a packet behind it is
dropped, as ``duplicate`` if that ``seq`` was already accepted (last 64 remembered) and as
``late`` otherwise. A jump further ahead than ``max_jump`` or further back than
``max_misorder`` (a sender restart, or a stray or spoofed packet) is followed only after
``confirm`` consecutive packets continue it (then ``resyncs`` += 1); until then each such packet
is dropped and counted in ``rejected_jumps``, so one stray packet cannot move the reference and
make the genuine stream look late.

:class:`SensorWatchdog` raises two kinds of sensor faults:

* **stale**: no accepted packet for ``timeout`` (default 0.2 s) of receiver (monotonic) time.
  Every channel arrives in the same packet, so staleness flags all channels at once. The
  receiver calls :meth:`SensorWatchdog.check` from a periodic tick; its
  :meth:`~SensorWatchdog.deadline` lets a server wake exactly when the timeout expires, so a
  silent stream is flagged within ``timeout`` plus the scheduling jitter (~1 ms). Before the
  first packet the watchdog is not armed (nothing is flagged).
* **frozen**: a channel's value has been bit-identical for longer than its freeze time, in
  *packet* time ``t``, while at least one other channel changed meanwhile (so a sender
  repeating a whole packet, or a fully parked noise-free simulation, is not a freeze). On a
  real machine pressures and IMU signals carry noise, so a constant one is a stuck sensor
  (default 0.2 s). The angle sensors ``arm_angle`` and ``implement_angle`` come from a camera at
  frame rate and legitimately repeat between frames, so they default to 0.5 s. Freeze times are
  configurable per channel; ``None`` or ``inf`` disables the check for that channel (e.g. for
  noise-free simulated data). The check runs on every packet, so a freeze is flagged on the
  first packet after the freeze time has passed. A frozen flag clears when the value changes.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from loadtwin.io.schema import SENSOR_NAMES
from loadtwin.realtime.packets import RESULT_COUNTERS, SEQ_MOD, Fault, SensorPacket

__all__ = [
    "DEFAULT_FREEZE_TIMES",
    "MALFORMED_REASONS",
    "Counters",
    "SensorWatchdog",
    "SeqVerdict",
    "SequenceTracker",
    "StuckDetector",
    "WatchdogStatus",
]

MALFORMED_REASONS: tuple[str, ...] = ("size", "magic", "version", "nan", "range", "auth")
"""Every ``PacketError.reason`` a sensor datagram can be rejected for (``auth``: a missing or
wrong HMAC tag when a key is configured)."""

CAMERA_ANGLE_NAMES: tuple[str, ...] = ("arm_angle", "implement_angle")

DEFAULT_FREEZE_TIMES: Mapping[str, float] = {
    name: (0.5 if name in CAMERA_ANGLE_NAMES else 0.2) for name in SENSOR_NAMES
}
"""Freeze time per channel [s of packet time]: 0.2 s for IMU and pressures, 0.5 s for the
camera-rate angle sensors."""

_HALF = SEQ_MOD >> 1


class SeqVerdict(enum.StrEnum):
    """What :meth:`SequenceTracker.accept` decided."""

    ACCEPTED = "accepted"
    LATE = "late"
    DUPLICATE = "duplicate"
    JUMP = "jump"


class SequenceTracker:
    """Accept packets in sequence order, modulo 2**32.

    Args:
        max_dropout: A confirmed forward jump of at most this many packets counts the gap as
            ``lost``; a larger one is taken as a sender restart (gap not counted).
        max_misorder: A packet at most this far behind the newest is late (or a duplicate);
            one further behind is a restart candidate.
        window: How many recent sequence numbers are remembered to tell duplicates (<= 64).
        max_jump: A packet at most this far ahead of the newest is accepted at once (the gap
            counted ``lost``); one further ahead is a jump candidate.
        confirm: Consecutive packets a jump candidate needs before the tracker follows it
            (>= 1; 1 follows every jump at once).

    Attributes:
        accepted, late, duplicate, lost, resyncs, rejected_jumps: Counts since construction or
            :meth:`reset`. Without resyncs, ``accepted + lost`` equals the span of accepted
            numbers.
    """

    def __init__(
        self,
        max_dropout: int = 65536,
        max_misorder: int = 1000,
        window: int = 64,
        *,
        max_jump: int = 500,
        confirm: int = 3,
    ):
        if not 1 <= window <= 64:
            raise ValueError("window must be in 1..64")
        if confirm < 1 or max_jump < 1:
            raise ValueError("confirm and max_jump must be >= 1")
        self.max_dropout = max_dropout
        self.max_misorder = max_misorder
        self.window = window
        self.max_jump = max_jump
        self.confirm = confirm
        self.reset()

    def reset(self) -> None:
        """Forget the stream and zero the counts."""
        self._newest: int | None = None
        self._seen = 0  # bit i: newest - i was accepted
        self._probe: int | None = None
        self._probe_count = 0
        self.accepted = self.late = self.duplicate = self.lost = self.resyncs = 0
        self.rejected_jumps = 0

    @property
    def newest(self) -> int | None:
        """Newest accepted sequence number, or None before the first packet."""
        return self._newest

    def accept(self, seq: int) -> SeqVerdict:
        """Classify one packet's sequence number and update the counts."""
        seq %= SEQ_MOD
        newest = self._newest
        if newest is None:
            return self._restart(seq, count_resync=False)
        ahead = (seq - newest) % SEQ_MOD
        if ahead == 0:
            self.duplicate += 1
            return SeqVerdict.DUPLICATE
        if ahead < _HALF and ahead <= self.max_jump:
            self.lost += ahead - 1
            mask = (1 << self.window) - 1
            self._seen = ((self._seen << ahead) | 1) & mask if ahead < self.window else 1
            self._newest = seq
            self._probe = None  # a jump must be confirmed without the old stream going on
            self.accepted += 1
            return SeqVerdict.ACCEPTED
        if ahead >= _HALF:
            behind = SEQ_MOD - ahead
            if behind < self.window and self._seen >> behind & 1:
                self.duplicate += 1
                return SeqVerdict.DUPLICATE
            if behind <= self.max_misorder:
                self.late += 1
                return SeqVerdict.LATE
        # a far jump ahead or back: follow it only once it is confirmed
        if self._probe is not None and seq == (self._probe + 1) % SEQ_MOD:
            self._probe_count += 1
        else:
            self._probe_count = 1
        self._probe = seq
        if self._probe_count >= self.confirm:
            if ahead < _HALF and ahead <= self.max_dropout:
                self.lost += ahead - self.confirm
            return self._restart(seq, count_resync=True)
        self.rejected_jumps += 1
        return SeqVerdict.JUMP

    def _restart(self, seq: int, count_resync: bool) -> SeqVerdict:
        self._newest = seq
        self._seen = 1
        self._probe = None
        self._probe_count = 0
        self.resyncs += count_resync
        self.accepted += 1
        return SeqVerdict.ACCEPTED


@dataclass(frozen=True)
class WatchdogStatus:
    """Sensor health after the latest packet or tick.

    Attributes:
        stale: No packet for the watchdog timeout.
        frozen: Names of the frozen channels.
        fault_channels: Bit ``k`` set when ``SENSOR_NAMES[k]`` is stale or frozen.
    """

    stale: bool = False
    frozen: tuple[str, ...] = ()
    fault_channels: int = 0

    @property
    def faults(self) -> Fault:
        """Fault bits: STALE and/or FROZEN."""
        return (Fault.STALE if self.stale else Fault.NONE) | (
            Fault.FROZEN if self.frozen else Fault.NONE
        )

    @property
    def ok(self) -> bool:
        """True when no sensor fault is raised."""
        return not (self.stale or self.frozen)


class SensorWatchdog:
    """Detect silent (stale) and stuck (frozen) sensors; see the module docstring.

    Args:
        timeout: Silence that makes the stream stale [s of receiver time].
        freeze_times: Per-channel freeze time overrides [s of packet time], merged over
            :data:`DEFAULT_FREEZE_TIMES`; ``None`` or ``inf`` disables a channel's check.

    Attributes:
        stale_events: Number of transitions into stale.
        frozen_events: Number of channel transitions into frozen.
    """

    def __init__(
        self, timeout: float = 0.2, freeze_times: Mapping[str, float | None] | None = None
    ) -> None:
        if not timeout > 0.0:
            raise ValueError(f"timeout must be > 0 s, got {timeout}")
        merged: dict[str, float | None] = dict(DEFAULT_FREEZE_TIMES)
        for name, ft in (freeze_times or {}).items():
            if name not in merged:
                raise ValueError(f"unknown channel {name!r} in freeze_times")
            merged[name] = ft
        self.timeout = float(timeout)
        self.freeze_times: tuple[float, ...] = tuple(
            math.inf if ft is None else float(ft) for ft in merged.values()
        )
        self._all = (1 << len(SENSOR_NAMES)) - 1
        self.stale_events = 0
        self.frozen_events = 0
        self.reset()

    def reset(self) -> None:
        """Forget the stream (disarm); event counts are kept."""
        self._last_recv: float | None = None
        self._last_t = -math.inf
        self._last_vals: list[float] = []
        self._since: list[float] = []
        self._frozen_mask = 0
        self._stale = False
        self._status = WatchdogStatus()

    @property
    def status(self) -> WatchdogStatus:
        """Status after the latest :meth:`observe` or :meth:`check`."""
        return self._status

    def deadline(self) -> float | None:
        """Receiver time at which the stream turns stale [s], or None (unarmed or stale)."""
        if self._last_recv is None or self._stale:
            return None
        return self._last_recv + self.timeout

    def observe(self, packet: SensorPacket, recv_time: float) -> WatchdogStatus:
        """Update with an accepted packet received at ``recv_time`` [s, monotonic]."""
        self._last_recv = recv_time
        self._stale = False
        vals, t = packet.values, packet.t
        if not self._last_vals or t < self._last_t:  # first packet, or the sender restarted
            self._since = [t] * len(vals)
        else:
            since, last = self._since, self._last_vals
            for k, v in enumerate(vals):
                if v != last[k]:
                    since[k] = t
        self._last_vals = list(vals)
        self._last_t = t
        newest = max(self._since)
        mask = 0
        for k, (s, ft) in enumerate(zip(self._since, self.freeze_times, strict=True)):
            if t - s > ft and s < newest:
                mask |= 1 << k
        self.frozen_events += (mask & ~self._frozen_mask).bit_count()
        self._frozen_mask = mask
        return self._update()

    def check(self, now: float) -> WatchdogStatus:
        """Re-evaluate staleness at receiver time ``now`` [s] without a packet."""
        if (
            self._last_recv is not None
            and not self._stale
            and now >= self._last_recv + self.timeout  # same sum as deadline()
        ):
            self._stale = True
            self.stale_events += 1
            return self._update()
        return self._status

    def _update(self) -> WatchdogStatus:
        mask = self._frozen_mask
        frozen = tuple(n for k, n in enumerate(SENSOR_NAMES) if mask >> k & 1)
        chans = self._all if self._stale else mask
        self._status = WatchdogStatus(stale=self._stale, frozen=frozen, fault_channels=chans)
        return self._status


STUCK_PAIRS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("arm_angle", ("p_arm_cap", "p_arm_rod")),
    ("implement_angle", ("p_imp_cap", "p_imp_rod")),
)
"""Which pressures must respond to which joint's motion (:class:`StuckDetector`)."""


class StuckDetector:
    """Flag a pressure that does not respond while its joint moves (a stuck sensor, even
    with a little noise on it, which the bit-identical freeze check cannot see).

    The samples are averaged in blocks of ``block_s`` (this averages the sensor noise out);
    over the last ``window_s`` of blocks, when a joint angle's block means span at least
    ``min_motion`` while a pressure of that joint spans less than ``min_span``, that pressure
    is stuck: moving a loader joint through ``min_motion`` changes the cylinder forces (the
    load's lever arm, the acceleration, the flow), so a working sensor's block means vary by
    more than a small ``min_span``, while a stuck one's vary by its noise over the square
    root of the block's sample count. Noise on a stuck sensor larger than about
    ``min_span`` times that root escapes the test. A stuck pressure is
    therefore flagged at the end of the first block after ``window_s`` of such motion, i.e.
    within ``window_s + block_s`` of the motion's start. The flag clears when the pressure
    spans ``min_span`` again over a window.

    Args:
        window_s: Window of the test [s of packet time].
        block_s: Averaging block [s of packet time].
        min_motion: Joint angle span that makes a response mandatory [rad].
        min_span: Smallest pressure span counted as a response [Pa].

    Attributes:
        events: Transitions of a pressure channel into stuck.
    """

    def __init__(
        self,
        window_s: float = 1.0,
        block_s: float = 0.05,
        min_motion: float = 0.15,
        min_span: float = 0.05e5,
    ) -> None:
        if not (0 < block_s < window_s and min_motion > 0 and min_span > 0):
            raise ValueError("need 0 < block_s < window_s, min_motion > 0, min_span > 0")
        self.window_s, self.block_s = float(window_s), float(block_s)
        self.min_motion, self.min_span = float(min_motion), float(min_span)
        self._nblocks = max(2, round(window_s / block_s))
        names = list(SENSOR_NAMES)
        self._idx = [(names.index(a), [names.index(p) for p in ps]) for a, ps in STUCK_PAIRS]
        self._cols = sorted({i for a, ps in self._idx for i in (a, *ps)})
        self.events = 0
        self.reset()

    def reset(self) -> None:
        """Forget the history and the flags (event count kept)."""
        self._t0 = math.nan
        self._sum = dict.fromkeys(self._cols, 0.0)
        self._n = 0
        self._blocks: list[dict[int, float]] = []
        self._mask = 0
        self._last_t = -math.inf

    @property
    def mask(self) -> int:
        """Bit ``k`` set when ``SENSOR_NAMES[k]`` is stuck."""
        return self._mask

    def observe(self, sample: Mapping[str, float]) -> int:
        """Update with one sample; returns :attr:`mask`."""
        t = sample["t"]
        if t < self._last_t:  # a new recording
            self.reset()
        self._last_t = t
        if self._t0 != self._t0:
            self._t0 = t
        vals = [sample[n] for n in SENSOR_NAMES]
        for i in self._cols:
            self._sum[i] += vals[i]
        self._n += 1
        if t - self._t0 >= self.block_s:
            self._blocks.append({i: s / self._n for i, s in self._sum.items()})
            if len(self._blocks) > self._nblocks:
                del self._blocks[0]
            self._sum = dict.fromkeys(self._cols, 0.0)
            self._n = 0
            self._t0 = t
            if len(self._blocks) == self._nblocks:
                self._evaluate()
        return self._mask

    def _evaluate(self) -> None:
        b = self._blocks
        mask = self._mask
        for a, ps in self._idx:
            moved = max(x[a] for x in b) - min(x[a] for x in b) >= self.min_motion
            for p in ps:
                span = max(x[p] for x in b) - min(x[p] for x in b)
                if span >= self.min_span:
                    mask &= ~(1 << p)
                elif moved and not mask >> p & 1:
                    mask |= 1 << p
                    self.events += 1
        self._mask = mask


@dataclass(frozen=True)
class Counters:
    """Snapshot of a service's packet counts.

    Attributes:
        received: Datagrams handed to the service.
        accepted: Sensor packets decoded and accepted in sequence.
        malformed: Rejected datagrams by ``PacketError.reason`` (every reason present).
        late: Valid packets behind the newest accepted one (dropped).
        duplicate: Valid packets whose ``seq`` was already accepted (dropped).
        lost: Sequence numbers skipped in the accepted stream (a packet that turns up later
            anyway is counted in both ``lost`` and ``late``).
        resyncs: Sender restarts recognised by the sequence tracker.
        pipeline_errors: Samples on which the pipeline raised.
        published: Result packets produced (including watchdog-tick results).
        stale_events: Transitions of the stream into stale.
        frozen_events: Channel transitions into frozen.
        untrusted_source: Datagrams from a sender other than the trusted (pinned or
            configured) one, dropped.
        kernel_drops: Datagrams the kernel dropped because the socket buffer was full
            (``SO_RXQ_OVFL`` on Linux; 0 where not available).
        rejected_jumps: Packets with a far sequence jump not (yet) confirmed, dropped.
        shed: Packets skipped without processing because the service was behind.
        bridged: Missing samples interpolated between their neighbours.
        reordered: Packets that arrived out of order and were put back in order.
        stuck_events: Transitions of a pressure channel into stuck.
        recorder_errors: Recorder failures (the recorder stops at the first).
        publish_errors: Result packets the OS refused to send.
        callback_errors: Display or recorder callbacks that raised.
    """

    received: int = 0
    accepted: int = 0
    malformed: Mapping[str, int] = field(
        default_factory=lambda: dict.fromkeys(MALFORMED_REASONS, 0)
    )
    late: int = 0
    duplicate: int = 0
    lost: int = 0
    resyncs: int = 0
    pipeline_errors: int = 0
    published: int = 0
    stale_events: int = 0
    frozen_events: int = 0
    untrusted_source: int = 0
    kernel_drops: int = 0
    rejected_jumps: int = 0
    shed: int = 0
    bridged: int = 0
    reordered: int = 0
    stuck_events: int = 0
    recorder_errors: int = 0
    publish_errors: int = 0
    callback_errors: int = 0

    def packet_counters(self) -> tuple[int, ...]:
        """The counts in :data:`~loadtwin.realtime.packets.RESULT_COUNTERS` order."""
        m = self.malformed
        return tuple(
            m.get(name[10:], 0) if name.startswith("malformed_") else getattr(self, name)
            for name in RESULT_COUNTERS
        )

    @property
    def malformed_total(self) -> int:
        """All rejected datagrams."""
        return sum(self.malformed.values())

    def as_dict(self) -> dict[str, object]:
        """Plain dict for logs and JSON."""
        d: dict[str, object] = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["malformed"] = dict(self.malformed)
        return d
