"""A study specification: which cells to run (``SPEC.toml``).

A study crosses **factors** (machine, build seed, payload, slope, sensor zero shift, estimator
preset, …) in a ``grid`` (every combination) or a ``random`` design (``samples`` cells, each
factor drawn independently from ``seed``) and runs one **cell** of its ``kind`` per combination
(:mod:`loadtwin.studies.study.cells`). A factor is written as a list of values, an integer range
``{from = 1, to = 50}`` (both ends included) or, in a random design, a uniform interval
``{low = 0.0, high = 1.0}``; random cell ``i`` is drawn from the generator ``(seed, i)``, so
that raising ``samples`` keeps the cells already drawn. Factors left out take the kind's
default; ``[settings]`` holds fixed inputs (any factor with one value). Example::

    name = "payload"
    kind = "payload"
    design = "grid"
    [factors]
    machine = ["reference", "compact"]
    build = {from = 1, to = 50}
    payload_fraction = [0.333, 1.0]

Nothing in a spec is executed: names are checked against the kind's factors, values against
their types and ranges, and an error names the file, the field and its line.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, field_validator

from loadtwin.errors import StudySpecError
from loadtwin.machine.tomlfile import line_of, locate_keys, read_toml, validate
from loadtwin.studies.study.cells import KINDS, FactorDef

MAX_CELLS = 100_000
"""Largest study a spec may ask for (a typo in a range should not start a million runs)."""

SPECS_DIR = Path(__file__).parent / "specs"
"""The built-in specs (``loadtwin study NAME`` runs ``specs/NAME.toml``)."""


class IntRange(BaseModel):
    """``{from = a, to = b}``: the integers a…b, both included."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    start: int = Field(alias="from")
    stop: int = Field(alias="to")


class Interval(BaseModel):
    """``{low = a, high = b}``: uniform in [a, b] (random designs only)."""

    model_config = ConfigDict(extra="forbid")
    low: float
    high: float


Factor = list[Any] | IntRange | Interval


class StudySpec(BaseModel):
    """The validated spec (see the module docstring)."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.\-]+$")
    kind: Literal["twin", "payload", "tip"]
    description: str = ""
    design: Literal["grid", "random"] = "grid"
    samples: int | None = Field(default=None, ge=1, le=MAX_CELLS)
    seed: int = Field(default=0, ge=0, le=2**32 - 1)
    factors: dict[str, Factor] = Field(default_factory=dict)
    settings: dict[str, Any] = Field(default_factory=dict)
    _base: Path | None = PrivateAttr(default=None)

    @property
    def base_dir(self) -> Path | None:
        """The spec file's directory: relative machine and scenario files are read from it."""
        return self._base

    @field_validator("factors")
    @classmethod
    def _nonempty(cls, v: dict[str, Factor]) -> dict[str, Factor]:
        for k, f in v.items():
            if isinstance(f, list) and not f:
                raise ValueError(f"{k}: an empty list of values")
            if isinstance(f, IntRange) and f.stop < f.start:
                raise ValueError(f"{k}: 'to' ({f.stop}) below 'from' ({f.start})")
            if isinstance(f, Interval) and not (
                math.isfinite(f.low) and math.isfinite(f.high) and f.high >= f.low
            ):
                raise ValueError(f"{k}: need finite low <= high")
        return v


def _check_value(name: str, fd: FactorDef, v: Any, where: str) -> Any:
    """``v`` converted to the factor's type and inside its range, else ValueError."""
    if fd.type is bool:
        if not isinstance(v, bool):
            raise ValueError(f"{where}: {name} is true or false, not {v!r}")
        return v
    if fd.type is str:
        if not isinstance(v, str):
            raise ValueError(f"{where}: {name} is a name, not {v!r}")
        if fd.choices is not None and v not in fd.choices:
            raise ValueError(f"{where}: {name} {v!r} is not one of {', '.join(fd.choices)}")
        return v
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"{where}: {name} is a number, not {v!r}")
    if fd.type is int and (isinstance(v, float) and not v.is_integer()):
        raise ValueError(f"{where}: {name} is an integer, not {v!r}")
    x = fd.type(v)
    if not math.isfinite(float(x)):
        raise ValueError(f"{where}: {name} must be finite")
    lo, hi = fd.bounds
    if not lo <= x <= hi:
        raise ValueError(f"{where}: {name} = {x!r} outside [{lo:g}, {hi:g}] {fd.unit}".rstrip())
    return x


