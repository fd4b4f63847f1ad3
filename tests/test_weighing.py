"""The machine as weighed: weighing records, the fit of the chassis mass/COG and front-axle
pivot, the twin's weighbridge against MuJoCo's mass and centre of mass, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from loadtwin.cli import main
from loadtwin.dynamics.com import attitude_matrix, vehicle_com
from loadtwin.kinematics.angles import arm_phi_from_reading, theta4_from_reading
from loadtwin.machine import load_machine
from loadtwin.machine.machine import Machine
from loadtwin.machine.weighing import (
    Weighing,
    WeighingFileError,
    WeighingRecord,
    parse_weighing,
    read_weighing,
    write_weighing,
)
from loadtwin.stability.weighing import (
    WeighingFitError,
    fit_weighing,
    predicted_loads,
    write_machine,
)
from loadtwin.twin.simulate import Twin
from loadtwin.twin.weighbridge import Scales, weighbridge

TILT = math.radians(10.0)


@pytest.fixture(scope="module")
def nominal() -> Machine:
    return load_machine("reference")


def _changed(m: Machine, dm: float, dcog: tuple[float, float, float], dpiv: float) -> Machine:
    d = m.to_dict()
    d["chassis"]["mass"] += dm
    d["chassis"]["cog"] = [c + e for c, e in zip(d["chassis"]["cog"], dcog, strict=True)]
    d["front_axle"]["pivot"][1] += dpiv
    return Machine.from_dict(d)


def _record(true: Machine, pitches=(0.0, -TILT, TILT), axle=False, **kw) -> WeighingRecord:
    ws = []
    for p in pitches:
        w = Weighing(pitch=p, arm_angle=-0.3, implement_angle=0.1, wheel_loads=(1, 1, 1, 1))
        n = predicted_loads(true, w)
        if axle:
            w = w.model_copy(update={"wheel_loads": None, "axle_loads": (n[0] + n[1], n[2] + n[3])})
        else:
            w = w.model_copy(update={"wheel_loads": tuple(float(v) for v in n)})
        ws.append(w)
    return WeighingRecord(weighings=tuple(ws), **kw)


def test_fit_recovers_a_known_chassis(nominal):
    """Readings made from a machine whose chassis and pivot differ from the file: the fit
    recovers them (the loads are linear in mass and mass moment: to round-off), and their
    sigma follows the scales' accuracy."""
    true = _changed(nominal, 180.0, (-0.04, 0.012, 0.06), 0.005)
    fit = fit_weighing(nominal, _record(true), pivot=True)
    assert fit.fitted == (True, True, True) and fit.fitted_pivot
    assert fit.mass == pytest.approx(true.spec.chassis.mass, abs=1e-6)
    np.testing.assert_allclose(fit.cog, true.spec.chassis.cog, atol=1e-8)
    assert fit.pivot_y == pytest.approx(0.005, abs=1e-8)
    assert fit.chi2 < 1e-12
    assert fit.machine.total_mass == pytest.approx(true.total_mass, abs=1e-6)
    # 0.5 % per scale on ≈ 7.6 t: the mass to ≈ 0.25 %, the height (10° tilts) to a few cm
    assert 5.0 < fit.sigma_mass < 40.0
    assert 0.005 < fit.sigma_cog[2] < 0.05
    # by default the pivot keeps the file's value; the COG then absorbs what it can
    default = fit_weighing(nominal, _record(true))
    assert not default.fitted_pivot and default.pivot_y == nominal.spec.front_axle.pivot[1]
    assert default.mass == pytest.approx(true.spec.chassis.mass, abs=1.0)
    assert default.chi2 > 1.0  # the front split is left unexplained


def test_unobservable_coordinates_keep_the_file(nominal):
    """Level only: no COG height (the loads do not depend on it); axle loads only: no lateral
    COG, no pivot."""
    true = _changed(nominal, 100.0, (0.03, 0.01, 0.05), 0.004)
    lvl = fit_weighing(nominal, _record(true, pitches=(0.0,)), pivot=True)
    assert lvl.fitted == (True, True, False)
    assert lvl.cog[2] == nominal.spec.chassis.cog[2] and lvl.sigma_cog[2] == 0.0
    assert lvl.cog[0] == pytest.approx(true.spec.chassis.cog[0], abs=1e-8)
    ax = fit_weighing(nominal, _record(true, axle=True), pivot=True)
    assert ax.fitted == (True, False, True)
    assert ax.cog[1] == nominal.spec.chassis.cog[1] and ax.pivot_y == 0.0
    assert ax.mass == pytest.approx(true.spec.chassis.mass, abs=1e-6)


