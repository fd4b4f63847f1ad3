"""ONE contract test over every payload estimator (scikit-learn's ``parametrize_with_checks``
idea): calibrate returns self, NotCalibratedError before calibration, calibrating twice gives
the same result, save/load gives the same estimates, streaming equals batch to 1e-9, truth
columns change nothing, calibration files are refused for another machine or a newer schema."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pandas as pd
import pytest

from loadtwin.errors import CalibrationFileError, NotCalibratedError
from loadtwin.estimation import (
    BASE_COLUMNS,
    ESTIMATORS,
    load_calibration,
    make_estimator,
)
from loadtwin.estimation.synthetic import synthetic_log
from loadtwin.io.logs import Log
from loadtwin.machine import load_machine, parse_machine, reference_text

RATE = 500.0  # [Hz] half the twin's rate keeps the tests quick; the estimators take any rate


@pytest.fixture(scope="module")
def logs():
    lift = dict(motion="lifts", rate=RATE, duration=40.0)
    return {
        "lift0": synthetic_log(payload=0.0, seed=11, **lift),
        "lift1016": synthetic_log(payload=1016.0, seed=12, **lift),
        "excite0": synthetic_log(payload=0.0, seed=13, rate=RATE, duration=60.0),
        "test": synthetic_log(payload=392.0, seed=14, **lift),
    }


CASES = {
    "interpolation": ({}, ("lift0", "lift1016"), (0.0, 1016.0)),
    "static": ({}, ("lift1016",), (1016.0,)),
    "dynamic": ({}, ("excite0",), (0.0,)),
    "dynamic-options": (
        {
            "damping": "ls",
            "friction": "full",
            "latency": "machine",
            "payload_point": "estimate",
            "median": True,
            "accel_gate": 1.0,
        },
        ("excite0",),
        (0.0,),
    ),
    "dynamic-seal": (
        {
            "damping": "ls",
            "friction": "full_seal",
            "eta": [0.9, 1.1],
            "latency": "identify",
            "filter_order": 6,
        },
        ("excite0",),
        (0.0,),
    ),
}


def _make(case: str):
    method = case.split("-")[0]
    settings, _, _ = CASES[case]
    return make_estimator(method, "reference", **settings)


def _cal(case, logs):
    _, names, payloads = CASES[case]
    return [logs[n] for n in names], list(payloads)


def _same(a: pd.DataFrame, b: pd.DataFrame, rtol: float = 0.0) -> None:
    assert list(a.columns) == list(b.columns)
    for c in a.columns:
        x, y = a[c].to_numpy(float), b[c].to_numpy(float)
        assert np.array_equal(np.isnan(x), np.isnan(y)), c
        f = np.isfinite(x)
        np.testing.assert_allclose(y[f], x[f], rtol=rtol, atol=0, err_msg=c)


def test_every_method_has_a_case():
    assert {c.split("-")[0] for c in CASES} == set(ESTIMATORS)


@pytest.mark.parametrize("case", sorted(CASES))
def test_contract(case, logs, tmp_path):
    est = _make(case)
    params = est.get_params()
    # settings only in __init__; unusable before calibration
    assert not est.is_calibrated
    with pytest.raises(NotCalibratedError):
        est.estimate(logs["test"])
    with pytest.raises(NotCalibratedError):
        est.update({"t": 0.0})
    with pytest.raises(NotCalibratedError):
        est.save(tmp_path / "x.json")
    cal_logs, payloads = _cal(case, logs)
    assert est.calibrate(cal_logs, payloads) is est
    assert est.get_params() == params  # calibrate does not touch the settings
    learned = [n for n in type(est).learned_names]
    assert learned and all(n.endswith("_") and hasattr(est, n) for n in learned)
    out = est.estimate(logs["test"])
    assert list(out.columns[: len(BASE_COLUMNS)]) == list(BASE_COLUMNS)
    assert len(out) == len(logs["test"].df)
    assert out["valid"].dtype == bool and out["valid"].any()

    # calibrating twice gives the same result
    again = _make(case).calibrate(cal_logs, payloads)
    _same(out, again.estimate(logs["test"]))
    est.calibrate(cal_logs, payloads)
    _same(out, est.estimate(logs["test"]))

    # save + load (both entry points) give the same estimates
    path = est.save(tmp_path / "cal.json")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # atomic: no temp left
    doc = json.loads(path.read_text())
    assert doc["method"] == est.method and doc["machine"] == est.machine.identity
    assert doc["schema_version"] == 1
    for loaded in (load_calibration(path, "reference"), type(est).load(path, "reference")):
        _same(out, loaded.estimate(logs["test"]))

    # streaming equals batch to 1e-9 relative
    rows = logs["test"].df.to_dict("records")
    stream = pd.DataFrame([est.update(r) for r in rows])
    _same(out, stream, rtol=1e-9)
    # reset restarts the stream from scratch
    est.reset()
    again_rows = pd.DataFrame([est.update(r) for r in rows[:50]])
    _same(stream.iloc[:50].reset_index(drop=True), again_rows)


@pytest.mark.parametrize("case", sorted(CASES))
def test_truth_columns_change_nothing(case, logs):
    est = _make(case).calibrate(*_cal(case, logs))
    full = logs["test"]
    sensors = Log(
        df=full.df.loc[:, [c for c in full.df.columns if not c.startswith("true_")]],
        metadata=full.metadata,
    )
    _same(est.estimate(full), est.estimate(sensors))
    # calibration logs without truth: the same calibration
    cal_logs, payloads = _cal(case, logs)
    stripped = [
        Log(df=lg.df.loc[:, [c for c in lg.df.columns if not c.startswith("true_")]])
        for lg in cal_logs
    ]
    other = _make(case).calibrate(stripped, payloads)
    _same(est.estimate(full), other.estimate(full))
    # corrupt the truth: still the same
    df = full.df.copy()
    for c in df.columns:
        if c.startswith("true_"):
            df[c] = -1.0e6
    _same(est.estimate(full), est.estimate(Log(df=df)))


@pytest.mark.parametrize("case", ["interpolation", "dynamic"])
def test_calibration_file_refusals(case, logs, tmp_path):
    est = _make(case).calibrate(*_cal(case, logs))
    path = est.save(tmp_path / "cal.json")
    other = parse_machine(
        reference_text().replace('name = "reference"', 'name = "other"'), source="other.toml"
    )
    with pytest.raises(CalibrationFileError, match="hash"):
        load_calibration(path, other)
    doc = json.loads(path.read_text())
    doc["schema_version"] = 99
    newer = tmp_path / "newer.json"
    newer.write_text(json.dumps(doc))
    with pytest.raises(CalibrationFileError, match="newer"):
        load_calibration(newer, "reference")
    doc["schema_version"] = 1
    doc["settings"]["no_such_setting"] = 1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(CalibrationFileError, match="settings"):
        load_calibration(bad, "reference")
    del doc["settings"]["no_such_setting"]
    cls = type(est)
    required = [n for n in cls.learned_names if n not in cls.learned_defaults]
    del doc["learned"][required[-1]]
    bad.write_text(json.dumps(doc))
    with pytest.raises(CalibrationFileError, match="learned"):
        load_calibration(bad, "reference")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(CalibrationFileError, match="not JSON"):
        load_calibration(tmp_path / "junk.json", "reference")
    with pytest.raises(CalibrationFileError, match="format"):
        (tmp_path / "other.json").write_text(json.dumps({"format": "x"}))
        load_calibration(tmp_path / "other.json", "reference")
    if case == "dynamic":
        with pytest.raises(CalibrationFileError, match="dynamic"):
            ESTIMATORS["static"].load(path, "reference")


def test_calibration_file_is_strict_json(logs, tmp_path):
    est = _make("dynamic").calibrate(*_cal("dynamic", logs))
    text = est.save(tmp_path / "c.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))


def test_update_ignores_truth_and_flags_time_going_back(logs):
    est = _make("dynamic").calibrate(*_cal("dynamic", logs))
    rows = logs["test"].df.to_dict("records")[:200]
    a = [est.update(r) for r in rows]
    est.reset()
    b = [est.update({k: v for k, v in r.items() if not k.startswith("true_")}) for r in rows]
    _same(pd.DataFrame(a), pd.DataFrame(b))
    back = dict(rows[-1])
    back["t"] = rows[10]["t"]
    r = est.update(back)
    assert r["valid"] is False and math.isnan(r["payload_mass"])
    nxt = dict(rows[-1])
    nxt["t"] = rows[-1]["t"] + 1.0 / RATE
    assert "payload_mass" in est.update(nxt)


def test_machine_identity_in_calibration(logs, tmp_path):
    m = load_machine("reference")
    est = _make("static").calibrate(*_cal("static", logs))
    doc = json.loads(est.save(tmp_path / "s.json").read_text())
    assert doc["machine"] == {"name": m.name, "hash": m.hash}


def test_base_classes_are_abstract() -> None:
    """A method that forgets a step of the template is refused at construction, not later."""
    from loadtwin.estimation.base import PayloadEstimator
    from loadtwin.estimation.lifts import LiftEstimator

    for base in (PayloadEstimator, LiftEstimator):
        with pytest.raises(TypeError, match="abstract"):
            base("reference")


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_log_without_the_optional_channels_is_named(case, logs, tmp_path):
    """``optional_channels()`` lists what the configuration reads when a log has it; a log
    without some of it is estimated all the same, and calibrate and estimate warn with the
    log and the missing channels named. The dynamic method reads the IMU's three by default,
    the lift methods nothing."""
    from loadtwin.errors import MissingChannelsWarning

    est = _make(case)
    opt = est.optional_channels()
    assert opt == (("acc_x", "acc_z", "roll") if case.startswith("dynamic") else ())
    cal, payloads = _cal(case, logs)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MissingChannelsWarning)  # the whole logs: no warning
        est.calibrate(cal, payloads)
        full = est.estimate(logs["test"])
    if not opt:
        return
    cut = tmp_path / "cut.parquet"
    logs["test"].df.drop(columns=["acc_z"]).to_parquet(cut)
    with pytest.warns(MissingChannelsWarning, match=r"cut\.parquet: no channel acc_z: "):
        out = est.estimate(str(cut))
    assert np.isfinite(out["payload_mass"]).any()
    _same(full, est.estimate(logs["test"]))  # nothing of the estimator changed
    frames = [x.df.drop(columns=["acc_z", "roll"]) for x in cal]
    with pytest.warns(MissingChannelsWarning, match=r"log: no channel acc_z, roll: "):
        make_estimator(case.split("-")[0], "reference", **CASES[case][0]).calibrate(
            frames, payloads
        )
