"""Map files: which bus signal or ROS 2 field is which log channel, in which unit and scale.

A map file is TOML, validated with pydantic like the machine file; an error names the file,
the line and the field. It has a ``[can]`` section (DBC signals, for CAN buses and candump /
ASC / BLF files), a ``[ros]`` section (ROS 2 bag topics and fields), or both::

    [can]
    bitrate = 250000            # [bit/s], for the bus-load figure and the bus
    sample_on = "LT_PRESSURES"  # the DBC message whose arrival makes a sample

    [[can.signal]]
    channel = "p_arm_cap"       # log channel (loadtwin.io.schema.SENSOR_NAMES)
    message = "LT_PRESSURES"    # DBC message name
    signal = "ArmCapPressure"   # DBC signal name
    unit = "bar"                # must be the DBC signal's unit and fit the channel
    scale = 1.0                 # optional: channel = unit_factor * (scale * value + offset)
    offset = 0.0                # optional, in ``unit``
    timeout = 0.0025            # optional [s]: older than this, the value is stale

    [ros]
    sample_on = "/loader/pressure/arm_cap"

    [[ros.field]]
    channel = "acc_x"
    topic = "/imu"
    type = "sensor_msgs/msg/Imu"
    field = "linear_acceleration.x"
    unit = "m/s^2"

Every one of the 15 sensor channels must be mapped exactly once per section. The value of a
channel in SI units is ``unit_factor(unit) * (scale * value + offset)``; the unit must be one
of :data:`UNITS` and of the channel's kind (a pressure channel takes ``Pa``, ``kPa``, ``bar``,
``MPa`` or ``psi``; an angle ``rad`` or ``deg``; ...): a mismatch is refused. The check
against the DBC's own unit is in :mod:`loadtwin.io.can`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from loadtwin.errors import FileFormatError
from loadtwin.io.schema import CHANNELS_BY_NAME, SENSOR_NAMES
from loadtwin.machine.tomlfile import locate_keys, read_toml, validate

__all__ = [
    "UNITS",
    "CanMap",
    "CanSignalMap",
    "ChannelMap",
    "MapFileError",
    "RosFieldMap",
    "RosMap",
    "load_map",
    "parse_map",
    "unit_factor",
]


class MapFileError(FileFormatError):
    """A map file (TOML: bus signals / ROS fields to log channels) is invalid."""

    kind = "map"


UNITS: dict[str, tuple[str, float]] = {
    "Pa": ("Pa", 1.0),
    "kPa": ("Pa", 1.0e3),
    "bar": ("Pa", 1.0e5),
    "MPa": ("Pa", 1.0e6),
    "psi": ("Pa", 6894.757293168361),  # 1 lbf/in^2 = 4.4482216152605 N / 0.0254^2 m^2
    "rad": ("rad", 1.0),
    "deg": ("rad", math.pi / 180.0),
    "rad/s": ("rad/s", 1.0),
    "deg/s": ("rad/s", math.pi / 180.0),
    "m/s^2": ("m/s^2", 1.0),
    "g": ("m/s^2", 9.80665),  # standard gravity (CGPM 1901, exact by definition)
}
"""Accepted units: name -> (SI unit of the log channel, factor to it)."""

_ALIASES = {"m/s2": "m/s^2", "m/s²": "m/s^2", "°": "deg", "°/s": "deg/s"}


def unit_factor(unit: str, channel: str) -> float:
    """Factor from ``unit`` to the SI unit of ``channel``.

    Raises:
        ValueError: Unknown unit, or a unit of another kind than the channel's.
    """
    u = _ALIASES.get(unit, unit)
    if u not in UNITS:
        raise ValueError(f"unknown unit {unit!r}; known: {', '.join(UNITS)}")
    si, factor = UNITS[u]
    want = CHANNELS_BY_NAME[channel].unit
    if si != want:
        raise ValueError(
            f"unit {unit!r} is a {si} unit but channel {channel!r} is in {want}; a mismatch "
            "is refused"
        )
    return factor


def normalize_unit(unit: str) -> str:
    """The canonical spelling of a unit (``m/s2`` -> ``m/s^2``, ``°`` -> ``deg``)."""
    return _ALIASES.get(unit.strip(), unit.strip())


class _Entry(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    channel: str
    unit: str
    scale: float = 1.0
    offset: float = 0.0
    timeout: float | None = Field(default=None, gt=0.0)

    @field_validator("channel")
    @classmethod
    def _known_channel(cls, v: str) -> str:
        if v not in CHANNELS_BY_NAME:
            raise ValueError(f"unknown channel {v!r}; channels: {', '.join(SENSOR_NAMES)}")
        return v

    @field_validator("scale")
    @classmethod
    def _scale(cls, v: float) -> float:
        if not math.isfinite(v) or v == 0.0:
            raise ValueError("scale must be finite and not 0")
        return v

    @model_validator(mode="after")
    def _unit_fits(self) -> _Entry:
        try:
            unit_factor(self.unit, self.channel)
        except ValueError as e:
            raise ValueError(f"unit: {e}") from None
        return self

    @property
    def factor(self) -> float:
        """Multiply the value (after scale and offset) by this for SI."""
        return unit_factor(self.unit, self.channel)

    def to_si(self, value: float) -> float:
        """Channel value [SI] of a signal/field value in ``unit``."""
        return self.factor * (self.scale * value + self.offset)

    def from_si(self, value: float) -> float:
        """Signal/field value in ``unit`` of a channel value [SI] (inverse of :meth:`to_si`)."""
        return (value / self.factor - self.offset) / self.scale


class CanSignalMap(_Entry):
    """One DBC signal -> one log channel."""

    message: str
    signal: str


class RosFieldMap(_Entry):
    """One field of a ROS 2 topic -> one log channel.

    ``field`` is a dotted path in the message (``linear_acceleration.x``, ``fluid_pressure``,
    ``data``); for ``sensor_msgs/msg/Imu`` also ``orientation.roll`` / ``orientation.pitch``
    (from the quaternion, REP-103 axes = ISO 8855 axes); for ``sensor_msgs/msg/JointState``
    ``position`` / ``velocity`` / ``effort`` of the joint named ``joint``.
    """

    topic: str
    type: str
    field: str
    joint: str | None = None

    @model_validator(mode="after")
    def _joint(self) -> RosFieldMap:
        if self.type == "sensor_msgs/msg/JointState" and self.joint is None:
            raise ValueError("joint: a JointState field needs the joint's name")
        return self


def _check_cover(entries: list[Any]) -> None:
    seen: dict[str, int] = {}
    for k, e in enumerate(entries):
        if e.channel in seen:
            raise ValueError(f"channel {e.channel!r} mapped twice (entries {seen[e.channel]}, {k})")
        seen[e.channel] = k
    missing = [n for n in SENSOR_NAMES if n not in seen]
    if missing:
        raise ValueError(f"channel {missing[0]!r} is not mapped (every sensor channel must be)")


class CanMap(BaseModel):
    """The ``[can]`` section."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    bitrate: int = Field(default=250_000, gt=0)
    sample_on: str
    signal: list[CanSignalMap]

    @model_validator(mode="after")
    def _cover(self) -> CanMap:
        _check_cover(self.signal)
        if not any(s.message == self.sample_on for s in self.signal):
            raise ValueError(f"sample_on: no mapped signal is in message {self.sample_on!r}")
        return self

    def by_channel(self) -> dict[str, CanSignalMap]:
        """Entries by channel name."""
        return {s.channel: s for s in self.signal}


