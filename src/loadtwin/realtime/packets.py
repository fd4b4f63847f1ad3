"""Binary UDP packet formats: sensor packets in, result packets out.

Both formats are little-endian with a fixed layout and no padding (``struct`` prefix ``<``).
Every packet starts with a 4-byte magic, a ``uint16`` version and a ``uint16`` flags word, so a
receiver can tell the format and version before it looks at the size.

Sensor packet ``LTSP``, version 1 (140 bytes)
---------------------------------------------
The channels are :data:`loadtwin.io.schema.SENSOR_NAMES`, in that order, in SI units exactly as
in a log. Version 1 is tied to the 15 channels of log schema version 1; adding, removing or
reordering a channel requires a new packet version.

====== ==== ======== ================= =======
offset size type     field             unit
====== ==== ======== ================= =======
0      4    char[4]  magic ``b"LTSP"``  -
4      2    uint16   version (= 1)     -
6      2    uint16   flags (reserved)  -
8      4    uint32   seq               -
12     8    float64  t                 s
20     8    float64  pitch             rad
28     8    float64  roll              rad
36     8    float64  axle_roll         rad
44     8    float64  acc_x             m/s^2
52     8    float64  acc_y             m/s^2
60     8    float64  acc_z             m/s^2
68     8    float64  gyro_x            rad/s
76     8    float64  gyro_y            rad/s
84     8    float64  gyro_z            rad/s
92     8    float64  arm_angle         rad
100    8    float64  implement_angle   rad
108    8    float64  p_arm_cap         Pa
116    8    float64  p_arm_rod         Pa
124    8    float64  p_imp_cap         Pa
132    8    float64  p_imp_rod         Pa
====== ==== ======== ================= =======

* ``seq`` counts packets modulo 2**32 (it wraps); the receiver orders packets by it.
* ``t`` is the sample time of the sender's clock [s] (the log's ``t``).
* ``flags`` are reserved: senders write 0, receivers ignore them.

The decoder checks, in this order, and raises :class:`~loadtwin.errors.PacketError` with
``reason``: ``'size'`` (shorter than the magic, or not exactly 140 bytes once magic and version
are known), ``'magic'``, ``'version'``, ``'nan'`` (``t`` or any channel NaN or ±inf) and
``'range'`` (a channel outside its schema range ``[lo, hi]``, inclusive). The encoder does not
validate ranges, so tests and replays can send out-of-range data on purpose.

Result packet ``LTRS``, version 2 (204 bytes)
---------------------------------------------
Version 2 is version 1 (the first 92 bytes, same layout) followed by the data's age, an event
code and the service's live counters. Version 1 packets (92 bytes) are still decoded (the new
fields then take their defaults); :func:`encode_result` writes version 2 unless asked for 1.

====== ==== ========== ===================== =====
offset size type       field                 unit
====== ==== ========== ===================== =====
0      4    char[4]    magic ``b"LTRS"``      -
4      2    uint16     version (= 2)         -
6      2    uint16     flags                 -
8      4    uint32     seq                   -
12     8    float64    t                     s
20     8    float64    payload_mass          kg
28     8    float64    payload_mvrms         kg
36     8    float64    payload_sigma         kg
44     8    float64    min_margin            m
52     8    float64    allowable_kg          kg
60     8    float64    cog_x                 m
68     8    float64    cog_y                 m
76     8    float64    cog_z                 m
84     1    uint8      status                -
85     1    uint8      event                 -
86     2    uint16     faults                -
88     4    uint32     fault_channels        -
92     8    float64    age                   s
100    104  uint32[26] counters              -
====== ==== ========== ===================== =====

* ``seq`` and ``t`` are copied from the sensor packet the result answers (for a bridged
  result: the missing packet's ``seq`` and its interpolated ``t``). A latency benchmark keeps
  its own send time per ``seq`` and matches results to it (no clock is shared).
* ``flags`` (:class:`ResultFlag`): bit 0 ``TICK`` the result was emitted by the watchdog tick
  (the sensor stream fell silent), ``seq``/``t`` are then those of the last accepted sensor
  packet and the numbers the last known ones; bit 1 ``LAGGING`` the data was older than the
  service's lag limit when processed, or packets were shed to catch up within the last
  second; bit 2 ``BRIDGED`` the sample was missing and was interpolated between its
  neighbours (its sigma widened); bit 3 ``EXTRAPOLATED`` a value was extrapolated beyond the
  last sample (set by a pipeline that does so); bit 4 ``STEADY`` the pipeline reports a steady
  reading; bit 5 ``EVENT`` an event starts at this result, its code in ``event``.
* ``status``: :class:`Status` (0 ok, 1 warning, 2 danger, 3 unknown).
* ``event``: an event code of the pipeline (0 none; the codes belong to the pipeline that
  sets them, e.g. the operator weighing's fill/dump events). Version 1: reserved, 0.
* ``faults``: :class:`Fault` bitmask (1 stale sensor, 2 frozen sensor, 4 invalid estimate,
  8 pipeline error, 16 stuck sensor, 32 recorder stopped, 64 data too old).
* ``fault_channels``: bit ``k`` set when channel ``SENSOR_NAMES[k]`` is stale, frozen or stuck.
* ``age``: receiver time from the datagram's reception (kernel timestamp where available) to
  the publication of this result [s]; NaN when unknown.
* ``counters``: the service's counts since start, :data:`RESULT_COUNTERS` in that order
  (unsigned 32-bit, saturating at 2**32 - 1).
* Float fields may be NaN ("not available"); ``t`` must be finite. The decoder raises
  ``PacketError`` with reason ``'size'``, ``'magic'``, ``'version'`` (naming the versions this
  decoder knows), ``'nan'`` (``t``) or ``'range'`` (status code above 3).
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from loadtwin.errors import PacketError
from loadtwin.io.schema import SENSOR_CHANNELS, SENSOR_NAMES

__all__ = [
    "RESULT_COUNTERS",
    "RESULT_FLAG_TICK",
    "RESULT_MAGIC",
    "RESULT_SIZE",
    "RESULT_V1_SIZE",
    "RESULT_VERSION",
    "SENSOR_MAGIC",
    "SENSOR_SIZE",
    "SENSOR_VERSION",
    "SEQ_MOD",
    "Fault",
    "ResultFlag",
    "ResultPacket",
    "SensorPacket",
    "Status",
    "decode_result",
    "decode_sensor",
    "encode_result",
    "encode_sensor",
]

SEQ_MOD = 1 << 32
"""Sequence numbers are unsigned 32-bit and wrap modulo this."""

SENSOR_MAGIC = b"LTSP"
SENSOR_VERSION = 1
N_CHANNELS = len(SENSOR_NAMES)
_SENSOR = struct.Struct(f"<4sHHId{N_CHANNELS}d")
SENSOR_SIZE = _SENSOR.size
"""Size of a version-1 sensor packet [bytes] (140)."""

RESULT_MAGIC = b"LTRS"
RESULT_VERSION = 2
RESULT_VERSIONS = (1, 2)
"""Result packet versions :func:`decode_result` reads."""

RESULT_COUNTERS: tuple[str, ...] = (
    "received",
    "accepted",
    "malformed_size",
    "malformed_magic",
    "malformed_version",
    "malformed_nan",
    "malformed_range",
    "malformed_auth",
    "untrusted_source",
    "duplicate",
    "late",
    "lost",
    "kernel_drops",
    "resyncs",
    "rejected_jumps",
    "shed",
    "bridged",
    "reordered",
    "pipeline_errors",
    "published",
    "stale_events",
    "frozen_events",
    "stuck_events",
    "recorder_errors",
    "publish_errors",
    "callback_errors",
)
"""Counter names carried by a version-2 result packet, in packet order
(:class:`loadtwin.realtime.stream.Counters` has the meaning of each)."""

_RESULT_V1 = struct.Struct("<4sHHId8dBBHI")
_RESULT = struct.Struct(f"<4sHHId8dBBHId{len(RESULT_COUNTERS)}I")
RESULT_V1_SIZE = _RESULT_V1.size
"""Size of a version-1 result packet [bytes] (92)."""
RESULT_SIZE = _RESULT.size
"""Size of a version-2 result packet [bytes] (204)."""
_U32_MAX = (1 << 32) - 1
_ZERO_COUNTERS: tuple[int, ...] = (0,) * len(RESULT_COUNTERS)


class ResultFlag(enum.IntFlag):
    """Header flags of a result packet (several may be set)."""

    NONE = 0
    TICK = 0x0001
    """Emitted by the watchdog tick, not in answer to a new sensor packet."""
    LAGGING = 0x0002
    """The data was older than the lag limit when processed, or packets were shed lately."""
    BRIDGED = 0x0004
    """A missing sample, interpolated between its neighbours (sigma widened)."""
    EXTRAPOLATED = 0x0008
    """A value was extrapolated beyond the last sample (set by the pipeline)."""
    STEADY = 0x0010
    """The pipeline reports a steady reading."""
    EVENT = 0x0020
    """An event starts at this result; its code is in ``event``."""


RESULT_FLAG_TICK = int(ResultFlag.TICK)
"""Result flags bit: emitted by the watchdog tick, not in answer to a new sensor packet."""

_Buffer = bytes | bytearray | memoryview
_HEAD = struct.Struct("<4sH")  # magic + version, to classify a datagram before its size
_LO: tuple[float, ...] = tuple(c.lo for c in SENSOR_CHANNELS)
_HI: tuple[float, ...] = tuple(c.hi for c in SENSOR_CHANNELS)


class Status(enum.IntEnum):
    """Stability status code carried by result packets."""

    OK = 0
    WARNING = 1
    DANGER = 2
    UNKNOWN = 3

    @classmethod
    def from_name(cls, name: str) -> Status:
        """Code of a pipeline status string (case-insensitive); anything unknown is UNKNOWN."""
        try:
            return cls[name.strip().upper()]
        except KeyError:
            return cls.UNKNOWN


class Fault(enum.IntFlag):
    """Fault bits carried by result packets (several may be set)."""

    NONE = 0
    STALE = 1
    """No sensor packet for longer than the watchdog timeout."""
    FROZEN = 2
    """A sensor channel has repeated a bit-identical value for too long."""
    INVALID_ESTIMATE = 4
    """The pipeline flagged its payload estimate as not valid."""
    PIPELINE_ERROR = 8
    """The pipeline raised while processing the sample."""
    STUCK = 16
    """A pressure channel does not respond while the motion says it must."""
    RECORDER = 32
    """The recorder stopped (e.g. the disk is full); the service goes on without it."""
    LAG = 64
    """The data was older than the service's age limit: status forced to unknown."""


