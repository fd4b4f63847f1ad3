"""Scenarios: what the operator does in a run (TOML files, validated, errors name field and line).

A scenario is a sequence of **phases**. Each phase lasts ``duration`` seconds (or ends early on
``until``) and drives each lever either

* towards a **target** angle at a set speed: ``arm`` (the arm chord angle φ relative to the
  chassis x axis [rad]) with ``arm_speed`` [rad/s], ``implement`` (θ4 [rad]) with
  ``implement_speed``: a position controller, lever = feed-forward of the rate plus a
  proportional term, saturated at ±1;
* along a **sine** target ``arm_sine = {center, amplitude, period, phase}`` (same controller);
* with a **raw** lever ``arm_lever`` / ``implement_lever`` (−1..1, positive extends the cylinder;
  constant over the phase, or ramping linearly to ``arm_lever_end``);
* or holds (lever neutral, load-holding valves closed) when neither is given.

Payload actions at the start of a phase: ``fill = true`` (payload becomes the scenario's
``payload`` [kg], overridable with ``--payload``), ``dump = true`` (payload 0),
``payload_rate`` [kg/s] grows it during the phase up to ``payload_max``. ``lock_arm = true``
holds the arm joint rigidly (a MuJoCo joint equality) during the phase. ``until =
"rear_liftoff"`` ends the phase (and the run) when both rear tyres have lost contact,
``"wheel_liftoff"`` when any tyre has (but the one a ``rut`` drops).

**Driving** (:mod:`loadtwin.twin.drive`): ``speed`` [m/s] (forward positive) is the driver's
target ground speed, approached at ``acceleration`` [m/s²] (also the deceleration of a stop);
``jerk`` [m/s³] limits how fast that acceleration builds (a brake pedal pressed
progressively; none: at once); ``steer`` [rad] the target steer angle of the front axle's
middle (positive to the left; the wheels follow Ackermann), approached at ``steer_rate``
[rad/s]. Both hold into the next phase until it sets them. A ``[rut]`` table (``wheel``,
``start`` [m], ``depth`` [m]) puts a rut under one front wheel's track.

Top level: ``name``, ``description``, ``payload`` [kg], ``start_loaded``, ``payload_point``
(x, z) [m] in the implement frame (default: the machine's), ``initial_arm``,
``initial_implement`` [rad], ``slope_pitch``, ``slope_roll`` [rad] (ISO signs), ``rear_ballast``
[kg] (added at ``rear_ballast_cog``, default (−1.0, 0, 0.6) m), ``front_wheels`` (``"braked"``,
the default: no spin joint; ``"free"``: the front wheels roll freely about their axles),
``[controller]`` gains, and ``[[phases]]``. A ``[params]`` table names numbers (or booleans)
that phase fields use as ``"$name"`` (``--set name=value`` changes them; the tip test's
``lock`` switches its arm lock).
"""

from __future__ import annotations

import copy
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

from loadtwin.errors import ScenarioFileError
from loadtwin.machine.tomlfile import line_of, locate_keys, read_toml, validate

