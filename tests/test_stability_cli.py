"""``loadtwin stability``: strict JSON, the per-sample table equal to the Python API, the plot,
rules and errors. One twin calibration log and one work cycle, shared by the module."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from loadtwin.cli import main
from loadtwin.estimation import load_calibration, make_estimator
from loadtwin.io.logs import read_log
from loadtwin.machine import load_machine
from loadtwin.stability import RatedCapacityRule, VehicleStability
from loadtwin.stability.report import stability_frame
from loadtwin.twin.simulate import simulate


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("stab")
    cal_log = simulate("calibration", seed=3, out=d / "cal.parquet")
    est = make_estimator("dynamic", "reference").calibrate([cal_log.df], [0.0])
    est.save(d / "cal.json")
    simulate("work-cycle", seed=3, out=d / "wc.parquet")
    return d


def _strict(text: str) -> dict:
    def bad(c: str) -> None:
        raise AssertionError(f"non-strict JSON constant {c}")

    out: dict = json.loads(text, parse_constant=bad)
    return out


def test_json_table_and_plot(files, capsys):
    d = files
    code = main(
        [
            "stability",
            "--calibration",
            str(d / "cal.json"),
            str(d / "wc.parquet"),
            "--json",
            "--plot",
            str(d / "wc.png"),
            "--out",
            str(d / "stab.parquet"),
        ]
    )
    assert code == 0
    s = _strict(capsys.readouterr().out)
    for key in (
        "min_margin_m",
        "critical_edge",
        "min_allowable_kg",
        "status_fraction",
        "force_angle",
        "truth",
    ):
        assert key in s
    assert s["rule"] == "tipping" and s["samples"] == 35000
    assert math.isclose(sum(s["status_fraction"].values()), 1.0)
    assert s["critical_edge"] in ("front-left", "front-right", "rear")
    tr = s["truth"]
    # The nominal file vs the machine as built: the perturbation tolerances alone move the
    # whole-vehicle COG by 27 mm median, 63 mm at the 99th percentile and 70 mm at most over
    # 200 seeds (Monte Carlo with loadtwin.twin.perturb), plus ~12 mm of chassis sinking on the
    # tyres that the model does not see: 80 mm bounds it without being loose.
    assert tr["cog_error_mm"]["known_payload"]["norm"]["rms"] < 80.0
    assert set(tr["wheel_lift"]) >= {"predicted", "actual", "dt_s"}
    assert (d / "wc.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # the table is the Python API's, sample for sample
    table = pd.read_parquet(d / "stab.parquet")
    m = load_machine("reference")
    log = read_log(d / "wc.parquet")
    e = load_calibration(d / "cal.json", m).estimate(log)
    ref = stability_frame(
        VehicleStability(m),
        log.df,
        np.fmax(e["payload_mass"].to_numpy(), e["payload_mass_mvrms"].to_numpy()),
        e["payload_sigma"].to_numpy(),
        e["valid"].to_numpy(),
    )
    # the static columns are the Python API's; the operator's status (the service's
    # pipeline over the log) replaces ``status``, the static one kept as ``status_static``
    extra = ["status_static", "allowable_operator_kg", "load_ratio_operator"]
    assert list(table.columns) == list(ref.columns) + extra
    table["status"], table["status_static"] = table["status_static"], table["status"]
    for c in ref.columns:
        if not pd.api.types.is_numeric_dtype(ref[c]) or ref[c].dtype == bool:
            assert (table[c].astype(str).to_numpy() == ref[c].astype(str).to_numpy()).all(), c
        else:
            np.testing.assert_allclose(
                table[c].to_numpy(), ref[c].to_numpy(), rtol=0, atol=0, equal_nan=True, err_msg=c
            )
    assert s["min_margin_m"] == pytest.approx(np.nanmin(table["min_margin"]))
    assert s["min_allowable_kg"] == pytest.approx(np.nanmin(table["allowable_kg"]))
    for name in ("ok", "warning", "danger", "unknown"):
        assert s["status_fraction_static"][name] == pytest.approx((table["status"] == name).mean())
        assert s["status_fraction"][name] == pytest.approx(
            (table["status_static"] == name).mean()  # swapped above: the operator's
        )
    assert s["min_allowable_operator_kg"] == pytest.approx(
        np.nanmin(table["allowable_operator_kg"])
    )


def test_a_braking_that_tips_is_danger_in_the_operators_status(tmp_path, capsys):
    """``brake-downhill`` with a payload that tips the machine (build 1, 110 % of its tipping
    load, docs/driving.md): the static assessment alone never shows danger before the lift-off;
    the operator's status (the service's pipeline, with the dynamic measure) does, at least
    0.5 s before it, as the service would (the issue's warning time), and its allowable weight
    goes below zero. The truth check finds the twin's own lift-off (the driving twin stops
    there, before a tyre's load reaches 1 N) and leaves out the COG error of a machine that
    drove."""
    from loadtwin.stability import report
    from loadtwin.twin import stepper

    # the truth check's fallback is the twin's own lift-off rule (1 ms steps)
    assert report.LIFT_MEAN_FORCE == stepper.LIFTOFF_MEAN_FORCE
    assert pytest.approx(stepper.LIFTOFF_MEAN_STEPS * 1e-3) == report.LIFT_MEAN_S
    cal = simulate("calibration", seed=1, out=tmp_path / "cal.parquet")
    make_estimator("dynamic", "reference").calibrate([cal.df], [0.0]).save(tmp_path / "cal.json")
    brake = tmp_path / "brake.parquet"
    assert (
        main(
            [
                "simulate",
                "brake-downhill",
                "--seed",
                "1",
                "--payload",
                "1238",
                "--out",
                str(brake),
                "--quiet",
            ]
        )
        == 0
    )
    log = read_log(brake)
    lift = float(log.metadata["rear_liftoff_time"])
    wheel = log.metadata["liftoff_wheel"]
    assert f"stopped at a wheel lift-off: {wheel} at t = {lift:.3f} s" in capsys.readouterr().err
    args = [
        "stability",
        "--calibration",
        str(tmp_path / "cal.json"),
        str(tmp_path / "brake.parquet"),
    ]
    assert main([*args, "--json", "--out", str(tmp_path / "st.parquet")]) == 0
    s = _strict(capsys.readouterr().out)
    tr = s["truth"]
    assert tr["wheel_lift"]["actual"]["t_s"] == pytest.approx(lift, abs=1.5e-3)
    assert tr["wheel_lift"]["actual"]["wheel"] == log.metadata["liftoff_wheel"]
    assert tr["cog_error_mm"] is None and tr["travel_m"] > 10.0
    table = pd.read_parquet(tmp_path / "st.parquet")
    t = table["t"].to_numpy()
    before = t < lift
    assert not (table["status_static"][before] == "danger").any()
    danger = (table["status"] == "danger").to_numpy() & before
    # the danger that holds up to the lift-off began at least 0.5 s before it
    last_off = np.flatnonzero(before & ~danger)[-1]
    assert danger[last_off + 1 :][before[last_off + 1 :]].all() and danger[before][-1]
    assert lift - t[last_off + 1] >= 0.5
    assert s["min_allowable_operator_kg"] < 0.0 < s["min_allowable_kg"]
    assert main([*args]) == 0
    text = capsys.readouterr().out
    assert "(the operator's: static and dynamic" in text and "COG error         n/a" in text


def test_rules_and_text_output(files, capsys):
    d = files
    out = d / "rc.csv"
    code = main(
        [
            "stability",
            "--calibration",
            str(d / "cal.json"),
            str(d / "wc.parquet"),
            "--rule",
            "rated-capacity",
            "--preset",
            "pallet-forks",
            "--k-sigma",
            "1",
            "--static",  # the static numbers (the operator's status: the test above)
            "--out",
            str(out),
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "rated-capacity" in text and "min margin" in text and "COG error" in text
    t = pd.read_csv(out)
    f = RatedCapacityRule.preset("pallet-forks").factor
    good = np.isfinite(t["tipping_mass"]) & np.isfinite(t["payload_mass"])
    expect = f * t["tipping_mass"] - (t["payload_mass"] + 1.0 * t["payload_sigma"])
    np.testing.assert_allclose(t["allowable_kg"][good], expect[good], rtol=1e-9, atol=1e-6)
    assert (t["tipping_mass"][good] <= t["tipping_mass_rigid"][good]).all()
    assert (t["tipping_mass"][good] < t["tipping_mass_rigid"][good]).mean() > 0.9

    # --no-compliance: the rigid tipping payload (the default run's tipping_mass_rigid)
    rigid = d / "rigid.csv"
    args = ["stability", "--calibration", str(d / "cal.json"), str(d / "wc.parquet"), "--static"]
    assert (
        main(
            [
                *args,
                "--rule",
                "rated-capacity",
                "--preset",
                "pallet-forks",
                "--k-sigma",
                "1",
                "--no-compliance",
                "--out",
                str(rigid),
            ]
        )
        == 0
    )
    assert "no compliance" in capsys.readouterr().out
    r = pd.read_csv(rigid)
    np.testing.assert_array_equal(r["tipping_mass"], r["tipping_mass_rigid"])
    np.testing.assert_allclose(r["tipping_mass"], t["tipping_mass_rigid"], rtol=1e-12)

    assert (
        main(
            [
                "stability",
                "--calibration",
                str(d / "cal.json"),
                str(d / "wc.parquet"),
                "--rule",
                "rear-axle-share",
                "--json",
            ]
        )
        == 0
    )
    assert _strict(capsys.readouterr().out)["rule"] == "rear-axle-share"


def test_errors_name_the_problem(files, capsys):
    d = files
    cal, log = str(d / "cal.json"), str(d / "wc.parquet")
    assert main(["stability", "--calibration", cal, log, "--preset", "bucket"]) == 1
    assert "--preset" in capsys.readouterr().err
    assert (
        main(
            [
                "stability",
                "--calibration",
                cal,
                log,
                "--rule",
                "rated-capacity",
                "--preset",
                "shovel",
            ]
        )
        == 1
    )
    assert "shovel" in capsys.readouterr().err
    assert main(["stability", "--calibration", str(d / "missing.json"), log]) == 1
    assert "missing.json" in capsys.readouterr().err
    assert main(["stability", "--calibration", cal, str(d / "missing.parquet")]) == 1
    assert "missing.parquet" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["stability", log])  # --calibration is required


def test_weighing_option(files, capsys):
    """``--weighing RECORD``: the stability uses the machine file fitted to the record (the
    estimator keeps the calibration's machine); a bad record names its file and field."""
    from loadtwin.machine.weighing import write_weighing
    from loadtwin.twin.weighbridge import weighbridge

    d = files
    write_weighing(weighbridge(seed=3), d / "w.toml")
    base = ["stability", "--calibration", str(d / "cal.json"), str(d / "wc.parquet"), "--json"]
    base.append("--static")  # the stability machine's numbers
    assert main(base) == 0
    plain = _strict(capsys.readouterr().out)
    assert main([*base, "--weighing", str(d / "w.toml")]) == 0
    w = _strict(capsys.readouterr().out)
    assert plain["weighing"] is None and w["weighing"] == str(d / "w.toml")
    assert plain["stability_machine_hash"] == plain["machine_hash"]
    assert w["stability_machine_hash"] != w["machine_hash"]
    assert w["payload"] == plain["payload"]  # the same estimator
    assert w["min_tipping_mass_kg"] != pytest.approx(plain["min_tipping_mass_kg"], rel=1e-4)
    (d / "bad.toml").write_text("[[weighings]]\narm_angle = 0.1\nimplement_angle = 0.0\n")
    assert main([*base, "--weighing", str(d / "bad.toml")]) != 0
    err = capsys.readouterr().err
    assert "bad.toml:1" in err and "wheel_loads" in err