@dataclass(frozen=True)
class SensorPacket:
    """A decoded sensor packet.

    Attributes:
        seq: Sequence number, 0 .. 2**32 - 1.
        t: Sample time [s].
        values: One value per channel in ``SENSOR_NAMES`` order, SI units.
        flags: The header's flags word (reserved; 0 from loadtwin senders).
    """

    seq: int
    t: float
    values: tuple[float, ...]
    flags: int = 0

    def as_dict(self) -> dict[str, float]:
        """``{'t': t, name: value, ...}`` in ``SENSOR_NAMES`` order (SI units)."""
        d = {"t": self.t}
        d.update(zip(SENSOR_NAMES, self.values, strict=True))
        return d

    def array(self) -> np.ndarray:
        """Channel values as a float64 array of shape (N_CHANNELS,)."""
        return np.array(self.values, dtype=np.float64)

    def to_bytes(self) -> bytes:
        """Encode again (same as :func:`encode_sensor`)."""
        return encode_sensor(self.seq, self.t, self.values, flags=self.flags)


@dataclass(frozen=True)
class ResultPacket:
    """A result packet: the estimate answering one sensor packet.

    Attributes:
        seq: Sequence number of the sensor packet answered.
        t: Sample time of that sensor packet [s].
        payload_mass: Payload mass estimate [kg] (NaN if not available).
        payload_mvrms: The pipeline's moving-window payload figure [kg].
        payload_sigma: Standard deviation of the payload estimate [kg].
        min_margin: Smallest stability margin [m].
        allowable_kg: Payload that may still be added before the margin is used up [kg].
        cog: Whole-vehicle centre of gravity (x, y, z) [m].
        status: Stability status.
        faults: Fault bitmask.
        fault_channels: Bit ``k`` set when ``SENSOR_NAMES[k]`` is stale or frozen.
        flags: Header flags (:class:`ResultFlag`).
        event: Event code of the pipeline (0: none).
        age: Receiver time from the datagram's reception to this result [s] (NaN: unknown).
        counters: The service's counts, :data:`RESULT_COUNTERS` in order (zeros: unknown).
        version: Packet version it was decoded from (or is to be encoded as).
    """

    seq: int
    t: float
    payload_mass: float
    payload_mvrms: float
    payload_sigma: float
    min_margin: float
    allowable_kg: float
    cog: tuple[float, float, float]
    status: Status = Status.UNKNOWN
    faults: Fault = Fault.NONE
    fault_channels: int = 0
    flags: int = 0
    event: int = 0
    age: float = math.nan
    counters: tuple[int, ...] = _ZERO_COUNTERS
    version: int = RESULT_VERSION

    @property
    def lagging(self) -> bool:
        """True when the ``LAGGING`` flag is set."""
        return bool(self.flags & ResultFlag.LAGGING)

    @property
    def bridged(self) -> bool:
        """True when the sample was missing and interpolated (``BRIDGED`` flag)."""
        return bool(self.flags & ResultFlag.BRIDGED)

    def counter(self, name: str) -> int:
        """One counter by its :data:`RESULT_COUNTERS` name."""
        return self.counters[RESULT_COUNTERS.index(name)]

    def counters_dict(self) -> dict[str, int]:
        """``{name: count}`` over :data:`RESULT_COUNTERS`."""
        return dict(zip(RESULT_COUNTERS, self.counters, strict=True))

    @property
    def is_tick(self) -> bool:
        """True when emitted by the watchdog tick rather than for a new sensor packet."""
        return bool(self.flags & RESULT_FLAG_TICK)

    def faulted_channels(self) -> tuple[str, ...]:
        """Names of the channels flagged in ``fault_channels``."""
        return tuple(n for k, n in enumerate(SENSOR_NAMES) if self.fault_channels >> k & 1)

    def as_dict(self) -> dict[str, object]:
        """Plain dict (status and faults as names) for JSON and displays."""
        return {
            "seq": self.seq,
            "t": self.t,
            "payload_mass": self.payload_mass,
            "payload_mvrms": self.payload_mvrms,
            "payload_sigma": self.payload_sigma,
            "min_margin": self.min_margin,
            "allowable_kg": self.allowable_kg,
            "cog": list(self.cog),
            "status": self.status.name.lower(),
            "faults": [str(f.name).lower() for f in Fault if f in self.faults],
            "fault_channels": list(self.faulted_channels()),
            "tick": self.is_tick,
            "flags": [str(f.name).lower() for f in ResultFlag if f and f in ResultFlag(self.flags)],
            "event": self.event,
            "age": self.age,
            "counters": self.counters_dict(),
        }

    def to_bytes(self) -> bytes:
        """Encode (same as :func:`encode_result`)."""
        return encode_result(self)


