"""A calibration that checks itself, the zero (tare), and logs with only the channels a method
reads (issue 14 items 3, 4, 7)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from loadtwin.errors import CalibrationError, MissingChannelsWarning
from loadtwin.estimation import make_estimator
from loadtwin.estimation.check import check_logs, rated_payload
from loadtwin.io import read_log
from loadtwin.io.logs import Log, write_log

PRESSURES = ("p_arm_cap", "p_arm_rod", "p_imp_cap", "p_imp_rod")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """One tractor (build seed 4): calibration-carry empty and with 500 kg, an empty hold and a
    500 kg hold at rest; and the 500 kg calibration-carry on the harsh twin (``stress``:
    Table 1's C_HC as a physical damper)."""
    from loadtwin.machine import load_machine
    from loadtwin.twin.simulate import simulate
    from loadtwin.twin.variants import twin_machine

    d = tmp_path_factory.mktemp("check")
    out = {}
    for name, sc, pl, seed, dur in (
        ("cal0", "calibration-carry", 0.0, 1, None),
        ("cal500", "calibration-carry", 500.0, 2, None),
        ("hold0", "hold", 0.0, 3, 6.0),
        ("hold500", "hold", 500.0, 5, 6.0),
        ("cal500_stress", "calibration-carry", 500.0, 2, None),
    ):
        ov = {"start_loaded": True} if pl > 0 else None
        p = d / f"{name}.parquet"
        twin = "stress" if name.endswith("_stress") else "fitted"
        simulate(
            sc,
            twin_machine(load_machine("reference"), twin),
            payload=pl,
            seed=seed,
            build_seed=4,
            duration=dur,
            out=p,
            overrides=ov,
            progress=False,
        )
        out[name] = read_log(p)
    out["dir"] = d
    return out


def _reasons(rep):
    return " | ".join(rep.reasons())


def test_a_log_with_no_motion_is_refused(logs):
    rep = check_logs(make_estimator("dynamic"), [logs["hold0"]], None)
    assert rep.refused and "no motion" in _reasons(rep)
    rep = check_logs(make_estimator("static"), [logs["hold500"]], [500.0])
    assert rep.refused and "no motion" in _reasons(rep)


def test_a_wrong_known_payload_is_refused(logs):
    est = make_estimator("dynamic")
    ok = check_logs(est, [logs["cal0"], logs["cal500"]], [0.0, 500.0])
    assert not ok.refused, ok.text()
    bad = check_logs(est, [logs["cal0"], logs["cal500"]], [0.0, 1000.0])
    assert bad.refused and "wrong known payload" in _reasons(bad)
    assert "1000 kg given" in _reasons(bad)


def test_cap_and_rod_swapped_is_refused(logs):
    df = logs["cal0"].df.copy()
    df[["p_arm_cap", "p_arm_rod"]] = df[["p_arm_rod", "p_arm_cap"]].to_numpy()
    rep = check_logs(make_estimator("dynamic"), [Log(df=df)], None)
    assert rep.refused and "cap and rod pressures swapped" in _reasons(rep)


def test_pressures_in_the_wrong_unit_are_refused(logs):
    df = logs["cal0"].df.copy()
    df[list(PRESSURES)] = df[list(PRESSURES)] / 1000.0  # kPa
    rep = check_logs(make_estimator("dynamic"), [Log(df=df)], None)
    assert rep.refused and "kPa" in _reasons(rep)


def test_calibrate_command_refuses_and_writes_nothing(logs, capsys):
    from loadtwin.cli import main

    d = logs["dir"]
    df = logs["cal0"].df.copy()
    df[["p_arm_cap", "p_arm_rod"]] = df[["p_arm_rod", "p_arm_cap"]].to_numpy()
    write_log(df, d / "swapped.parquet", logs["cal0"].metadata)
    out = d / "bad.json"
    rc = main(["calibrate", "dynamic", str(d / "swapped.parquet"), "--out", str(out)])
    assert rc == 1 and not out.exists()
    assert "swapped" in capsys.readouterr().err
    rc = main(["calibrate", "dynamic", str(d / "hold0.parquet"), "--check"])
    assert rc == 1
    text = capsys.readouterr().out
    assert "REFUSED" in text and "no motion" in text and "record" in text


def test_check_calibration_reports_parameters_and_refuses_absurd_values(logs):
    est = make_estimator("dynamic", latency="none", eta="machine").calibrate(
        [logs["cal0"], logs["cal500"]], [0.0, 500.0]
    )
    rep = est.check()
    names = {p.name for p in rep.parameters}
    assert {"pi_d1", "pi_d2", "pi_s1", "pi_s2", "pi_s3", "pi_s4"} <= names
    assert all(p.se is not None and p.se >= 0 for p in rep.parameters)
    assert not rep.refused, rep.text()
    # absurd: a negative implement inertia, η far from 1
    est.pi_ = np.array(est.pi_, dtype=float)
    est.pi_[0] = -(abs(est.pi_[0]) + 3.0 * est.report_["pi_se"][0])  # significantly negative
    est.report_ = {**est.report_, "eta_identified": [0.62, 1.0]}
    bad = est.check()
    assert bad.refused
    text = _reasons(bad)
    assert "implement inertia" in text and "must be positive" in text and "eta_arm" in text


def test_static_boom_cog_outside_the_arm_is_refused(logs):
    """The issue's absurd calibration: ``static`` on calibration-carry (sine excitation and
    steady lifts, with the cylinders' damping the method neglects: the harsh twin's Table 1
    C_HC) puts the boom COG beyond the arm's tip; the check refuses it, naming the COG."""
    est = make_estimator("static").calibrate([logs["cal500_stress"]], [500.0])
    a3 = est.machine.a3
    assert est.r3_ > a3
    rep = est.check()
    assert rep.refused and "outside the arm" in _reasons(rep)
    assert any(p.name == "r3" and p.se is not None for p in rep.parameters)
    est.r3_ = 0.5 * a3  # inside the arm: that finding no longer refuses
    assert not any(f.topic == "boom COG" and f.level == "refused" for f in est.check().findings)


def _hold_error(est, log):
    out = est.estimate(log)
    v = out["valid"].to_numpy(bool)
    m = out["payload_mass"].to_numpy(float)[v]
    tr = log.df["true_payload_mass"].to_numpy(float)[v]
    return float(np.mean(m[len(m) // 2 :] - tr[len(m) // 2 :]))


def _shift(log, dp=1.0e5):
    df = log.df.copy()
    df["p_arm_cap"] = df["p_arm_cap"] + dp
    return Log(df=df, metadata=log.metadata)


def test_zero_restores_the_error_after_a_one_bar_transducer_shift(logs, tmp_path):
    """Must show: after a 1 bar zero shift of one transducer (arm cap), a zero from an empty
    hold restores the error to within 0.5 % of full scale (the rated payload)."""
    est = make_estimator("dynamic", latency="none", eta="machine").calibrate(
        [logs["cal0"], logs["cal500"]], [0.0, 500.0]
    )
    fs = rated_payload(est.machine)
    base = _hold_error(est, logs["hold500"])
    shifted = _hold_error(est, _shift(logs["hold500"]))
    assert abs(shifted - base) > 2.0e-2 * fs  # the shift matters: the test can fail
    rec = est.zero(_shift(logs["hold0"]))
    after = _hold_error(est, _shift(logs["hold500"]))
    assert abs(after) <= 0.5e-2 * fs, (base, shifted, after)  # error against the truth
    assert rec["time"] and abs(rec["payload_before_kg"]) > 0.5e-2 * fs
    # recorded in the calibration file, with its time and size
    path = est.save(tmp_path / "cal.json")
    doc = json.loads(path.read_text())
    assert doc["zeros"][0]["force_offset_change_n"]["arm"] == rec["force_offset_change_n"]["arm"]
    # the zero command: the same, through the file
    from loadtwin.cli import main

    cal0 = tmp_path / "cal0.json"
    est.zeros = []
    est.friction_arm_[5] = 0.0
    est.friction_imp_[5] = 0.0
    est._kp = None
    est.save(cal0)
    write_log(_shift(logs["hold0"]).df, tmp_path / "empty.parquet", logs["hold0"].metadata)
    rc = main(
        [
            "zero",
            str(tmp_path / "empty.parquet"),
            "--calibration",
            str(cal0),
            "--out",
            str(tmp_path / "cal1.json"),
        ]
    )
    assert rc == 0
    doc = json.loads((tmp_path / "cal1.json").read_text())
    assert len(doc["zeros"]) == 1


def test_a_zero_on_a_loaded_bucket_is_refused_as_not_empty(logs):
    est = make_estimator("dynamic", latency="none", eta="machine").calibrate(
        [logs["cal0"], logs["cal500"]], [0.0, 500.0]
    )
    before = list(est.friction_arm_)
    with pytest.raises(CalibrationError, match="not empty"):
        est.zero(logs["hold500"])
    assert est.friction_arm_ == before and est.zeros == []


def test_a_log_with_only_the_channels_a_method_reads_is_accepted(logs, tmp_path):
    for method, known in (("dynamic", [0.0, 500.0]), ("static", [0.0, 500.0])):
        cls = make_estimator(method)
        keep = ["t", *cls.channels()]
        assert "acc_x" not in keep and "gyro_z" not in keep
        paths = []
        for name in ("cal0", "cal500"):
            p = tmp_path / f"{method}-{name}.csv"
            write_log_only = logs[name].df.loc[:, keep]
            write_log_only.to_csv(p, index=False)
            paths.append(p)
        est = make_estimator(method, latency="none")
        opt = est.optional_channels()  # the dynamic method's IMU channels: named, not needed
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            est.calibrate(paths, known)
            out = est.estimate(paths[1])
        named = [str(w.message) for w in seen if issubclass(w.category, MissingChannelsWarning)]
        assert len(named) == (3 if opt else 0), named  # two calibration logs, one estimated
        assert all(f"no channel {', '.join(opt)}: " in m for m in named)
        assert all(w.filename == __file__ for w in seen), [w.filename for w in seen]
        assert out["valid"].any()
        with pytest.raises(Exception, match="missing column"):
            read_log(paths[0])  # a reader that needs every channel still says which is absent