Real = Annotated[float, Field(allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Angle = Annotated[float, Field(ge=-math.pi / 2, le=math.pi / 2, allow_inf_nan=False)]
Lever = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]
Slope = Annotated[float, Field(ge=-0.6, le=0.6, allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Sine(_Model):
    """A sine target: center + amplitude·sin(2π(t − t_phase)/period + phase) [rad]."""

    center: Angle
    amplitude: Annotated[float, Field(ge=0.0, le=1.5)]
    period: Pos
    phase: Real = 0.0


class Phase(_Model):
    """One phase of a scenario (see the module docstring)."""

    name: str = ""
    duration: Pos
    arm: Angle | None = None
    arm_speed: Pos = 0.15
    arm_sine: Sine | None = None
    arm_lever: Lever | None = None
    arm_lever_end: Lever | None = None
    implement: Angle | None = None
    implement_speed: Pos = 0.3
    implement_sine: Sine | None = None
    implement_lever: Lever | None = None
    implement_lever_end: Lever | None = None
    fill: bool = False
    dump: bool = False
    payload_rate: NonNeg = 0.0
    payload_max: Pos | None = None
    lock_arm: bool = False
    until: Literal["rear_liftoff", "wheel_liftoff"] | None = None
    speed: Annotated[float, Field(ge=-15.0, le=15.0, allow_inf_nan=False)] | None = None
    acceleration: Pos = 1.0
    jerk: Pos | None = None
    steer: Annotated[float, Field(ge=-0.6, le=0.6, allow_inf_nan=False)] | None = None
    steer_rate: Pos = 0.2

    @model_validator(mode="after")
    def _one_drive(self) -> Phase:
        for j in ("arm", "implement"):
            given = [k for k in (j, f"{j}_sine", f"{j}_lever") if getattr(self, k) is not None]
            if len(given) > 1:
                raise ValueError(f"{given[1]}: give only one of {j}, {j}_sine, {j}_lever")
        if self.fill and self.dump:
            raise ValueError("dump: a phase cannot both fill and dump")
        return self


class Controller(_Model):
    """Position controller: lever = ff·rate + gain·error, saturated at ±1.

    arm_gain, implement_gain [1/s]: proportional gain on the angle error, as a joint-rate
    demand; the feed-forward turns the rate into a lever via the cylinder's no-load speed.
    speed_gain [1/s], speed_integral [1/s²]: the driver's speed controller (a driving
    scenario): the longitudinal force is the machine's mass times the reference's
    acceleration, the grade's pull and ``speed_gain·e + speed_integral·∫e`` (e: speed error
    [m/s]; :mod:`loadtwin.twin.drive`)."""

    arm_gain: Pos = 3.0
    implement_gain: Pos = 4.0
    speed_gain: Pos = 2.0
    speed_integral: Pos = 1.0


class Rut(_Model):
    """A rut one front wheel drops into (a driving scenario): it starts ``start`` [m] ahead
    of the wheel's contact along the machine's initial heading and is ``depth`` [m] deep from
    there on (a step down; the wheel runs along its floor)."""

    wheel: Literal["fl", "fr"]
    start: Pos
    depth: Annotated[float, Field(gt=0.0, le=0.5, allow_inf_nan=False)] = 0.15


class Scenario(_Model):
    """A validated scenario file."""

    name: str
    description: str = ""
    payload: NonNeg = 0.0
    start_loaded: bool = False
    payload_point: tuple[Real, Real] | None = None
    initial_arm: Angle = -0.55
    initial_implement: Angle = 0.1
    slope_pitch: Slope = 0.0
    slope_roll: Slope = 0.0
    rear_ballast: NonNeg = 0.0
    rear_ballast_cog: tuple[Real, Real, Real] = (-1.0, 0.0, 0.6)
    front_wheels: Literal["braked", "free"] = "braked"
    rut: Rut | None = None
    controller: Controller = Controller()
    params: dict[str, Real | bool] = {}
    phases: Annotated[tuple[Phase, ...], Field(min_length=1)]
    _raw: dict[str, Any] = PrivateAttr(default_factory=dict)

    @property
    def duration(self) -> float:
        """Sum of the phase durations [s]."""
        return sum(p.duration for p in self.phases)

    @property
    def drives(self) -> bool:
        """Whether the machine drives (a phase sets a speed or a steer angle, or a rut is
        given): the twin then gets its wheel spin and steer joints (:mod:`loadtwin.twin.drive`)."""
        return self.rut is not None or any(
            p.speed is not None or p.steer is not None for p in self.phases
        )

    @model_validator(mode="after")
    def _driving(self) -> Scenario:
        if self.drives and self.front_wheels != "braked":
            raise ValueError("front_wheels: a driving scenario steers and drives its front wheels")
        return self

    def with_overrides(self, **changes: Any) -> Scenario:
        """A re-validated copy with top-level fields or ``[params]`` changed (e.g.
        ``payload=500``, ``lift_speed=0.25``), or a field of one of the scenario's tables by
        its dotted name (``rut.depth=0.3``; not into the ``phases`` list: a phase's value
        that a ``[params]`` entry names is changed through it). An error names the
        overridden keys as its source."""
        d = copy.deepcopy(self._raw) if self._raw else self.model_dump(mode="json")
        params = dict(d.get("params", {}))
        source = f"{self.name} with the overrides {', '.join(changes)}"
        for k, v in changes.items():
            if k in params:
                params[k] = v
            elif "." in k:
                *path, last = k.split(".")
                tbl: Any = d
                for i, part in enumerate(path):
                    tbl = tbl.get(part) if isinstance(tbl, dict) else None
                    if not isinstance(tbl, dict):
                        where = ".".join(path[: i + 1])
                        raise ScenarioFileError(
                            f"{where!r} is not a table of this scenario (an override reaches "
                            "top-level fields, [params] and the fields of tables like [rut])",
                            path=source,
                            field=k,
                        )
                tbl[last] = v
            else:
                d[k] = v
        if params:
            d["params"] = params
        return parse_scenario_dict(d, source=source)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for the log metadata)."""
        return self.model_dump(mode="json")


BUILTIN = (
    "calibration",
    "calibration-carry",
    "work-cycle",
    "work-cycle-slope-pitch",
    "work-cycle-slope-roll",
    "yung2016",
    "tuerlinckx2025",
    "tip-test",
    "tip-test-ballast",
    "hold",
    "truck-loading",
    "turn-side-slope",
    "brake-downhill",
    "rut-side-slope",
    "drive-flat",
)
"""Built-in scenario names (``src/loadtwin/twin/scenarios/NAME.toml``)."""


def _substitute(data: dict[str, Any], source: str, text: str | None) -> dict[str, Any]:
    """Replace ``"$name"`` strings in the phases by ``params.name``."""
    params = data.get("params", {})
    if not isinstance(params, dict):
        raise ScenarioFileError("must be a table of name = number", path=source, field="params")
    out = copy.deepcopy(data)
    for i, ph in enumerate(out.get("phases", []) if isinstance(out.get("phases"), list) else []):
        if not isinstance(ph, dict):
            continue
        for k, v in list(ph.items()):
            if isinstance(v, str) and v.startswith("$"):
                if v[1:] not in params:
                    f = f"phases[{i}].{k}"
                    line = line_of(f, locate_keys(text)) if text else None
                    raise ScenarioFileError(
                        f"unknown parameter {v!r} (params: {', '.join(params) or 'none'})",
                        path=source,
                        field=f,
                        line=line,
                    )
                ph[k] = params[v[1:]]
            elif isinstance(v, dict):
                for kk, vv in list(v.items()):
                    if isinstance(vv, str) and vv.startswith("$") and vv[1:] in params:
                        v[kk] = params[vv[1:]]
    return out


def parse_scenario_dict(
    data: dict[str, Any], source: str = "<dict>", text: str | None = None
) -> Scenario:
    """Validate a parsed scenario (``"$name"`` values in phases are taken from ``[params]``).

    Raises:
        ScenarioFileError: naming the field (and the line when ``text`` is given).
    """
    sub = _substitute(data, source, text)
    sc: Scenario = validate(Scenario.model_validate, sub, text, source, ScenarioFileError)
    sc._raw = copy.deepcopy(data)
    return sc


def parse_scenario(text: str, source: str = "<text>") -> Scenario:
    """Parse and validate scenario TOML text.

    Raises:
        ScenarioFileError: naming the file, the field and the line.
    """
    data = read_toml(text, source, ScenarioFileError)
    return parse_scenario_dict(data, source=source, text=text)


def builtin_text(name: str) -> str:
    """TOML text of a built-in scenario."""
    return resources.files("loadtwin.twin").joinpath("scenarios", f"{name}.toml").read_text("utf-8")


def load_scenario(source: str | Path | Scenario) -> Scenario:
    """A built-in name, a path to a TOML file, or a Scenario (returned as is).

    Raises:
        ScenarioFileError: unknown name, unreadable or invalid file.
    """
    if isinstance(source, Scenario):
        return source
    name = str(source)
    if name in BUILTIN:
        return parse_scenario(builtin_text(name), source=name)
    path = Path(source)
    if not path.exists():
        raise ScenarioFileError(
            f"no such scenario file or built-in (built-ins: {', '.join(BUILTIN)})", path=name
        )
    try:
        text = path.read_text("utf-8")
    except OSError as exc:
        raise ScenarioFileError(f"cannot read the file: {exc.strerror}", path=path) from exc
    return parse_scenario(text, source=str(path))


def parse_override(spec: str) -> tuple[str, Any]:
    """``key=value`` with a TOML value (``payload=500``, ``slope_pitch=0.1``)."""
    if "=" not in spec:
        raise ScenarioFileError(f"override {spec!r} is not key=value", field=spec)
    k, v = spec.split("=", 1)
    try:
        val = tomllib.loads(f"v = {v}")["v"]
    except tomllib.TOMLDecodeError:
        val = v
    return k.strip(), val