def encode_sensor(
    seq: int, t: float, values: Sequence[float] | np.ndarray, *, flags: int = 0
) -> bytes:
    """Encode one sensor packet (version 1).

    Args:
        seq: Sequence number; taken modulo 2**32.
        t: Sample time [s].
        values: ``N_CHANNELS`` values in ``SENSOR_NAMES`` order, SI units. Not range-checked.
        flags: Reserved header flags (0).

    Raises:
        ValueError: Wrong number of values.
    """
    if len(values) != N_CHANNELS:
        raise ValueError(f"expected {N_CHANNELS} channel values, got {len(values)}")
    return _SENSOR.pack(SENSOR_MAGIC, SENSOR_VERSION, flags, seq % SEQ_MOD, t, *values)


def _check_head(data: _Buffer, magic: bytes, version: int, size: int) -> None:
    """Raise PacketError for a wrong magic, version or size, in that order."""
    n = len(data)
    if n < 4:
        raise PacketError("size", f"{n} bytes, shorter than the magic")
    if data[:4] != magic:
        raise PacketError("magic", f"magic {bytes(data[:4])!r}, expected {magic!r}")
    if n < _HEAD.size:
        raise PacketError("size", f"{n} bytes, shorter than the header")
    got = _HEAD.unpack_from(data)[1]
    if got != version:
        raise PacketError("version", f"version {got}, expected {version}")
    if n != size:
        raise PacketError("size", f"{n} bytes, expected {size}")


