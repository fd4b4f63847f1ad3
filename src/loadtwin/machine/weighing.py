"""Weighing records: wheel-scale readings of one machine at rest (TOML), read and written.

The record's schema (:class:`WeighingRecord` of :class:`Weighing`), its reader and writer. The
fit of the machine file's chassis to a record is :func:`loadtwin.stability.weighing.fit_weighing`;
the twin's weighbridge (:func:`loadtwin.twin.weighbridge.weighbridge`) writes records.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import tomli_w
from pydantic import BaseModel, ConfigDict, Field, model_validator

from loadtwin.errors import FileFormatError
from loadtwin.files import write_text_atomic
from loadtwin.machine.tomlfile import read_toml, validate

FORMAT = "loadtwin-weighing"
VERSION = 1

MIN_SIGMA = 1.0
"""[kg] floor of a reading's standard deviation (a scale never reads better than this)."""


class WeighingFileError(FileFormatError):
    """A weighing record (TOML) is invalid."""

    kind = "weighing"


F = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite number (an integer is accepted; text is not)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Weighing(_Model):
    """One weighing: the machine at rest on the scales.

    Attributes:
        name: A label (e.g. ``"level"``, ``"front raised 12°"``).
        pitch: Chassis pitch reading [rad] (ISO 8855: nose-down positive), IMU or inclinometer.
        roll: Chassis roll reading [rad] (ISO 8855: left side up positive).
        axle_roll: Front-axle roll reading [rad] (as the log's ``axle_roll``).
        arm_angle: Arm angle reading [rad]; implement_angle: implement angle reading [rad].
        payload: Mass in the implement [kg] (normally 0).
        wheel_loads: Scale readings ``[fl, fr, rl, rr]`` [kg]; or
        axle_loads: Scale readings ``[front, rear]`` [kg] (exactly one of the two).
    """

    name: str = ""
    pitch: F = Field(default=0.0, ge=-0.8, le=0.8)
    roll: F = Field(default=0.0, ge=-0.8, le=0.8)
    axle_roll: F = Field(default=0.0, ge=-0.8, le=0.8)
    arm_angle: F = Field(ge=-math.pi, le=math.pi)
    implement_angle: F = Field(ge=-math.pi, le=math.pi)
    payload: F = Field(default=0.0, ge=0.0, le=1e5)
    wheel_loads: tuple[F, F, F, F] | None = None
    axle_loads: tuple[F, F] | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> Weighing:
        if (self.wheel_loads is None) == (self.axle_loads is None):
            raise ValueError(
                "wheel_loads: give exactly one of wheel_loads [fl, fr, rl, rr] "
                "and axle_loads [front, rear] [kg]"
            )
        loads = self.wheel_loads if self.wheel_loads is not None else self.axle_loads
        name = "wheel_loads" if self.wheel_loads is not None else "axle_loads"
        assert loads is not None
        if not all(0.0 <= v <= 1e6 for v in loads):  # finite: the type ``F``
            raise ValueError(f"{name}: readings must be within 0 … 1e6 kg")
        return self

    @property
    def readings(self) -> dict[str, float]:
        """The sensor readings as the stability model takes them."""
        return {
            "pitch": self.pitch,
            "roll": self.roll,
            "axle_roll": self.axle_roll,
            "arm_angle": self.arm_angle,
            "implement_angle": self.implement_angle,
        }

    @property
    def measured(self) -> np.ndarray:
        """The scale readings [kg], (4,) or (2,)."""
        loads = self.wheel_loads if self.wheel_loads is not None else self.axle_loads
        return np.asarray(loads, float)


class WeighingRecord(_Model):
    """A weighing record: the scales' accuracy and the weighings of one machine.

    Attributes:
        format: ``"loadtwin-weighing"``. version: The record format's version.
        machine: The machine weighed (informational: its name).
        description: Free text (where, when, which scales).
        scale_resolution: The scales' display step [kg].
        scale_accuracy: One scale's gain error, 1 sigma [fraction of the reading].
        weighings: At least one; a tilted one for the COG height.
    """

    format: Literal["loadtwin-weighing"] = "loadtwin-weighing"
    version: int = Field(default=VERSION, ge=1, le=VERSION)
    machine: str = ""
    description: str = ""
    scale_resolution: F = Field(default=10.0, ge=0.0, le=1000.0)
    scale_accuracy: F = Field(default=0.005, ge=0.0, le=0.2)
    weighings: tuple[Weighing, ...] = Field(min_length=1)

    def sigma(self, w: Weighing) -> np.ndarray:
        """Standard deviation of each reading of ``w`` [kg]: the gain error, the display step
        (uniform rounding, step/√12) and :data:`MIN_SIGMA` combined."""
        m = w.measured
        return np.sqrt(
            (self.scale_accuracy * m) ** 2 + self.scale_resolution**2 / 12.0 + MIN_SIGMA**2
        )


def parse_weighing(text: str, source: str = "<text>") -> WeighingRecord:
    """Parse and validate a weighing record's TOML text.

    Raises:
        WeighingFileError: naming the file, the field and the line.
    """
    data = read_toml(text, source, WeighingFileError)
    rec: WeighingRecord = validate(
        WeighingRecord.model_validate, data, text, source, WeighingFileError
    )
    return rec


def read_weighing(path: str | Path) -> WeighingRecord:
    """Read a weighing record (TOML).

    Raises:
        WeighingFileError: the file is missing or invalid (names the field and the line).
    """
    p = Path(path)
    try:
        text = p.read_text("utf-8")
    except OSError as exc:
        raise WeighingFileError(f"cannot read: {exc.strerror or exc}", path=p) from None
    return parse_weighing(text, source=str(p))


def write_weighing(record: WeighingRecord, path: str | Path) -> None:
    """Write a weighing record as TOML (readable by :func:`read_weighing`)."""
    data = record.model_dump(mode="json", exclude_none=True)
    head = (
        "# loadtwin weighing record: wheel-scale readings [kg] of one machine at rest,\n"
        "# with its readings (pitch, roll, axle_roll, arm_angle, implement_angle [rad]).\n"
        "# Fit: loadtwin machine weigh THIS_FILE --machine MACHINE --out WEIGHED.toml\n"
    )
    write_text_atomic(path, head + tomli_w.dumps(data))
