"""The `Machine`: a validated machine file with its identity and derived quantities."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from loadtwin.errors import MachineFileError
from loadtwin.machine.model import Cylinder, MachineSpec, TwinSettings
from loadtwin.machine.tomlfile import line_of, locate_keys, read_toml, validate

REFERENCE = "reference"
"""Name of the built-in reference machine."""

BUILTIN: dict[str, str] = {REFERENCE: "reference.toml", "compact": "compact.toml"}
"""The built-in machines: name → file in this package."""

MOVED: dict[str, str] = {
    "hydraulics": "twin.hydraulics",
    "tolerances": "twin.tolerances",
    "loader.arm_cylinder.damping": "twin.damping.arm_cylinder",
    "loader.implement_cylinder.damping": "twin.damping.implement_cylinder",
    "front_axle.suspension_damping": "twin.damping.suspension",
    **{f"wheels.{w}.damping": f"twin.damping.{w}" for w in ("fl", "fr", "rl", "rr")},
    **{f"sensors.{a}.noise": f"twin.sensors.{a}.noise" for a in ("arm_angle", "implement_angle")},
    **{
        f"sensors.pressure.{k}": f"twin.sensors.pressure.{k}"
        for k in ("noise", "offset_max", "resolution")
    },
    **{
        f"sensors.{i}.{k}": f"twin.sensors.{i}.{k}"
        for i in ("imu_chassis", "imu_axle")
        for k in ("angle_noise", "acc_noise", "gyro_noise")
    },
}
"""Fields of older machine files that are twin settings now (``[twin]``, outside the hash)."""


def _moved_field(data: dict[str, Any]) -> tuple[str, str] | None:
    """The first field of ``data`` that moved to ``[twin]``: ``(old, new)``, or None."""
    for old, new in MOVED.items():
        node: Any = data
        for part in old.split("."):
            if not isinstance(node, dict) or part not in node:
                break
            node = node[part]
        else:
            return old, new
    return None


def _check_reach(spec: MachineSpec) -> None:
    """A cylinder must be able to reach both of its pins over its whole stroke.

    Rotating the child body about its joint, the pin-to-pin distance spans
    ``[| |u| - |r| |, |u| + |r|]`` (u: joint to barrel pin, r: joint to rod pin); the stroke
    ``[l_min, l_max]`` must lie inside it, with margin so the cylinder never passes dead centre.
    """
    ld = spec.loader
    arm_pivot = np.array(ld.arm_pivot)
    checks = (
        ("loader.arm_cylinder", ld.arm_cylinder, arm_pivot - np.array(ld.arm_cylinder.barrel)),
        (
            "loader.implement_cylinder",
            ld.implement_cylinder,
            np.array([ld.arm.length, 0.0]) - np.array(ld.implement_cylinder.barrel),
        ),
    )
    for name, cyl, u in checks:
        r = float(np.hypot(*cyl.rod))
        nu = float(np.hypot(*u))
        lo, hi = abs(nu - r), nu + r
        if cyl.l_max >= hi:
            raise MachineFileError(
                f"the cylinder cannot reach its pins: l_max = {cyl.l_max:.3f} m but the pins are "
                f"at most {hi:.3f} m apart",
                field=f"{name}.l_max",
            )
        if cyl.l_min <= lo:
            raise MachineFileError(
                f"the cylinder cannot reach its pins: l_min = {cyl.l_min:.3f} m but the pins are "
                f"at least {lo:.3f} m apart",
                field=f"{name}.l_min",
            )


@dataclass(frozen=True)
class Machine:
    """A validated machine. Immutable; derived quantities are computed once.

    Attributes:
        spec: The validated content of the machine file.
        source: Where it came from (``"reference"``, a path, or ``"<dict>"``).
    """

    spec: MachineSpec
    source: str = "<dict>"
    _extra: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def from_dict(
        cls, data: dict[str, Any], source: str = "<dict>", text: str | None = None
    ) -> Machine:
        """Validate a machine from a parsed TOML/JSON dictionary.

        Raises:
            MachineFileError: naming the field (and the line, when ``text`` is given).
        """
        moved = _moved_field(data)
        if moved is not None:
            line = line_of(moved[0], locate_keys(text)) if text else None
            raise MachineFileError(
                f"this is a twin setting now: move it to [{moved[1].rsplit('.', 1)[0]}] "
                f"as '{moved[1]}' (docs/machine-file.md)",
                path=source,
                field=moved[0],
                line=line,
            )
        spec = validate(MachineSpec.model_validate, data, text, source, MachineFileError)
        try:
            _check_reach(spec)
        except MachineFileError as exc:
            line = line_of(exc.field or "", locate_keys(text)) if text else None
            raise MachineFileError(exc.detail, path=source, field=exc.field, line=line) from None
        return cls(spec=spec, source=source)

    def to_dict(self) -> dict[str, Any]:
        """The machine as plain data (JSON/TOML-compatible; unset optional fields left out)."""
        return self.spec.model_dump(mode="json", exclude_none=True)

    # --- identity -------------------------------------------------------------------------
    @property
    def name(self) -> str:
        """The machine's name."""
        return self.spec.name

    def with_twin(self, twin: TwinSettings | dict[str, Any]) -> Machine:
        """The same machine with other twin settings (a `TwinSettings`, or a dictionary of
        ``[twin]`` tables whose fields replace this machine's, e.g.
        ``{"hydraulics": {"line_loss": 0.0}}``). The identity (hash) is unchanged.

        Raises:
            MachineFileError: naming the field of ``twin`` that is invalid.
        """
        if isinstance(twin, TwinSettings):
            new = twin
        else:
            cur = self.spec.twin.model_dump(mode="json")
            for table, values in twin.items():
                if isinstance(values, dict) and isinstance(cur.get(table), dict):
                    cur[table] = _merged(cur[table], values)
                else:
                    cur[table] = values
            new = validate(TwinSettings.model_validate, cur, None, self.source, MachineFileError)
        return Machine(spec=self.spec.model_copy(update={"twin": new}), source=self.source)

    @cached_property
    def hash(self) -> str:
        """SHA-256 (first 16 hex digits) of the canonical JSON of the validated content
        without ``twin`` (the twin's realism settings are not part of the identity)."""
        d = self.to_dict()
        d.pop("twin", None)
        blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    @property
    def twin(self) -> TwinSettings:
        """The twin's realism settings (``[twin]``; not part of the identity)."""
        return self.spec.twin

    @property
    def rated_payload(self) -> float:
        """The loader's rated payload [kg]: the full scale of every percentage of full scale."""
        return self.spec.loader.rated_payload

    @property
    def rigid_front_axle(self) -> bool:
        """True if the front axle is rigid (no oscillation)."""
        return self.spec.front_axle.rigid

    @property
    def identity(self) -> dict[str, str]:
        """``{"name": ..., "hash": ...}``, carried by logs and calibration files."""
        return {"name": self.name, "hash": self.hash}

    # --- the 3R model's geometry ------------------------------------------------------------
    @cached_property
    def pitch_joint(self) -> np.ndarray:
        """Pitch joint P (x, z) [m], chassis frame."""
        return np.array(self.spec.model.pitch_joint, dtype=float)

    @cached_property
    def arm_pivot(self) -> np.ndarray:
        """Arm pivot A (x, z) [m], chassis frame."""
        return np.array(self.spec.loader.arm_pivot, dtype=float)

    @cached_property
    def a2(self) -> float:
        """Distance from the pitch joint to the arm pivot [m] (papers' a2)."""
        return float(np.hypot(*(self.arm_pivot - self.pitch_joint)))

    @cached_property
    def beta(self) -> float:
        """Angle of link 2 (P -> A) above the chassis x axis [rad]; θ2 = β − pitch."""
        d = self.arm_pivot - self.pitch_joint
        return float(math.atan2(d[1], d[0]))

    @property
    def a3(self) -> float:
        """Arm chord length, arm pivot to implement pivot [m] (papers' a3)."""
        return self.spec.loader.arm.length

    @property
    def g(self) -> float:
        """Gravitational acceleration [m/s²]."""
        return self.spec.model.gravity

    @property
    def arm_cylinder(self) -> Cylinder:
        """The arm cylinder."""
        return self.spec.loader.arm_cylinder

    @property
    def implement_cylinder(self) -> Cylinder:
        """The implement cylinder."""
        return self.spec.loader.implement_cylinder

    @cached_property
    def tractor_mass(self) -> float:
        """Chassis + front axle + ballast [kg] (no loader)."""
        s = self.spec
        return s.chassis.mass + s.front_axle.mass + sum(b.mass for b in s.ballast)

    @cached_property
    def loader_mass(self) -> float:
        """Arm + implement + cylinders [kg] (no payload)."""
        ld = self.spec.loader
        cyl = sum(
            c.count * (c.mass_barrel + c.mass_rod) for c in (ld.arm_cylinder, ld.implement_cylinder)
        )
        return ld.arm.mass + ld.implement.mass + cyl

    @property
    def total_mass(self) -> float:
        """Whole machine without payload [kg]."""
        return self.tractor_mass + self.loader_mass


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def parse_machine(text: str, source: str = "<text>") -> Machine:
    """Parse and validate machine-file TOML text.

    Raises:
        MachineFileError: naming the file, the field and the line.
    """
    data = read_toml(text, source, MachineFileError)
    return Machine.from_dict(data, source=source, text=text)