def decode_sensor(data: _Buffer) -> SensorPacket:
    """Decode and validate one sensor packet.

    Raises:
        PacketError: ``reason`` in ``{'size', 'magic', 'version', 'nan', 'range'}``.
    """
    _check_head(data, SENSOR_MAGIC, SENSOR_VERSION, SENSOR_SIZE)
    _, _, flags, seq, t, *vals = _SENSOR.unpack(data)
    isfinite = math.isfinite
    if not isfinite(t):
        raise PacketError("nan", f"t = {t}")
    for k, v in enumerate(vals):
        if not isfinite(v):
            raise PacketError("nan", f"{SENSOR_NAMES[k]} = {v}")
    for k, v in enumerate(vals):
        if not _LO[k] <= v <= _HI[k]:
            raise PacketError(
                "range", f"{SENSOR_NAMES[k]} = {v:g} outside [{_LO[k]:g}, {_HI[k]:g}]"
            )
    return SensorPacket(seq=seq, t=t, values=tuple(vals), flags=flags)


def encode_result(r: ResultPacket, version: int | None = None) -> bytes:
    """Encode one result packet, as ``version`` (default: ``r.version``, normally 2).

    Version 1 drops the age, the event code and the counters (for consumers not updated yet).

    Raises:
        ValueError: Unknown version, or not ``len(RESULT_COUNTERS)`` counters.
    """
    v = r.version if version is None else version
    head = (
        RESULT_MAGIC,
        v,
        r.flags,
        r.seq % SEQ_MOD,
        r.t,
        r.payload_mass,
        r.payload_mvrms,
        r.payload_sigma,
        r.min_margin,
        r.allowable_kg,
        r.cog[0],
        r.cog[1],
        r.cog[2],
        int(r.status),
    )
    if v == 1:
        return _RESULT_V1.pack(*head, 0, int(r.faults), r.fault_channels)
    if v != 2:
        raise ValueError(f"result packet version {v}; known: {RESULT_VERSIONS}")
    if len(r.counters) != len(RESULT_COUNTERS):
        raise ValueError(f"expected {len(RESULT_COUNTERS)} counters, got {len(r.counters)}")
    counts = [c if 0 <= c <= _U32_MAX else (_U32_MAX if c > 0 else 0) for c in r.counters]
    return _RESULT.pack(*head, r.event & 0xFF, int(r.faults), r.fault_channels, r.age, *counts)


