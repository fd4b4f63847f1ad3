"""``loadtwin calibrate`` and ``loadtwin estimate``: files, strict JSON, the plot."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from loadtwin.cli import main
from loadtwin.estimation.synthetic import synthetic_log
from loadtwin.io import write_log

RATE = 500.0
KEYS = (
    "payload_mean",
    "payload_mvrms_mean",
    "E_percent",
    "E_mvrms_percent",
    "abs_error_kg",
    "valid_fraction",
)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    out = {}
    for name, kw in {
        "cal0": dict(payload=0.0, seed=51, duration=60.0),
        "t475": dict(payload=475.0, seed=52, duration=30.0),
        "t0": dict(payload=0.0, seed=53, duration=30.0),
    }.items():
        lg = synthetic_log(rate=RATE, **kw)
        out[name] = write_log(lg.df, d / f"{name}.parquet", lg.metadata)
    out["dir"] = d
    return out


def _json(capsys):
    text = capsys.readouterr().out.strip()
    assert text.count("\n") == 0  # ONE object
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))


def test_calibrate_and_estimate(files, capsys):
    d = files["dir"]
    cal = d / "cal.json"
    assert (
        main(
            [
                "calibrate",
                "dynamic",
                str(files["cal0"]),
                "--known-payload",
                "0",
                "--out",
                str(cal),
                "--damping",
                "ls",
                "--friction",
                "full",
                "--latency",
                "machine",
            ]
        )
        == 0
    )
    capsys.readouterr()
    doc = json.loads(cal.read_text())
    assert doc["settings"]["friction"] == "full" and doc["method"] == "dynamic"
    assert (
        main(
            [
                "estimate",
                "--calibration",
                str(cal),
                str(files["t475"]),
                "--json",
                "--out",
                str(d / "est.parquet"),
                "--plot",
                str(d / "est.png"),
            ]
        )
        == 0
    )
    r = _json(capsys)
    for k in KEYS:
        assert k in r
    assert r["E_mvrms_percent"] < 5.0 and abs(r["payload_mean"] - 475) < 25
    est = pd.read_parquet(d / "est.parquet")
    assert {"t", "payload_mass", "payload_mass_mvrms", "valid"} <= set(est.columns)
    assert (d / "est.png").stat().st_size > 10_000
    # zero payload: percent errors are null, absolute error is a number
    assert main(["estimate", "--calibration", str(cal), str(files["t0"]), "--json"]) == 0
    r0 = _json(capsys)
    assert r0["E_percent"] is None and r0["E_mvrms_percent"] is None
    assert isinstance(r0["abs_error_kg"], float)


def test_log_without_truth(files, capsys, tmp_path):
    cal = tmp_path / "c.json"
    assert main(["calibrate", "dynamic", str(files["cal0"]), "--out", str(cal), "--json"]) == 0
    assert _json(capsys)["method"] == "dynamic"
    df = pd.read_parquet(files["t475"])
    bare = write_log(
        df[[c for c in df.columns if not c.startswith("true_")]], tmp_path / "bare.csv"
    )
    assert (
        main(
            [
                "estimate",
                "--calibration",
                str(cal),
                str(bare),
                "--json",
                "--plot",
                str(tmp_path / "p.png"),
            ]
        )
        == 0
    )
    r = _json(capsys)
    assert r["E_percent"] is None and r["abs_error_kg"] is None
    assert r["payload_mean"] is not None
    # a log whose IMU's specific force was not recorded (the columns empty): estimated, and
    # the command says so on stderr
    cut = write_log(df.assign(acc_x=np.nan, acc_z=np.nan), tmp_path / "no_imu.parquet")
    assert main(["estimate", "--calibration", str(cal), str(cut), "--json"]) == 0
    io = capsys.readouterr()
    assert json.loads(io.out)["payload_mean"] is not None
    assert io.err.strip() == (
        f"loadtwin estimate: warning: {cut}: no channel acc_x, acc_z: estimated without what "
        "they add (DynamicEstimator.optional_channels())"
    )


def test_errors_exit_nonzero(files, capsys, tmp_path):
    with pytest.raises(SystemExit):
        main(
            [
                "calibrate",
                "interpolation",
                str(files["cal0"]),
                "--out",
                str(tmp_path / "x.json"),
                "--damping",
                "ls",
            ]
        )
    # one log for interpolation: a CalibrationError, reported, exit 1
    assert (
        main(
            [
                "calibrate",
                "interpolation",
                str(files["cal0"]),
                "--known-payload",
                "0",
                "--out",
                str(tmp_path / "x.json"),
            ]
        )
        == 1
    )
    assert "two calibration logs" in capsys.readouterr().err
    assert (
        main(["estimate", "--calibration", str(tmp_path / "missing.json"), str(files["t0"])]) == 1
    )


def test_report_tables_are_computed():
    """The report runs end to end (synthetic source, one section) and states the fold."""
    from loadtwin.studies.estimator_report import build_report, format_report, synthetic_source

    rep = build_report(synthetic_source(0), ["damping"])
    rows = [c.result for c in rep["damping"]]
    assert all("FAILED" not in r["label"] for r in rows)
    assert rows[0]["E_mvrms_percent"] > 3 * rows[1]["E_mvrms_percent"]
    text = format_report(rep, "synthetic")
    assert "lowers Ē_MvRMS" in text and "| configuration |" in text


def test_bench_functions():
    from loadtwin.studies.bench.estimators import bench_batch, bench_stream, calibrated

    est, log = calibrated("dynamic", rate=500.0)
    assert bench_batch(est, log, n=50_000, repeat=1) > 1e5
    assert 0 < bench_stream(est, log, n=500) < 1e4
