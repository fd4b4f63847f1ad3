"""Hardened calibration files: a hypothesis fuzz over a real calibration file, each mutation of
one field must give a CalibrationFileError (never a traceback) that names that field; and the
whole-file cases (encoding, nesting, size) give a clear error without a traceback.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from loadtwin.errors import CalibrationFileError
from loadtwin.estimation import load_calibration, make_estimator
from loadtwin.estimation.calfile import MAX_DEPTH, MAX_LIST
from loadtwin.estimation.synthetic import synthetic_log
from loadtwin.machine import load_machine

MACHINE = load_machine()


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    p = tmp_path_factory.mktemp("cal") / "cal.json"
    log = synthetic_log(payload=0.0, duration=20.0, seed=0)
    make_estimator("dynamic", MACHINE).calibrate(log, 0.0).save(p)
    doc: dict[str, Any] = json.loads(p.read_text())
    return doc


def _numeric_paths(doc: dict[str, Any]) -> list[tuple[str, ...]]:
    """Paths (settings.X, learned.X[...]) of every number in settings and learned."""
    out: list[tuple[str, ...]] = []

    def walk(v: Any, path: tuple[str, ...]) -> None:
        if isinstance(v, bool) or v is None or isinstance(v, str):
            return
        if isinstance(v, int | float):
            out.append(path)
        elif isinstance(v, list):
            for k, x in enumerate(v):
                walk(x, (*path, f"[{k}]"))
        elif isinstance(v, dict):
            for k, x in v.items():
                walk(x, (*path, f".{k}"))

    for top in ("settings", "learned"):
        for k, v in doc[top].items():
            if top == "learned" and k == "report_":
                continue
            walk(v, (top, f".{k}"))
    return out


def _set(doc: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    node: Any = doc[path[0]]
    keys: list[Any] = [int(p[1:-1]) if p.startswith("[") else p[1:] for p in path[1:]]
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value


def _dotted(path: tuple[str, ...]) -> str:
    return path[0] + "".join(path[1:])


MUTATIONS = {
    "nan": "NaN",
    "inf": "1e400",
    "huge_int": "9" * 5000,
    "huge": "1e300",
    "text": '"abc"',
    "long_list": "[" + ",".join(["1.0"] * (MAX_LIST + 1)) + "]",
    "deep": "[" * (MAX_DEPTH + 2) + "1" + "]" * (MAX_DEPTH + 2),
}


def _write_with(doc: dict[str, Any], path: tuple[str, ...], raw: str, out: Path) -> None:
    marker = "__MUTATED__"
    d = json.loads(json.dumps(doc))
    _set(d, path, marker)
    out.write_text(json.dumps(d).replace(f'"{marker}"', raw))


@settings(max_examples=120, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_fuzz_one_field_named(good: dict[str, Any], tmp_path: Path, data: st.DataObject) -> None:
    paths = _numeric_paths(good)
    path = data.draw(st.sampled_from(paths))
    kind = data.draw(st.sampled_from(sorted(MUTATIONS)))
    raw = MUTATIONS[kind]
    if kind == "text" and path[0] == "settings":
        raw = "[1, 2]"  # settings may hold text (method names); a list where a number goes
        if path[1][1:] not in ("cutoff_hz", "zeta", "window_s", "settle_s", "range_margin"):
            return
    f = tmp_path / "mutated.json"
    _write_with(good, path, raw, f)
    with pytest.raises(CalibrationFileError) as ei:
        load_calibration(f, MACHINE)
    msg = str(ei.value)
    # the field itself or, for containers, the path down to it
    assert _dotted(path) in msg or _dotted(path[:2]) in msg, (kind, _dotted(path), msg)


@pytest.mark.parametrize(
    ("key", "value"),
    [("window_s", -1), ("cutoff_hz", 0), ("zeta", 1e9), ("filter_order", 3), ("settle_s", -2)],
)
def test_settings_out_of_range_named(
    good: dict[str, Any], tmp_path: Path, key: str, value: float
) -> None:
    d = json.loads(json.dumps(good))
    d["settings"][key] = value
    f = tmp_path / "c.json"
    f.write_text(json.dumps(d))
    with pytest.raises(CalibrationFileError, match=rf"settings\.{key}"):
        load_calibration(f, MACHINE)


def test_whole_file_faults_without_traceback(good: dict[str, Any], tmp_path: Path) -> None:
    f = tmp_path / "c.json"
    f.write_text(json.dumps(good), encoding="utf-16")
    with pytest.raises(CalibrationFileError, match="not UTF-8"):
        load_calibration(f, MACHINE)
    f.write_text('{"a": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(CalibrationFileError, match="nested"):
        load_calibration(f, MACHINE)
    f.write_text(" " * (9 << 20))
    with pytest.raises(CalibrationFileError, match="bytes, at most"):
        load_calibration(f, MACHINE)


# ------------------------------------------------------------------ machine files

_NUM_LINE = re.compile(r"^([a-z_0-9]+) = (-?[0-9][0-9.e+-]*)\s*(#.*)?$", re.M)


def _machine_lines() -> list[re.Match[str]]:
    from loadtwin.machine import reference_text

    return list(_NUM_LINE.finditer(reference_text()))


@settings(max_examples=80, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_fuzz_machine_file_field_named(tmp_path: Path, data: st.DataObject) -> None:
    from loadtwin.errors import MachineFileError
    from loadtwin.machine import load_machine, reference_text

    text = reference_text()
    m = data.draw(st.sampled_from(_machine_lines()))
    bad = data.draw(st.sampled_from(["1e300", "nan", "inf", '"abc"', "-1e300"]))
    f = tmp_path / "m.toml"
    f.write_text(text[: m.start(2)] + bad + text[m.end(2) :])
    with pytest.raises(MachineFileError) as ei:
        load_machine(f)
    assert m.group(1) in str(ei.value), (m.group(0), bad, str(ei.value))


def test_machine_file_whole_file_faults(tmp_path: Path) -> None:
    from loadtwin.errors import MachineFileError
    from loadtwin.machine import load_machine, reference_text

    f = tmp_path / "m.toml"
    f.write_text(reference_text(), encoding="utf-16")
    with pytest.raises(MachineFileError, match="not UTF-8"):
        load_machine(f)
    f.write_text("a = " + "[" * 100_000 + "]" * 100_000)
    with pytest.raises(MachineFileError, match="nested"):
        load_machine(f)
    f.write_text(reference_text().replace("mass = 5300.0", "mass = " + "9" * 5000, 1))
    with pytest.raises(MachineFileError, match="digits"):
        load_machine(f)


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """A calibration file of each method (synthetic logs at 0 and 500 kg)."""
    logs = [
        synthetic_log(payload=0.0, duration=20.0, seed=0),
        synthetic_log(payload=500.0, duration=20.0, seed=1),
    ]
    out = {}
    for method in ("dynamic", "static", "interpolation"):
        p = tmp_path_factory.mktemp("cal") / f"{method}.json"
        make_estimator(method, MACHINE).calibrate(logs, [0.0, 500.0]).save(p)
        out[method] = json.loads(p.read_text())
    return out


def _reshaped(value: Any) -> list[tuple[str, Any]]:
    """Wrong shapes of a learned value: shorter, longer, a number for a list, a list for a
    number, a ragged nesting."""
    if isinstance(value, list):
        cases = [("short", value[:-1]), ("long", [*value, value[-1]]), ("scalar", 1.0)]
        if value and isinstance(value[0], list):
            cases.append(("ragged", [value[0][:-1], *value[1:]]))
        return cases
    return [("list", [value, value])]


@pytest.mark.parametrize("method", ["dynamic", "static", "interpolation"])
def test_learned_values_of_the_wrong_shape_are_refused_by_name(
    saved: dict[str, dict[str, Any]], tmp_path: Path, method: str
) -> None:
    """Issue 15: a calibration with a short ``pi_`` was loaded and then failed every packet.
    Every shape-checked learned value, made shorter, longer, a number or a list, is refused at
    load, naming the field; the unchanged file still loads."""
    doc = saved[method]
    f = tmp_path / "c.json"
    f.write_text(json.dumps(doc))
    load_calibration(f, MACHINE)  # the good file loads
    cls = type(make_estimator(method, MACHINE))
    tried = 0
    for name in cls.learned_shapes:
        for kind, bad in _reshaped(doc["learned"][name]):
            d = json.loads(json.dumps(doc))
            d["learned"][name] = bad
            f.write_text(json.dumps(d))
            with pytest.raises(CalibrationFileError) as ei:
                load_calibration(f, MACHINE)
            assert f"learned.{name}" in str(ei.value), (kind, name, str(ei.value))
            tried += 1
    assert tried > len(cls.learned_shapes)  # every field, most in several ways
    for bad_delays in ({"pitch": 0, "arm": 0}, {**doc["learned"]["delays_"], "arm": 1.5}):
        d = json.loads(json.dumps(doc))
        d["learned"]["delays_"] = bad_delays
        f.write_text(json.dumps(d))
        with pytest.raises(CalibrationFileError, match=r"learned\.delays_"):
            load_calibration(f, MACHINE)
