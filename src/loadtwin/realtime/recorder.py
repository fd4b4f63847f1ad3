"""Record a live session to MCAP: decoded sensor packets in, result packets out.

Two channels, JSON-encoded messages with a JSON Schema each (Foxglove opens them as is):

* ``/loadtwin/sensors`` (schema ``loadtwin.SensorPacket``): ``seq``, ``t`` [s] and every channel
  of ``SENSOR_NAMES`` in SI units.
* ``/loadtwin/results`` (schema ``loadtwin.ResultPacket``): the result packet's fields; NaN
  ("not available") is written as ``null`` because JSON has no NaN.

Message ``log_time`` and ``publish_time`` are the recorder's wall clock [ns since the epoch] at
the time of recording; the sample time is in the message's ``t`` field.

Crash safety: the writer's chunk is finished and written to the file every ``flush_s``
(default 50 ms; :meth:`McapRecorder.maybe_flush` is also called by the server between
packets), so a process killed with ``kill -9`` leaves everything but the last ``flush_s`` in
the file (the OS keeps what was written; a power cut is not covered: no fsync). With
``segment_s`` the recording is split into segment files ``NAME-0000.mcap``,
``NAME-0001.mcap``, ... each closed (summary, footer) after ``segment_s``: closed segments
open with any MCAP reader, the live one after :func:`recover` (``loadtwin record recover``),
which copies every complete record of a file without a footer into a new, finished file.
A write that fails (a full disk) stops the recorder: :attr:`McapRecorder.error` is set, the
file is closed as it is (recoverable), later calls raise ``OSError`` again and
:meth:`~McapRecorder.close` does not raise.

With ``scene=True`` (``loadtwin serve --record``) a third channel ``/loadtwin/tf`` carries the
chassis attitude as Foxglove's own ``foxglove.FrameTransform`` schema (JSON; field names from
docs.foxglove.dev, "FrameTransform" and "Timestamp"): parent ``world``, child ``chassis``, no
translation, the rotation ``Ry(pitch)·Rx(roll)`` of the pitch and roll channels (yaw 0), stamped
with the recording time, so Foxglove's 3D panel shows the machine's attitude without setup. A
sample without a finite pitch and roll writes no transform.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import msgspec
import numpy as np
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from loadtwin.io.schema import SENSOR_CHANNELS
from loadtwin.realtime.packets import (
    RESULT_COUNTERS,
    Fault,
    ResultPacket,
    SensorPacket,
    Status,
)
from loadtwin.realtime.service import ServiceUpdate

log = logging.getLogger(__name__)

__all__ = [
    "BUCKETS_TOPIC",
    "RESULTS_TOPIC",
    "SENSORS_TOPIC",
    "TF_TOPIC",
    "TICKETS_TOPIC",
    "McapRecorder",
    "RecoverStats",
    "recover",
]

SENSORS_TOPIC = "/loadtwin/sensors"
RESULTS_TOPIC = "/loadtwin/results"
TF_TOPIC = "/loadtwin/tf"
BUCKETS_TOPIC = "/loadtwin/buckets"
TICKETS_TOPIC = "/loadtwin/tickets"

BUCKET_SCHEMA: dict[str, Any] = {
    "title": "loadtwin.Bucket",
    "description": "A weighed bucket (loadtwin.estimation.weighing.BucketRecord): times [s], "
    "weight and sigma [kg], method, flags",
    "type": "object",
}
TICKET_SCHEMA: dict[str, Any] = {
    "title": "loadtwin.Ticket",
    "description": "A closed load (loadtwin.estimation.weighing.LoadBook.close): totals [kg], "
    "buckets, job",
    "type": "object",
}

_XYZ = {k: {"type": "number"} for k in "xyz"}
TF_SCHEMA: dict[str, Any] = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": {"type": "object", "properties": _XYZ},
        "rotation": {"type": "object", "properties": {**_XYZ, "w": {"type": "number"}}},
    },
}
"""Foxglove's ``foxglove.FrameTransform`` as JSON Schema (the name Foxglove recognises)."""

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}

SENSOR_SCHEMA: dict[str, Any] = {
    "title": "loadtwin.SensorPacket",
    "description": "One decoded sensor packet (SI units).",
    "type": "object",
    "properties": {
        "seq": {"type": "integer", "description": "sequence number (uint32, wraps)"},
        "t": {**_NUM, "description": "sample time [s]"},
        **{
            c.name: {**_NUM_OR_NULL, "description": f"{c.doc} [{c.unit}]; null: not available"}
            for c in SENSOR_CHANNELS
        },
    },
    "required": ["seq", "t", *(c.name for c in SENSOR_CHANNELS)],
}