def builtin_text(name: str = REFERENCE) -> str:
    """The TOML text of a built-in machine (:data:`BUILTIN`)."""
    return resources.files("loadtwin.machine").joinpath(BUILTIN[name]).read_text("utf-8")


def reference_text() -> str:
    """The TOML text of the built-in reference machine."""
    return builtin_text(REFERENCE)


def load_machine(source: str | Path | Machine = REFERENCE) -> Machine:
    """Load a machine: a built-in name (:data:`BUILTIN`: ``"reference"``, ``"compact"``), a
    path to a TOML file, or a Machine (returned as is).

    Raises:
        MachineFileError: the file is missing or invalid (names the field and the line).
    """
    if isinstance(source, Machine):
        return source
    if str(source) in BUILTIN:
        return parse_machine(builtin_text(str(source)), source=str(source))
    path = Path(source)
    try:
        if path.stat().st_size > MAX_FILE_BYTES:
            raise MachineFileError(f"larger than {MAX_FILE_BYTES} bytes", path=path)
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise MachineFileError(f"cannot read the file: {exc.strerror}", path=path) from exc
    except UnicodeDecodeError as exc:
        raise MachineFileError(
            f"not UTF-8 text (byte {exc.start}); save the file as UTF-8", path=path
        ) from None
    try:
        return parse_machine(text, source=str(path))
    except RecursionError:
        raise MachineFileError("nested too deeply", path=path) from None


MAX_FILE_BYTES = 1 << 20
"""Largest machine file read [bytes]."""