def test_readings_of_another_machine_are_refused(nominal):
    """Readings in newtons instead of kilograms (× 9.81) need an impossible chassis."""
    rec = _record(nominal)
    bad = rec.model_copy(
        update={
            "weighings": tuple(
                w.model_copy(update={"wheel_loads": tuple(9.81 * v for v in w.wheel_loads)})
                for w in rec.weighings
            )
        }
    )
    with pytest.raises(WeighingFitError, match="wrong unit"):
        fit_weighing(nominal, bad, source="tickets.toml")


@pytest.mark.parametrize(
    ("text", "field", "line"),
    [
        ("[[weighings]]\narm_angle = -0.3\nimplement_angle = 0.1\n", "weighings[0].wheel_loads", 1),
        (
            "[[weighings]]\narm_angle = -0.3\nimplement_angle = 0.1\n"
            "wheel_loads = [1.0, 2.0, nan, 4.0]\n",
            "weighings[0].wheel_loads[2]",
            4,
        ),
        (
            "scale_accuracy = 0.001\n[[weighings]]\narm_angle = -0.3\nimplement_angle = 0.1\n"
            'axle_loads = [4000.0, 3000.0]\npitch = "level"\n',
            "weighings[0].pitch",
            6,
        ),
        ("weighings = []\n", "weighings", 1),
        ("[[weighings]\n", None, 1),
    ],
)
def test_bad_records_name_field_and_line(text, field, line):
    with pytest.raises(WeighingFileError) as ei:
        parse_weighing(text, source="w.toml")
    e = ei.value
    assert e.path == "w.toml" and e.line == line, str(e)
    if field is not None:
        assert e.field == field, str(e)


def test_record_and_machine_round_trip(tmp_path, nominal):
    rec = _record(_changed(nominal, 50.0, (0.01, 0.0, 0.0), 0.0), scale_resolution=5.0)
    write_weighing(rec, tmp_path / "w.toml")
    assert read_weighing(tmp_path / "w.toml") == rec
    fit = fit_weighing(nominal, rec)
    write_machine(fit.machine, tmp_path / "m.toml", "as weighed\nsecond line")
    back = load_machine(tmp_path / "m.toml")
    assert back.hash == fit.machine.hash
    assert (tmp_path / "m.toml").read_text().startswith("# as weighed\n# second line\n")
    with pytest.raises(WeighingFileError, match="cannot read"):
        read_weighing(tmp_path / "missing.toml")


# --- the twin's weighbridge against MuJoCo -------------------------------------------------
@pytest.fixture(scope="module")
def weighed():
    """Seed 0's machine as built (with 600 kg of rear ballast) on the twin's scales."""
    ov = {"rear_ballast": 600.0}
    rec = weighbridge(seed=0, overrides=ov)
    tw = Twin(
        "reference",
        "hold",
        seed=0,
        overrides={**ov, "payload": 0.0, "initial_arm": -0.3, "initial_implement": 0.1},
    )
    return rec, tw, fit_weighing(tw.machine_nominal, rec)


def test_weighbridge_record(weighed):
    rec, _, fit = weighed
    assert [w.name for w in rec.weighings] == [
        "level",
        "level, scales swapped",
        "nose-up 10°",
        "nose-down 10°",
    ]
    lvl, swp = rec.weighings[0], rec.weighings[1]
    assert lvl.pitch == swp.pitch and lvl.wheel_loads != swp.wheel_loads  # the same loads
    for w in rec.weighings:  # readings on the display step
        assert all(v % rec.scale_resolution == 0 for v in w.wheel_loads)
    assert rec.weighings[2].pitch == pytest.approx(-TILT, abs=0.02)  # + the tyres' tilt
    # readings consistent with the model within the scales' errors: chi2 per dof about 1
    assert fit.chi2 / fit.dof < 4.0