_RESULT_FIELDS = {
    "payload_mass": "payload mass estimate [kg]",
    "payload_mvrms": "moving-window payload figure [kg]",
    "payload_sigma": "payload standard deviation [kg]",
    "min_margin": "smallest stability margin [m]",
    "allowable_kg": "payload that may still be added [kg]",
}

RESULT_SCHEMA: dict[str, Any] = {
    "title": "loadtwin.ResultPacket",
    "description": "One result packet; null means not available.",
    "type": "object",
    "properties": {
        "seq": {"type": "integer", "description": "seq of the answered sensor packet"},
        "t": {**_NUM, "description": "sample time of the answered sensor packet [s]"},
        **{k: {**_NUM_OR_NULL, "description": d} for k, d in _RESULT_FIELDS.items()},
        "cog": {
            "type": "object",
            "description": "whole-vehicle centre of gravity, world frame [m]",
            "properties": {k: _NUM_OR_NULL for k in ("x", "y", "z")},
        },
        "status": {"type": "string", "enum": ["ok", "warning", "danger", "unknown"]},
        "status_code": {"type": "integer", "description": "0 ok, 1 warning, 2 danger, 3 unknown"},
        "faults": {"type": "array", "items": {"type": "string"}},
        "fault_mask": {"type": "integer", "description": "1 stale, 2 frozen, 4 invalid, 8 error"},
        "fault_channels": {"type": "array", "items": {"type": "string"}},
        "tick": {"type": "boolean", "description": "emitted by the watchdog tick"},
        "flags": {"type": "integer", "description": "result flags (loadtwin ResultFlag)"},
        "event": {"type": "integer", "description": "event code of the pipeline (0 none)"},
        "age": {**_NUM_OR_NULL, "description": "age of the data when published [s]"},
        "counters": {"type": "object", "description": "the service's live counts"},
    },
    "required": ["seq", "t", "status", "status_code", "fault_mask"],
}


def sensor_message(pkt: SensorPacket) -> dict[str, Any]:
    """Dict of a sensor packet; NaN (a channel not available from CAN) is written as null
    (:func:`_encode`)."""
    return {"seq": pkt.seq, **pkt.as_dict()}