class RosMap(BaseModel):
    """The ``[ros]`` section."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sample_on: str
    field: list[RosFieldMap]

    @model_validator(mode="after")
    def _cover(self) -> RosMap:
        _check_cover(self.field)
        if not any(f.topic == self.sample_on for f in self.field):
            raise ValueError(f"sample_on: no mapped field is on topic {self.sample_on!r}")
        types: dict[str, str] = {}
        for f in self.field:
            if types.setdefault(f.topic, f.type) != f.type:
                raise ValueError(f"topic {f.topic!r} given two types ({types[f.topic]}, {f.type})")
        return self

    def topics(self) -> dict[str, str]:
        """Mapped topic -> message type."""
        return {f.topic: f.type for f in self.field}


class ChannelMap(BaseModel):
    """A whole map file."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    can: CanMap | None = None
    ros: RosMap | None = None

    path: str | None = None
    lines: dict[str, int] = Field(default_factory=dict)

    def line(self, key: str) -> int | None:
        """1-based line of a dotted key (``can.signal[3]``) in the file, if known."""
        return self.lines.get(key)

    def require_can(self) -> CanMap:
        """The ``[can]`` section, or a MapFileError."""
        if self.can is None:
            raise MapFileError("no [can] section (needed for a CAN bus or file)", path=self.path)
        return self.can

    def require_ros(self) -> RosMap:
        """The ``[ros]`` section, or a MapFileError."""
        if self.ros is None:
            raise MapFileError("no [ros] section (needed for a ROS 2 bag)", path=self.path)
        return self.ros


def parse_map(text: str, path: str | Path | None = None) -> ChannelMap:
    """Parse and validate map-file text.

    Raises:
        MapFileError: TOML syntax, an unknown key, channel or unit, a unit of the wrong kind, a
            channel not mapped or mapped twice (naming the line and field).
    """
    data = read_toml(text, path, MapFileError)
    for k in ("path", "lines"):
        data.pop(k, None)
    cm: ChannelMap = validate(ChannelMap.model_validate, data, text, path, MapFileError)
    return cm.model_copy(
        update={"path": None if path is None else str(path), "lines": locate_keys(text)}
    )


def load_map(path: str | Path) -> ChannelMap:
    """Read a map file (see the module docstring); ``reference-can`` / ``reference-ros`` name
    the maps shipped with loadtwin for the reference DBC and for ``loadtwin log export``.

    Raises:
        MapFileError: Unreadable or invalid.
    """
    p = Path(path)
    if str(path) in REFERENCE_MAPS:
        p = REFERENCE_MAPS[str(path)]
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise MapFileError(f"cannot read: {e.strerror or e}", path=p) from e
    return parse_map(text, p)


_HERE = Path(__file__).resolve().parent
REFERENCE_MAPS: dict[str, Path] = {
    "reference-can": _HERE / "reference-can.toml",
    "reference-ros": _HERE / "reference-ros.toml",
}
"""Maps shipped with loadtwin, by name."""