def decode_result(data: _Buffer) -> ResultPacket:
    """Decode one result packet, version 1 or 2. Float fields may be NaN; ``t`` finite.

    Raises:
        PacketError: ``reason`` in ``{'size', 'magic', 'version', 'nan', 'range'}``.
    """
    n = len(data)
    if n < 4:
        raise PacketError("size", f"{n} bytes, shorter than the magic")
    if data[:4] != RESULT_MAGIC:
        raise PacketError("magic", f"magic {bytes(data[:4])!r}, expected {RESULT_MAGIC!r}")
    if n < _HEAD.size:
        raise PacketError("size", f"{n} bytes, shorter than the header")
    version = _HEAD.unpack_from(data)[1]
    if version not in RESULT_VERSIONS:
        raise PacketError(
            "version",
            f"result packet version {version}; this loadtwin reads versions "
            f"{', '.join(map(str, RESULT_VERSIONS))} (a newer sender: update loadtwin)",
        )
    size = RESULT_V1_SIZE if version == 1 else RESULT_SIZE
    if n != size:
        raise PacketError("size", f"{n} bytes, expected {size} for version {version}")
    if version == 1:
        fields = _RESULT_V1.unpack(data)
        age, counters, event = math.nan, _ZERO_COUNTERS, 0
    else:
        fields = _RESULT.unpack(data)
        age, counters, event = fields[17], tuple(fields[18:]), fields[14]
    (_, _, flags, seq, t, mass, mvrms, sigma, margin, allow, cx, cy, cz, status) = fields[:14]
    faults, chans = fields[15], fields[16]
    if not math.isfinite(t):
        raise PacketError("nan", f"t = {t}")
    if status > Status.UNKNOWN:
        raise PacketError("range", f"status code {status}")
    return ResultPacket(
        seq=seq,
        t=t,
        payload_mass=mass,
        payload_mvrms=mvrms,
        payload_sigma=sigma,
        min_margin=margin,
        allowable_kg=allow,
        cog=(cx, cy, cz),
        status=Status(status),
        faults=Fault(faults),
        fault_channels=chans,
        flags=flags,
        event=event,
        age=age,
        counters=counters,
        version=version,
    )