def test_weighed_mass_and_cog_against_mujoco(weighed):
    """The fitted machine's mass equals MuJoCo's total (model) mass and its COG, turned to the
    world by the readings, MuJoCo's subtree centre of mass (``true_cog_*``) within 4σ of the
    fit, plus 3 mm horizontally (the hold's settling) and 15 mm vertically (the chassis sits
    lower on its tyres than the rigid model's points)."""
    import mujoco

    _, tw, fit = weighed
    df = tw.run(2.0).df
    payload_body = tw.model.body("payload").mass[0] if tw.payload_mass == 0 else 0.0
    m_true = mujoco.mj_getTotalmass(tw.model) - float(payload_body)
    m_fit = fit.machine.total_mass
    assert abs(m_fit - m_true) < 4 * fit.sigma_mass + 1.0, (m_fit, m_true)
    assert abs(m_true - tw.machine_nominal.total_mass) > 4 * fit.sigma_mass  # it was needed
    seg = df.iloc[-500:]
    s = {
        c: float(seg[c].mean())
        for c in ("pitch", "roll", "axle_roll", "arm_angle", "implement_angle")
    }
    m = fit.machine
    phi = float(arm_phi_from_reading(m, s["arm_angle"]))
    th4 = float(theta4_from_reading(m, s["implement_angle"]))
    com = vehicle_com(m, phi, th4, 0.0, axle_roll=s["axle_roll"] - s["roll"]).com_no_payload
    world = attitude_matrix(s["roll"], s["pitch"]) @ com
    true = np.array([seg[f"true_cog_{a}"].mean() for a in "xyz"]) - np.array(
        [seg[f"true_chassis_{a}"].mean() for a in "xyz"]
    )
    err = world - true
    assert abs(err[0]) < 4 * fit.sigma_cog[0] + 0.003, err
    assert abs(err[1]) < 4 * fit.sigma_cog[1] + 0.003, err
    assert abs(err[2]) < 4 * fit.sigma_cog[2] + 0.015, err


def test_cli_weighbridge_and_weigh(tmp_path, capsys):
    rec, out = tmp_path / "rec.toml", tmp_path / "weighed.toml"
    assert main(["machine", "weighbridge", "--seed", "2", "--out", str(rec)]) == 0
    assert "nose-up" in capsys.readouterr().out
    assert main(["machine", "weigh", str(rec), "--out", str(out), "--json"]) == 0
    summ = json.loads(capsys.readouterr().out)
    assert summ["chassis_cog_m"]["fitted_axes"] == ["x", "y", "z"]
    m = load_machine(out)
    assert m.spec.chassis.mass == pytest.approx(summ["chassis_mass_kg"]["fitted"])
    assert main(["machine", "weigh", str(rec)]) == 0
    text = capsys.readouterr().out
    assert "chassis mass" in text and "chi2" in text
    assert main(["machine", "weigh", str(tmp_path / "nope.toml")]) != 0
    assert "nope.toml" in capsys.readouterr().err


def test_scales_without_error_leave_only_the_model(nominal):
    """Perfect scales: the fit's remaining error is the model's (rigid statics vs MuJoCo's
    compliant contacts): the whole machine's mass within 1 kg."""
    rec = weighbridge(seed=5, scales=Scales(resolution=0.0, accuracy=0.0))
    tw = Twin("reference", "hold", seed=5)
    fit = fit_weighing(tw.machine_nominal, rec)
    assert fit.machine.total_mass == pytest.approx(tw.machine.total_mass, abs=1.0)


class _FixedPayload:
    """A streaming estimator stub: 500 kg, always valid."""

    def update(self, sample):
        return {
            "t": sample["t"],
            "payload_mass": 500.0,
            "payload_mass_mvrms": 500.0,
            "payload_sigma": 10.0,
            "valid": True,
        }

    def reset(self):
        pass


def test_service_assesses_with_the_weighed_machine(nominal):
    """``start_service(..., stability_machine=...)`` (``serve --weighing``, the demo): the
    pipeline's stability uses the weighed machine, the display the file's geometry."""
    from loadtwin.commands.serve import start_service

    fit = fit_weighing(nominal, _record(_changed(nominal, -200.0, (0.05, 0.0, 0.0), 0.0)))
    with start_service(
        nominal, _FixedPayload(), udp=("127.0.0.1", 0), http=None, stability_machine=fit.machine
    ) as s:
        assert s.pipeline.machine.hash == fit.machine.hash != nominal.hash
        assert s.udp_address[0] == "127.0.0.1"
    with start_service(nominal, _FixedPayload(), udp=("127.0.0.1", 0), http=None) as s:
        assert s.pipeline.machine.hash == nominal.hash
