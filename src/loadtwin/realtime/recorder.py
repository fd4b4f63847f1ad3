"""Record a live session to MCAP: decoded sensor packets in, result packets out.

Two channels, JSON-encoded messages with a JSON Schema each (Foxglove opens them as is):

* ``/loadtwin/sensors`` (schema ``loadtwin.SensorPacket``): ``seq``, ``t`` [s] and every channel
  of ``SENSOR_NAMES`` in SI units.
* ``/loadtwin/results`` (schema ``loadtwin.ResultPacket``): the result packet's fields; NaN
  ("not available") is written as ``null`` because JSON has no NaN.

Message ``log_time`` and ``publish_time`` are the recorder's wall clock [ns since the epoch] at
the time of recording; the sample time is in the message's ``t`` field.

With ``scene=True`` (``loadtwin serve --record``) a third channel ``/loadtwin/tf`` carries the
chassis attitude as Foxglove's own ``foxglove.FrameTransform`` schema (JSON; field names from
docs.foxglove.dev, "FrameTransform" and "Timestamp"): parent ``world``, child ``chassis``, no
translation, the rotation ``Ry(pitch)·Rx(roll)`` of the pitch and roll channels (yaw 0), stamped
with the recording time, so Foxglove's 3D panel shows the machine's attitude without setup. A
sample without a finite pitch and roll writes no transform.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any

from mcap.writer import CompressionType, Writer

from loadtwin.io.schema import SENSOR_CHANNELS
from loadtwin.realtime.packets import Fault, ResultPacket, SensorPacket

if TYPE_CHECKING:
    from loadtwin.realtime.service import ServiceUpdate

__all__ = ["RESULTS_TOPIC", "SENSORS_TOPIC", "TF_TOPIC", "McapRecorder"]

SENSORS_TOPIC = "/loadtwin/sensors"
RESULTS_TOPIC = "/loadtwin/results"
TF_TOPIC = "/loadtwin/tf"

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
    },
    "required": ["seq", "t", "status", "status_code", "fault_mask"],
}


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def sensor_message(pkt: SensorPacket) -> dict[str, Any]:
    """JSON-ready dict of a sensor packet (NaN, a channel not available from CAN, as None)."""
    return {"seq": pkt.seq, **{k: _num(v) for k, v in pkt.as_dict().items()}}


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


def result_message(res: ResultPacket) -> dict[str, Any]:
    """JSON-ready dict of a result packet (NaN as None)."""
    return {
        "seq": res.seq,
        "t": res.t,
        **{k: _num(getattr(res, k)) for k in _RESULT_FIELDS},
        "cog": dict(zip("xyz", (_num(c) for c in res.cog), strict=True)),
        "status": res.status.name.lower(),
        "status_code": int(res.status),
        "faults": [str(f.name).lower() for f in Fault if f in res.faults],
        "fault_mask": int(res.faults),
        "fault_channels": list(res.faulted_channels()),
        "tick": res.is_tick,
    }


class McapRecorder:
    """Write sensor packets and results to an MCAP file. Thread-safe; close it when done.

    Args:
        path: Output file (or an open binary stream, not closed by :meth:`close`).
        compression: ``'zstd'``, ``'lz4'`` or ``'none'``.
        scene: Also write the chassis attitude to ``/loadtwin/tf`` (``foxglove.FrameTransform``).
    """

    def __init__(
        self, path: str | Path | IO[bytes], compression: str = "zstd", *, scene: bool = False
    ) -> None:
        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        if compression not in comp:
            raise ValueError(f"compression must be one of {sorted(comp)}, got {compression!r}")
        if isinstance(path, str | Path):
            self._file: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
            self._owns = True
        else:
            self._file, self._owns = path, False
        self._lock = threading.Lock()
        self._writer = Writer(self._file, compression=comp[compression])
        self._writer.start(profile="", library="loadtwin")
        self._chan = {}
        channels = [(SENSORS_TOPIC, SENSOR_SCHEMA), (RESULTS_TOPIC, RESULT_SCHEMA)]
        if scene:
            channels.append((TF_TOPIC, TF_SCHEMA))
        self.scene = scene
        for topic, schema in channels:
            sid = self._writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._chan[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        self._seq = dict.fromkeys(self._chan, 0)
        self.counts: dict[str, int] = dict.fromkeys(self._chan, 0)
        self._closed = False

    def _write(self, topic: str, msg: dict[str, Any], log_time_ns: int | None) -> None:
        data = json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()
        ns = time.time_ns() if log_time_ns is None else log_time_ns
        with self._lock:
            if self._closed:
                raise RuntimeError("recorder is closed")
            self._writer.add_message(
                channel_id=self._chan[topic],
                log_time=ns,
                data=data,
                publish_time=ns,
                sequence=self._seq[topic],
            )
            self._seq[topic] += 1
            self.counts[topic] += 1

    def record_sensor(self, pkt: SensorPacket, log_time_ns: int | None = None) -> None:
        """Record one decoded sensor packet (``log_time_ns`` default: now), and with ``scene``
        its chassis attitude."""
        ns = time.time_ns() if log_time_ns is None else log_time_ns
        self._write(SENSORS_TOPIC, sensor_message(pkt), ns)
        if self.scene:
            tf = tf_message(pkt, ns)
            if tf is not None:
                self._write(TF_TOPIC, tf, ns)

    def record_result(self, res: ResultPacket, log_time_ns: int | None = None) -> None:
        """Record one result packet (``log_time_ns`` default: now)."""
        self._write(RESULTS_TOPIC, result_message(res), log_time_ns)

    def record(self, update: ServiceUpdate) -> None:
        """Record a service update: its sensor packet (if any) and its result."""
        ns = time.time_ns()
        if update.sensor is not None:
            self.record_sensor(update.sensor, ns)
        self.record_result(update.result, ns)

    def close(self) -> None:
        """Finish the file (summary, index); idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            if self._owns:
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
