"""Machine files: the reference loads, identity is stable, bad files name field and line."""

from __future__ import annotations

import re

import pytest

from loadtwin.cli import main
from loadtwin.errors import MachineFileError
from loadtwin.machine import load_machine, parse_machine, reference_text


def _edit(pattern: str, repl: str, count: int = 1) -> str:
    text, n = re.subn(pattern, repl, reference_text(), count=count, flags=re.M)
    assert n == count, f"pattern {pattern!r} not found"
    return text


def _line_of(text: str, needle: str) -> int:
    for i, line in enumerate(text.splitlines(), 1):
        if needle in line:
            return i
    raise AssertionError(needle)


def test_reference_has_table1_values():
    m = load_machine("reference")
    ld = m.spec.loader
    assert (ld.arm.mass, ld.arm.r, ld.arm.alpha, ld.arm.inertia, ld.arm.length) == (
        1320.0,
        1.42,
        0.23,
        780.8,
        2.85,
    )
    assert (ld.implement.mass, ld.implement.r, ld.implement.alpha, ld.implement.inertia) == (
        272.7,
        0.4723,
        0.2663,
        34.59,
    )
    assert (ld.arm_cylinder.bore, ld.arm_cylinder.rod_diameter) == (0.1475, 0.0381)
    assert (ld.implement_cylinder.bore, ld.implement_cylinder.rod_diameter) == (0.1079, 0.0165)
    st = m.twin.stress  # Table 1's C_HC: the harsh twin's physical damping
    assert st is not None and (st.arm_cylinder, st.implement_cylinder) == (3.9e5, 1.15e5)
    assert m.rated_payload == 1500.0
    assert m.a2 == pytest.approx(2.97, abs=0.001)
    assert m.tractor_mass == 6000.0
    assert (m.spec.sensors.eta_arm, m.spec.sensors.eta_implement) == (1.0, 1.0)


def test_identity_is_content_hash():
    a = load_machine("reference")
    b = parse_machine(reference_text() + "\n# a comment changes nothing\n")
    assert a.hash == b.hash and len(a.hash) == 16
    c = parse_machine(_edit(r"^mass = 5300.0", "mass = 5301.0"))
    assert c.hash != a.hash
    assert a.identity == {"name": "reference", "hash": a.hash}


@pytest.mark.parametrize(
    ("pattern", "repl", "field", "needle", "words"),
    [
        # missing field: the line is that of its table header
        (r"^mass = 1320.0 .*\n", "", "loader.arm.mass", "[loader.arm]", "missing"),
        (r"^mass = 5300.0", "mass = -5300.0", "chassis.mass", "mass = -5300.0", "greater than 0"),
        (r"^mass = 5300.0", 'mass = "heavy"', "chassis.mass", 'mass = "heavy"', "valid number"),
        (
            r"^l_max = 1.82",
            "l_max = 3.5",
            "loader.arm_cylinder.l_max",
            "l_max = 3.5",
            "cannot reach",
        ),
        (
            r"^l_min = 1.02",
            "l_min = 0.2",
            "loader.arm_cylinder.l_min",
            "l_min = 0.2",
            "cannot reach",
        ),
        (
            r"^bore = 0.1079 .*",
            "bore = 0.01",
            "loader.implement_cylinder.rod_diameter",
            "rod_diameter = 0.0165",
            "smaller than bore",
        ),
        (
            r"^roll_stop = 0.15",
            "rol_stop = 0.15",
            "front_axle.rol_stop",
            "rol_stop",
            "unknown field",
        ),
        (
            r"^center = \[2.73, 0.95, 0.66\]",
            "center = [2.73, 0.95]",
            "wheels.fl.center[2]",
            "center = [2.73, 0.95]",
            "",
        ),
    ],
)
def test_bad_machine_files_name_field_and_line(tmp_path, pattern, repl, field, needle, words):
    text = _edit(pattern, repl)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(MachineFileError) as ei:
        load_machine(path)
    err = ei.value
    assert err.field == field
    assert err.path == str(path)
    assert err.line == _line_of(text, needle)
    assert words in err.detail
    assert f"{path}:{err.line}: field '{field}'" in str(err)


def test_toml_syntax_error_has_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(reference_text().replace("mass = 700.0", "mass = = 700"))
    with pytest.raises(MachineFileError) as ei:
        load_machine(path)
    assert ei.value.line == _line_of(path.read_text(), "mass = = 700")


def test_cli_machine_show_and_check(tmp_path, capsys):
    assert main(["machine", "show"]) == 0
    out = capsys.readouterr().out
    assert "1320 " in out and "kg" in out and "a2" in out
    good = tmp_path / "m.toml"
    good.write_text(reference_text())
    assert main(["machine", "check", str(good)]) == 0
    bad = tmp_path / "b.toml"
    bad.write_text(_edit(r"^mass = 5300.0", "mass = -1.0"))
    assert main(["machine", "check", str(bad)]) == 1
    assert "chassis.mass" in capsys.readouterr().err
