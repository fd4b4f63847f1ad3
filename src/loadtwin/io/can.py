"""CAN: decode frames with a DBC and a map file into log samples, encode logs as frames, files.

:class:`CanCodec` joins a DBC (cantools) and the ``[can]`` section of a map file
(:mod:`loadtwin.io.channelmap`). It checks that every mapped message and signal exists in the
DBC and that the map's unit is the DBC signal's unit (a pressure the DBC declares in bar must be
mapped as bar; it is converted to Pa); errors name the map file, line and field.

Decoding (:meth:`CanCodec.decode`): a frame's raw signal values, the DBC scaling, then the
map's ``unit_factor * (scale * value + offset)``. In 29-bit (J1939) frames an unsigned raw
value above the J1939 valid range (``0xFAFF`` for 16 bits, ``0xFA`` for 8, ``0xFAFFFFFF`` for
32; *assumed* from memory of J1939-71) is the sender's error / not-available code and decodes
to NaN, a sensor fault. :class:`~loadtwin.io.fusion.Fuser` turns the decoded frames into
samples (trigger: the map's ``sample_on`` message).

Encoding (:meth:`CanCodec.frames`): each log row becomes the frames due at its time: a message
is sent when its cycle time (DBC ``GenMsgCycleTime``, 0: every row) has passed since it was
last sent, the ``sample_on`` message last so that the receiver's sample sees the row's other
values. A value that does not fit its signal (NaN, out of range) is sent as the J1939
not-available code in a 29-bit frame; an 11-bit (CANopen) frame with such a value is not sent.

Files (:func:`read_can_file`, :func:`write_can_file`) use python-can's readers and writers
(``.log`` candump, ``.asc`` Vector ASCII, ``.blf`` Vector binary, by suffix).

:func:`bus_load` computes the bus load of the mapped messages at their cycle times from the
CAN 2.0 frame layout (bit counts from memory of ISO 11898-1, *assumed*): a data frame of ``n``
bytes is ``47 + 8 n`` bits with an 11-bit identifier and ``67 + 8 n`` with a 29-bit one
(interframe space included), plus at most ``floor((34 + 8 n - 1) / 4)`` resp.
``floor((54 + 8 n - 1) / 4)`` stuff bits.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from loadtwin.errors import FileFormatError, LogFormatError
from loadtwin.io.channelmap import CanMap, ChannelMap, MapFileError, normalize_unit
from loadtwin.io.fusion import FusedSample, Fuser, OutOfOrderError
from loadtwin.io.schema import CHANNELS_BY_NAME, SENSOR_NAMES

__all__ = [
    "REFERENCE_DBC",
    "BusLoad",
    "CanCodec",
    "DbcFileError",
    "MessageLoad",
    "frame_bits",
    "load_dbc",
    "read_can_file",
    "write_can_file",
]

REFERENCE_DBC = Path(__file__).resolve().parent / "reference.dbc"
"""The reference retrofit DBC shipped with loadtwin (``--dbc reference``)."""

TIMEOUT_CYCLES = 2.5
"""Default timeout of a signal: this many cycle times of its message [-]."""

CAN_FILE_SUFFIXES = (".log", ".asc", ".blf")
"""CAN log files read and written (python-can: candump, Vector ASC, Vector BLF)."""

_NA_LIMIT = {8: 0xFA, 16: 0xFAFF, 32: 0xFAFFFFFF}  # J1939 valid range top (assumed)
_NA_CODE = {8: 0xFF, 16: 0xFFFF, 32: 0xFFFFFFFF}  # J1939 "not available" (assumed)
_EPS_T = 1e-6  # [s] tolerance of the cycle-time schedule


class DbcFileError(FileFormatError):
    """A DBC file cannot be read."""

    kind = "dbc"


def load_dbc(path: str | Path) -> Any:
    """Read a DBC with cantools (``'reference'``: :data:`REFERENCE_DBC`).

    Raises:
        DbcFileError: Missing or unparsable file.
    """
    import cantools

    p = REFERENCE_DBC if str(path) == "reference" else Path(path)
    if not p.exists():
        raise DbcFileError("no such file", path=p)
    try:
        return cantools.database.load_file(str(p), database_format="dbc")
    except Exception as e:  # cantools raises its own ParseError and others
        raise DbcFileError(f"cannot parse: {e}", path=p) from e


def frame_bits(length: int, extended: bool, *, stuffing: bool) -> int:
    """Bits on the wire of one CAN 2.0 data frame of ``length`` bytes (interframe space
    included), with the worst-case stuff bits if ``stuffing``."""
    base = 67 + 8 * length if extended else 47 + 8 * length
    if not stuffing:
        return base
    stuffable = (54 if extended else 34) + 8 * length
    return base + (stuffable - 1) // 4


@dataclass(frozen=True)
class MessageLoad:
    """One message's share of the bus.

    Attributes:
        name: DBC message name.
        frame_id: Arbitration id.
        extended: 29-bit identifier.
        length: Data bytes.
        rate_hz: Frames per second [1/s].
        bits: Bits per frame without / with worst-case stuffing.
        load: Share of the bus without / with worst-case stuffing [-].
    """

    name: str
    frame_id: int
    extended: bool
    length: int
    rate_hz: float
    bits: tuple[int, int]
    load: tuple[float, float]


@dataclass(frozen=True)
class BusLoad:
    """Bus load of a set of messages at a bitrate.

    Attributes:
        bitrate: [bit/s].
        messages: Per message.
    """

    bitrate: int
    messages: tuple[MessageLoad, ...]

    @property
    def total(self) -> tuple[float, float]:
        """Bus load without / with worst-case stuffing [-] (1.0 = a full bus)."""
        return (
            sum(m.load[0] for m in self.messages),
            sum(m.load[1] for m in self.messages),
        )

    def markdown(self) -> str:
        """A Markdown table of the figures."""
        out = [
            f"Bus load at {self.bitrate / 1000:g} kbit/s (CAN 2.0 frame bits; worst-case "
            "stuffing in the last column)",
            "",
            "| message | id | bytes | rate [Hz] | bits/frame | load [%] | load, stuffed [%] |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        for m in self.messages:
            ident = f"0x{m.frame_id:08X}" if m.extended else f"0x{m.frame_id:03X}"
            out.append(
                f"| {m.name} | {ident} | {m.length} | {m.rate_hz:g} | {m.bits[0]}/{m.bits[1]} | "
                f"{100 * m.load[0]:.1f} | {100 * m.load[1]:.1f} |"
            )
        t = self.total
        out.append(f"| **total** | | | | | **{100 * t[0]:.1f}** | **{100 * t[1]:.1f}** |")
        return "\n".join(out)

    def line(self) -> str:
        """One line: the total."""
        t = self.total
        return (
            f"CAN bus load at {self.bitrate / 1000:g} kbit/s: {100 * t[0]:.1f} % "
            f"({100 * t[1]:.1f} % with worst-case bit stuffing), "
            f"{sum(m.rate_hz for m in self.messages):g} frames/s"
        )


@dataclass
class _Sig:
    channel: str
    name: str
    entry: Any  # CanSignalMap
    scale: float
    offset: float
    length: int
    signed: bool
    raw_lo: int
    raw_hi: int  # highest valid raw value


@dataclass
class _Msg:
    name: str
    frame_id: int
    extended: bool
    length: int
    cycle: float  # [s], 0: unknown
    definition: Any
    sigs: list[_Sig] = field(default_factory=list)

    @property
    def j1939(self) -> bool:
        return self.extended


class CanCodec:
    """A DBC and a map's ``[can]`` section: frames <-> channel values; see the module docstring.

    Args:
        dbc: A cantools database, or a DBC path (``'reference'``).
        channel_map: The map file (its ``[can]`` section is used).

    Raises:
        MapFileError: A mapped message or signal not in the DBC, a unit that is not the DBC
            signal's, a message without a cycle time and the signal without a ``timeout``.
    """

    def __init__(self, dbc: Any, channel_map: ChannelMap) -> None:
        if isinstance(dbc, str | Path):
            dbc = load_dbc(dbc)
        self.db = dbc
        self.map = channel_map
        cm: CanMap = channel_map.require_can()
        self.can_map = cm
        self.trigger = cm.sample_on
        self.bitrate = cm.bitrate
        self._by_key: dict[tuple[int, bool], _Msg] = {}
        self.messages: dict[str, _Msg] = {}
        timeouts: dict[str, float] = {}
        for k, entry in enumerate(cm.signal):
            where = f"can.signal[{k}]"

            def err(msg: str, key: str, where: str = where) -> MapFileError:
                return MapFileError(
                    msg,
                    path=channel_map.path,
                    field=f"{where}.{key}",
                    line=channel_map.line(f"{where}.{key}") or channel_map.line(where),
                )

            try:
                mdef = dbc.get_message_by_name(entry.message)
            except KeyError:
                raise err(f"message {entry.message!r} is not in the DBC", "message") from None
            try:
                sdef = mdef.get_signal_by_name(entry.signal)
            except KeyError:
                raise err(
                    f"signal {entry.signal!r} is not in message {entry.message!r} of the DBC",
                    "signal",
                ) from None
            dbc_unit = normalize_unit(sdef.unit or "")
            if dbc_unit != normalize_unit(entry.unit):
                raise err(
                    f"the DBC declares {entry.signal} in {sdef.unit or 'no unit'!r} but the map "
                    f"says {entry.unit!r}: a mismatch is refused",
                    "unit",
                )
            msg = self.messages.get(mdef.name)
            if msg is None:
                cycle = float(mdef.cycle_time or 0) / 1000.0
                msg = _Msg(
                    mdef.name, mdef.frame_id, mdef.is_extended_frame, mdef.length, cycle, mdef
                )
                self.messages[mdef.name] = msg
                self._by_key[(mdef.frame_id, mdef.is_extended_frame)] = msg
            if entry.timeout is not None:
                timeouts[entry.channel] = entry.timeout
            elif msg.cycle > 0:
                timeouts[entry.channel] = TIMEOUT_CYCLES * msg.cycle
            else:
                raise err(
                    f"message {mdef.name} has no GenMsgCycleTime in the DBC: give a timeout",
                    "timeout",
                )
            n = int(sdef.length)
            if sdef.is_signed:
                lo, hi = -(1 << (n - 1)), (1 << (n - 1)) - 1
            else:
                lo, hi = 0, _NA_LIMIT.get(n, (1 << n) - 1) if msg.j1939 else (1 << n) - 1
            msg.sigs.append(
                _Sig(
                    entry.channel,
                    sdef.name,
                    entry,
                    float(sdef.scale),
                    float(sdef.offset),
                    n,
                    bool(sdef.is_signed),
                    lo,
                    hi,
                )
            )
        self.timeouts = timeouts

    # -- decoding ---------------------------------------------------------------------------

    def fuser(self, *, strict: bool, restart_after: float | None = None) -> Fuser:
        """A fuser for this map (trigger ``sample_on``, the timeouts)."""
        return Fuser(self.trigger, self.timeouts, strict=strict, restart_after=restart_after)

    def message_for(self, frame_id: int, extended: bool) -> str | None:
        """Name of the mapped message with this id, or None."""
        m = self._by_key.get((frame_id, extended))
        return None if m is None else m.name

    def decode(
        self, frame_id: int, extended: bool, data: bytes | bytearray
    ) -> tuple[str, dict[str, float]] | None:
        """Channel values [SI] of one frame, or None for an unmapped id.

        A raw value outside the signal's valid range (J1939 error / not available) is NaN.
        A frame shorter than the DBC's length gives NaN for every channel in it.
        """
        m = self._by_key.get((frame_id, extended))
        if m is None:
            return None
        out: dict[str, float] = {}
        try:
            raw = m.definition.decode(bytes(data), decode_choices=False, scaling=False)
        except Exception:  # short or malformed frame: every value of it is not available
            return m.name, {s.channel: math.nan for s in m.sigs}
        for s in m.sigs:
            r = int(raw[s.name])
            if r < s.raw_lo or r > s.raw_hi:
                out[s.channel] = math.nan
            else:
                out[s.channel] = s.entry.to_si(r * s.scale + s.offset)
        return m.name, out

    # -- encoding ---------------------------------------------------------------------------

    def encode(self, name: str, values: Mapping[str, float]) -> bytes | None:
        """The data bytes of message ``name`` for channel values [SI]; None when an 11-bit
        message has a value that does not fit (see the module docstring)."""
        m = self.messages[name]
        raws: dict[str, int] = {}
        for sdef in m.definition.signals:
            raws[sdef.name] = _NA_CODE.get(sdef.length, 0) if m.j1939 and not sdef.is_signed else 0
        for s in m.sigs:
            v = values.get(s.channel, math.nan)
            phys = s.entry.from_si(v) if math.isfinite(v) else math.nan
            r = (phys - s.offset) / s.scale
            if math.isfinite(r) and s.raw_lo <= round(r) <= s.raw_hi:
                raws[s.name] = round(r)
            elif m.j1939 and not s.signed:
                raws[s.name] = _NA_CODE.get(s.length, (1 << s.length) - 1)
            else:
                return None
        data: bytes = m.definition.encode(raws, scaling=False, strict=False)
        return data

    def frames(self, df: pd.DataFrame) -> Iterator[tuple[int, float, str, bytes]]:
        """``(row, t, message name, data)`` for every frame of a log, in time order; see the
        module docstring (cycle times, ``sample_on`` last in its row)."""
        t = df["t"].to_numpy(dtype=float)
        cols = {n: df[n].to_numpy(dtype=float) for n in SENSOR_NAMES}
        order = [n for n in self.messages if n != self.trigger] + [self.trigger]
        due = dict.fromkeys(order, -math.inf)
        for i in range(len(t)):
            ti = float(t[i])
            row = {n: float(cols[n][i]) for n in SENSOR_NAMES}
            for name in order:
                if ti + _EPS_T < due[name]:
                    continue
                cyc = self.messages[name].cycle
                due[name] = ti + cyc if due[name] == -math.inf else max(due[name] + cyc, ti)
                data = self.encode(name, row)
                if data is not None:
                    yield i, ti, name, data

    def frame_id(self, name: str) -> tuple[int, bool]:
        """``(arbitration id, extended)`` of message ``name``."""
        m = self.messages[name]
        return m.frame_id, m.extended

    # -- figures ----------------------------------------------------------------------------

    def resolution(self, channel: str) -> float:
        """One raw step of the channel's signal in SI units [SI]."""
        for m in self.messages.values():
            for s in m.sigs:
                if s.channel == channel:
                    return abs(s.scale * s.entry.scale * s.entry.factor)
        raise KeyError(channel)

    def resolutions(self) -> dict[str, float]:
        """:meth:`resolution` of every channel, in ``SENSOR_NAMES`` order [SI]."""
        return {n: self.resolution(n) for n in SENSOR_NAMES}

    def signal_of(self, channel: str) -> tuple[str, str]:
        """``(message, signal)`` of a channel."""
        for m in self.messages.values():
            for s in m.sigs:
                if s.channel == channel:
                    return m.name, s.name
        raise KeyError(channel)

    def bus_load(
        self, bitrate: int | None = None, rates: Mapping[str, float] | None = None
    ) -> BusLoad:
        """Bus load of the mapped messages at their cycle times (or ``rates`` [Hz])."""
        br = int(bitrate or self.bitrate)
        rows = []
        for m in self.messages.values():
            rate = (rates or {}).get(m.name, 1.0 / m.cycle if m.cycle > 0 else math.nan)
            b = (
                frame_bits(m.length, m.extended, stuffing=False),
                frame_bits(m.length, m.extended, stuffing=True),
            )
            rows.append(
                MessageLoad(
                    m.name,
                    m.frame_id,
                    m.extended,
                    m.length,
                    rate,
                    b,
                    (rate * b[0] / br, rate * b[1] / br),
                )
            )
        return BusLoad(br, tuple(rows))

    def resolution_table(self, noise: Mapping[str, float] | None = None) -> str:
        """A Markdown table: channel, message, signal, unit, resolution [SI] (and the noise)."""
        out = [
            "| channel | message | signal | unit | resolution [SI] |"
            + (" sensor noise [SI] | noise / resolution |" if noise else "")
        ]
        out.append("| --- " * (7 if noise else 5) + "|")
        for n in SENSOR_NAMES:
            msg, sig = self.signal_of(n)
            res = self.resolution(n)
            unit = CHANNELS_BY_NAME[n].unit
            line = f"| {n} | {msg} | {sig} | {self._entry(n).unit} | {res:.3g} {unit} |"
            if noise:
                nz = noise.get(n, math.nan)
                line += f" {nz:.3g} | {nz / res:.0f} |"
            out.append(line)
        return "\n".join(out)

    def _entry(self, channel: str) -> Any:
        return self.can_map.by_channel()[channel]