def _check(spec: StudySpec) -> None:
    defs = KINDS[spec.kind].factors
    for sect, d in (("factors", spec.factors), ("settings", spec.settings)):
        for k in d:
            if k not in defs:
                raise ValueError(
                    f"{sect}.{k}: not a factor of a {spec.kind} study; its factors: "
                    + ", ".join(defs)
                )
    both = set(spec.factors) & set(spec.settings)
    if both:
        raise ValueError(f"settings.{sorted(both)[0]}: also given in [factors]")
    for k, f in spec.factors.items():
        fd = defs[k]
        if isinstance(f, list):
            for v in f:
                _check_value(k, fd, v, f"factors.{k}")
        elif isinstance(f, IntRange):
            if fd.type is not int:
                raise ValueError(f"factors.{k}: an integer range for a {fd.type.__name__} factor")
            _check_value(k, fd, f.start, f"factors.{k}")
            _check_value(k, fd, f.stop, f"factors.{k}")
        else:
            if spec.design != "random":
                raise ValueError(f"factors.{k}: an interval needs design = 'random'")
            if fd.type is not float:
                raise ValueError(f"factors.{k}: an interval for a {fd.type.__name__} factor")
            _check_value(k, fd, f.low, f"factors.{k}")
            _check_value(k, fd, f.high, f"factors.{k}")
    for k, v in spec.settings.items():
        _check_value(k, defs[k], v, f"settings.{k}")
    if spec.design == "random" and spec.samples is None:
        raise ValueError("samples: a random design needs the number of cells")
    if spec.design == "grid" and spec.samples is not None:
        raise ValueError("samples: only for design = 'random'")
    n = grid_size(spec) if spec.design == "grid" else spec.samples or 0
    if n > MAX_CELLS:
        raise ValueError(f"factors: the grid has {n} cells (at most {MAX_CELLS})")


def grid_size(spec: StudySpec) -> int:
    """The number of cells of a grid design (counted, not built)."""
    n = 1
    for f in spec.factors.values():
        n *= f.stop - f.start + 1 if isinstance(f, IntRange) else len(_values(f))
    return n


def _values(f: Factor) -> list[Any]:
    if isinstance(f, IntRange):
        return list(range(f.start, f.stop + 1))
    assert isinstance(f, list)
    return list(f)


def spec_cells(spec: StudySpec) -> list[dict[str, Any]]:
    """The cells' inputs (every factor of the kind: given, fixed or default), in a stable order."""
    defs = KINDS[spec.kind].factors
    fixed = {k: fd.default for k, fd in defs.items()}
    fixed.update(spec.settings)
    names = list(spec.factors)
    if spec.design == "grid":
        combos = itertools.product(*(_values(spec.factors[k]) for k in names))
        rows = [dict(zip(names, c, strict=True)) for c in combos]
    else:
        # cell i from its own generator (seed, i): a larger ``samples`` keeps the first cells,
        # so that a study grown later computes only the new ones
        rows = []
        for i in range(int(spec.samples or 0)):
            rng = np.random.default_rng([spec.seed, i])
            row: dict[str, Any] = {}
            for k in names:
                f = spec.factors[k]
                if isinstance(f, Interval):
                    row[k] = float(rng.uniform(f.low, f.high))
                elif isinstance(f, IntRange):
                    row[k] = int(rng.integers(f.start, f.stop + 1))
                else:
                    row[k] = f[int(rng.integers(0, len(f)))]
            rows.append(row)
    out = []
    for r in rows:
        cell = dict(fixed)
        cell.update({k: defs[k].type(v) if defs[k].type is not str else v for k, v in r.items()})
        out.append({k: cell[k] for k in defs})  # the kind's factor order
    return out


def parse_spec(text: str, path: str | Path | None = None) -> StudySpec:
    """Parse and check a spec's TOML text.

    Raises:
        StudySpecError: naming the file, the field and its line.
    """

    data = read_toml(text, path, StudySpecError)
    spec: StudySpec = validate(StudySpec.model_validate, data, text, path, StudySpecError)
    try:
        _check(spec)
    except ValueError as exc:  # "field.path: detail"
        field, _, detail = str(exc).partition(": ")
        raise StudySpecError(
            detail, path=path, field=field, line=line_of(field, locate_keys(text))
        ) from None
    if path is not None:
        spec._base = Path(path).resolve().parent
    return spec


def builtin_specs() -> list[str]:
    """Names of the built-in specs."""
    return sorted(p.stem for p in SPECS_DIR.glob("*.toml"))


def load_spec(name_or_path: str | Path) -> tuple[StudySpec, str]:
    """A spec from a file, or a built-in one by name → ``(spec, source text)``.

    Raises:
        StudySpecError: unreadable, not UTF-8, or invalid (naming the field).
    """
    p = Path(name_or_path)
    if not p.exists() and str(name_or_path) in builtin_specs():
        p = SPECS_DIR / f"{name_or_path}.toml"
    try:
        text = p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise StudySpecError(
            "no such file, nor a built-in spec (" + ", ".join(builtin_specs()) + ")", path=p
        ) from None
    except UnicodeDecodeError as exc:
        raise StudySpecError(f"not UTF-8 text ({exc.reason})", path=p) from None
    except OSError as exc:
        raise StudySpecError(f"cannot read: {exc.strerror}", path=p) from None
    return parse_spec(text, p), text