def tf_message(pkt: SensorPacket, log_time_ns: int) -> dict[str, Any] | None:
    """The chassis attitude of a sensor packet as a ``foxglove.FrameTransform``, or None
    without a finite pitch and roll."""
    d = pkt.as_dict()
    r, p = d["roll"], d["pitch"]
    if not (math.isfinite(r) and math.isfinite(p)):
        return None
    cr, sr, cp, sp = math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2)
    return {
        "timestamp": {"sec": log_time_ns // 1_000_000_000, "nsec": log_time_ns % 1_000_000_000},
        "parent_frame_id": "world",
        "child_frame_id": "chassis",
        "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
        "rotation": {"x": sr * cp, "y": cr * sp, "z": -sr * sp, "w": cr * cp},  # Ry(p)·Rx(r)
    }


def _encode(msg: dict[str, Any]) -> bytes:
    """Compact strict JSON, NaN and infinities as null (msgspec: about ten times
    ``json.dumps``; the recorder runs in the service thread at the sensor rate)."""
    return _ENC.encode(msg)


def _enc_hook(obj: Any) -> Any:
    """NumPy scalars (a pipeline may hand them on) as Python numbers."""
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    raise TypeError(f"cannot record a {type(obj).__name__}")


_ENC = msgspec.json.Encoder(enc_hook=_enc_hook)


def _json_safe(x: Any) -> Any:
    """NaN and infinities as None, recursively (strict JSON)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


@functools.lru_cache(maxsize=256)
def _fault_names(mask: int) -> tuple[str, ...]:
    return tuple(str(f.name).lower() for f in Fault if f in Fault(mask))


@functools.lru_cache(maxsize=64)
def _status_name(code: int) -> str:
    return Status(code).name.lower()


def result_message(res: ResultPacket) -> dict[str, Any]:
    """Dict of a result packet; NaN is written as null (:func:`_encode`)."""
    c = res.cog
    mask = int(res.faults)
    return {
        "seq": res.seq,
        "t": res.t,
        **{k: getattr(res, k) for k in _RESULT_FIELDS},
        "cog": {"x": c[0], "y": c[1], "z": c[2]},
        "status": _status_name(int(res.status)),
        "status_code": int(res.status),
        "faults": list(_fault_names(mask)),
        "fault_mask": mask,
        "fault_channels": list(res.faulted_channels()) if res.fault_channels else [],
        "tick": res.is_tick,
        "flags": int(res.flags),
        "event": res.event,
        "age": res.age,
        "counters": dict(zip(RESULT_COUNTERS, res.counters, strict=True)),
    }


_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


def segment_path(path: str | Path, index: int) -> Path:
    """``NAME-IIII.mcap`` beside ``path`` = ``NAME.mcap`` (segment ``index``)."""
    p = Path(path)
    suffix = p.suffix or ".mcap"
    return p.with_name(f"{p.stem if p.suffix else p.name}-{index:04d}{suffix}")


class McapRecorder:
    """Write sensor packets and results to MCAP (module docstring). Thread-safe; close it.

    Args:
        path: Output file (or an open binary stream, not closed by :meth:`close`; no
            segments then).
        compression: ``'zstd'``, ``'lz4'`` or ``'none'``.
        flush_s: Longest time a recorded message stays in memory before it is written [s].
        segment_s: Close a segment and start the next one after this long [s]; None: one
            file, ``path`` itself.
        clock: Monotonic clock [s] for the flush and segment timing.
        scene: Also write the chassis attitude to ``/loadtwin/tf`` (``foxglove.FrameTransform``).
        tf_period_s: ... at most once per this much sample time [s] (a scene needs 50 Hz,
            not the sensor rate; a new recording's time going back starts it again).

    Attributes:
        counts: Messages recorded per topic.
        paths: The files written so far (the last one is live until :meth:`close`).
        error: The ``OSError`` that stopped the recorder, or None.
    """

    def __init__(
        self,
        path: str | Path | IO[bytes],
        compression: str = "zstd",
        *,
        flush_s: float = 0.05,
        segment_s: float | None = None,
        clock: Any = time.monotonic,
        scene: bool = False,
        tf_period_s: float = 0.02,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(
                f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}"
            )
        if not flush_s > 0 or (segment_s is not None and not segment_s > 0):
            raise ValueError("flush_s and segment_s must be > 0")
        self._compression = _COMPRESSION[compression]
        self.flush_s = flush_s
        self.segment_s = segment_s if isinstance(path, str | Path) else None
        self._clock = clock
        self.scene = scene
        self.tf_period_s = float(tf_period_s)
        self._tf_t = -math.inf
        self._base = Path(path) if isinstance(path, str | Path) else None
        self._stream = None if isinstance(path, str | Path) else path
        self._lock = threading.Lock()
        self.paths: list[Path] = []
        self.counts: dict[str, int] = {
            SENSORS_TOPIC: 0,
            RESULTS_TOPIC: 0,
            BUCKETS_TOPIC: 0,
            TICKETS_TOPIC: 0,
        }
        if scene:
            self.counts[TF_TOPIC] = 0
        self._seq = dict.fromkeys(self.counts, 0)
        self.error: OSError | None = None
        self._closed = False
        self._open_segment()

    def _open_segment(self) -> None:
        if self._base is not None:
            p = self._base if self.segment_s is None else segment_path(self._base, len(self.paths))
            self._file: IO[bytes] = open(p, "wb")  # noqa: SIM115 - closed in close()
            self._owns = True
            self.paths.append(p)
        else:
            assert self._stream is not None
            self._file, self._owns = self._stream, False
        self._writer = Writer(self._file, compression=self._compression)
        self._writer.start(profile="", library="loadtwin")
        self._chan: dict[str, int] = {}
        channels = [
            (SENSORS_TOPIC, SENSOR_SCHEMA),
            (RESULTS_TOPIC, RESULT_SCHEMA),
            (BUCKETS_TOPIC, BUCKET_SCHEMA),
            (TICKETS_TOPIC, TICKET_SCHEMA),
        ]
        if self.scene:
            channels.append((TF_TOPIC, TF_SCHEMA))
        for topic, schema in channels:
            sid = self._writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._chan[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        self._writer.flush()  # header and schemas on disk at once
        now = self._clock()
        self._seg_start = self._last_flush = now

    def _fail(self, e: OSError) -> None:
        self.error = e
        self._closed = True
        if self._owns:
            with contextlib.suppress(OSError):
                self._file.close()

    def _write(self, topic: str, msg: dict[str, Any], log_time_ns: int | None) -> None:
        data = _encode(msg)
        ns = time.time_ns() if log_time_ns is None else log_time_ns
        with self._lock:
            if self.error is not None:
                raise OSError(self.error.errno, f"recorder stopped: {self.error}")
            if self._closed:
                raise RuntimeError("recorder is closed")
            try:
                self._writer.add_message(
                    channel_id=self._chan[topic],
                    log_time=ns,
                    data=data,
                    publish_time=ns,
                    sequence=self._seq[topic],
                )
                self._seq[topic] += 1
                self.counts[topic] += 1
                self._maybe_flush_locked()
            except OSError as e:
                self._fail(e)
                raise

    def _maybe_flush_locked(self) -> None:
        now = self._clock()
        if self.segment_s is not None and now - self._seg_start >= self.segment_s:
            self._writer.finish()
            self._file.close()
            self._open_segment()
        elif now - self._last_flush >= self.flush_s:
            self._writer.flush()
            self._last_flush = now

    def maybe_flush(self) -> None:
        """Write the buffered messages if they are ``flush_s`` old (the server calls this
        between packets, so an idle stream is on disk as well)."""
        with self._lock:
            if self._closed:
                return
            try:
                self._maybe_flush_locked()
            except OSError as e:
                self._fail(e)
                raise

    def record_sensor(self, pkt: SensorPacket, log_time_ns: int | None = None) -> None:
        """Record one decoded sensor packet (``log_time_ns`` default: now), and with ``scene``
        its chassis attitude."""
        ns = time.time_ns() if log_time_ns is None else log_time_ns
        self._write(SENSORS_TOPIC, sensor_message(pkt), ns)
        if self.scene and not 0.0 <= pkt.t - self._tf_t < self.tf_period_s:  # NaN t: recorded
            tf = tf_message(pkt, ns)
            if tf is not None:
                self._write(TF_TOPIC, tf, ns)
                self._tf_t = pkt.t

    def record_result(self, res: ResultPacket, log_time_ns: int | None = None) -> None:
        """Record one result packet (``log_time_ns`` default: now)."""
        self._write(RESULTS_TOPIC, result_message(res), log_time_ns)

    def record(self, update: ServiceUpdate) -> None:
        """Record a service update: its sensor packet (if any), its result, and the bucket
        and the ticket closed at it (``/loadtwin/buckets``, ``/loadtwin/tickets``)."""
        ns = time.time_ns()
        if update.sensor is not None:
            self.record_sensor(update.sensor, ns)
        self.record_result(update.result, ns)
        extra = update.pipeline.extra if update.pipeline is not None else None
        if extra:
            b = extra.get("bucket_closed")
            if b is not None:
                self._write(BUCKETS_TOPIC, _json_safe(b.as_dict()), ns)
            for ticket in extra.get("tickets") or ():
                self._write(TICKETS_TOPIC, _json_safe(ticket), ns)

    def abort(self) -> None:
        """Stop without finishing the file (it stays recoverable); idempotent."""
        with self._lock:
            if not self._closed:
                self._closed = True
                if self._owns:
                    with contextlib.suppress(OSError):
                        self._file.close()

    def close(self) -> None:
        """Finish the file (summary, index); idempotent; after a failure, does nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            except OSError as e:
                self.error = e
            finally:
                if self._owns:
                    with contextlib.suppress(OSError):
                        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass(frozen=True)
class RecoverStats:
    """What :func:`recover` found.

    Attributes:
        messages: Messages copied.
        complete: True when the source had its footer (nothing was missing).
        last_log_time_ns: ``log_time`` of the last message copied [ns] (0: none).
    """

    messages: int
    complete: bool
    last_log_time_ns: int


def recover(src: str | Path, dst: str | Path | None = None) -> tuple[Path, RecoverStats]:
    """Copy every complete record of an MCAP file (e.g. one without footer after a crash)
    into a finished MCAP file, written atomically.

    Args:
        src: The damaged or live file.
        dst: Output file (default: ``NAME.recovered.mcap`` beside ``src``).

    Raises:
        OSError: ``src`` unreadable or ``dst`` not writable.
        ValueError: ``src`` is not an MCAP file (bad magic).
    """
    from mcap.exceptions import InvalidMagic

    sp = Path(src)
    out = Path(dst) if dst is not None else sp.with_name(sp.stem + ".recovered.mcap")
    tmp = out.with_name(out.name + ".tmp")
    n = 0
    last_ns = 0
    complete = False
    with open(sp, "rb") as f, open(tmp, "wb") as g:
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="", library="loadtwin recover")
        schemas: dict[int, int] = {}
        chans: dict[int, int] = {}
        try:
            for rec in StreamReader(f, skip_magic=False, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    if rec.id not in schemas:
                        schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    if rec.id not in chans:
                        chans[rec.id] = w.register_channel(
                            rec.topic,
                            rec.message_encoding,
                            schemas.get(rec.schema_id, 0),
                            dict(rec.metadata),
                        )
                elif isinstance(rec, Message) and rec.channel_id in chans:
                    w.add_message(
                        chans[rec.channel_id],
                        rec.log_time,
                        rec.data,
                        rec.publish_time,
                        rec.sequence,
                    )
                    n += 1
                    last_ns = max(last_ns, rec.log_time)
            complete = True
        except InvalidMagic:
            g.close()
            tmp.unlink(missing_ok=True)
            raise ValueError(f"{sp}: not an MCAP file") from None
        except Exception as e:
            log.info("%s: readable up to a damaged or missing tail (%s)", sp, type(e).__name__)
        w.finish()
    os.replace(tmp, out)
    return out, RecoverStats(n, complete, last_ns)