# -- files ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImportStats:
    """What an import did.

    Attributes:
        frames: Frames (or messages) read.
        used: Frames of mapped messages.
        samples: Samples (rows) made.
        faulted_samples: Rows with at least one missing or stale channel.
        latency_max: Per channel, the largest age of its value in a sample [s].
        latency_median: Per channel, the median age [s].
    """

    frames: int
    used: int
    samples: int
    faulted_samples: int
    latency_max: dict[str, float]
    latency_median: dict[str, float]

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly (for the log's metadata)."""
        return {
            "frames": self.frames,
            "used": self.used,
            "samples": self.samples,
            "faulted_samples": self.faulted_samples,
            "latency_max_s": self.latency_max,
            "latency_median_s": self.latency_median,
        }


def samples_frame(samples: Sequence[FusedSample]) -> pd.DataFrame:
    """Fused samples as a log table (``t`` + sensor channels, NaN where faulted)."""
    t = np.array([s.t for s in samples], dtype=float)
    v = np.array([s.values for s in samples], dtype=float).reshape(len(samples), -1)
    df = pd.DataFrame(v, columns=list(SENSOR_NAMES))
    df.insert(0, "t", t)
    return df


def sample_stats(frames: int, used: int, samples: Sequence[FusedSample]) -> ImportStats:
    """Statistics of a list of fused samples."""
    lat = np.array([s.latency for s in samples], dtype=float).reshape(len(samples), -1)
    mx: dict[str, float] = {}
    med: dict[str, float] = {}
    for k, n in enumerate(SENSOR_NAMES):
        col = lat[:, k][np.isfinite(lat[:, k])]
        mx[n] = float(col.max()) if col.size else math.nan
        med[n] = float(np.median(col)) if col.size else math.nan
    return ImportStats(
        frames=frames,
        used=used,
        samples=len(samples),
        faulted_samples=sum(1 for s in samples if s.faults),
        latency_max=mx,
        latency_median=med,
    )


def read_can_file(path: str | Path, codec: CanCodec) -> tuple[pd.DataFrame, ImportStats]:
    """Read a candump ``.log``, ``.asc`` or ``.blf`` file into a log table.

    Returns:
        The log table (``t`` = the ``sample_on`` frames' timestamps [s]; NaN where a channel
        is missing or stale; a ``sample_on`` frame stamped as the one before it makes no
        second row) and the import statistics.

    Raises:
        LogFormatError: Unknown suffix, unreadable file, no frame of the ``sample_on``
            message, frames out of time order (naming the frame), or a mapped signal that
            never appears in the file.
    """
    import can

    p = Path(path)
    if p.suffix.lower() not in CAN_FILE_SUFFIXES:
        raise LogFormatError(
            f"unknown CAN file type {p.suffix!r} (expected {', '.join(CAN_FILE_SUFFIXES)})",
            path=p,
        )
    if not p.exists():
        raise LogFormatError("no such file", path=p)
    fuser = codec.fuser(strict=True)
    samples: list[FusedSample] = []
    seen: set[str] = set()
    frames = used = 0
    try:
        with can.LogReader(p) as reader:
            for msg in reader:
                frames += 1
                if msg.is_error_frame or msg.is_remote_frame:
                    continue
                dec = codec.decode(msg.arbitration_id, msg.is_extended_id, msg.data)
                if dec is None:
                    continue
                used += 1
                name, vals = dec
                seen.add(name)
                try:
                    s = fuser.update(float(msg.timestamp), name, vals)
                except OutOfOrderError as e:
                    raise LogFormatError(
                        f"frame {frames} ({name}, t = {e.t:.6f} s) is earlier than a frame "
                        f"before it (t = {e.newest:.6f} s): frames out of order",
                        path=p,
                        row=frames - 1,
                    ) from None
                if s is not None and (not samples or s.t > samples[-1].t):
                    samples.append(s)  # a sample_on frame at the time of the last: dropped
    except LogFormatError:
        raise
    except Exception as e:  # python-can's readers raise ValueError and others on bad files
        raise LogFormatError(f"cannot read the CAN file: {e}", path=p) from e
    for name, m in codec.messages.items():
        if name not in seen:
            s0 = m.sigs[0]
            raise LogFormatError(
                f"message {name} (signal {s0.name} -> channel {s0.channel}, id "
                f"0x{m.frame_id:X}) never appears in the file",
                path=p,
                field=s0.channel,
            )
    if not samples:
        raise LogFormatError(f"no frame of the sample_on message {codec.trigger}", path=p)
    return samples_frame(samples), sample_stats(frames, used, samples)


def write_can_file(
    df: pd.DataFrame, path: str | Path, codec: CanCodec, channel: str = "can0"
) -> int:
    """Write a log as CAN frames with python-can's writer for the suffix (candump ``.log``,
    ``.asc``, ``.blf``); returns the number of frames.

    Raises:
        LogFormatError: Unknown suffix.
    """
    import can

    p = Path(path)
    if p.suffix.lower() not in CAN_FILE_SUFFIXES:
        raise LogFormatError(
            f"unknown CAN file type {p.suffix!r} (expected {', '.join(CAN_FILE_SUFFIXES)})",
            path=p,
        )
    p.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    writer = can.Logger(p, channel=channel) if p.suffix.lower() == ".log" else can.Logger(p)
    try:
        for _, t, name, data in codec.frames(df):
            fid, ext = codec.frame_id(name)
            writer.on_message_received(
                can.Message(
                    timestamp=t,
                    arbitration_id=fid,
                    is_extended_id=ext,
                    data=data,
                    channel=channel,
                )
            )
            n += 1
    finally:
        writer.stop()
    return n
