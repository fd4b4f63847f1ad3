"""The dynamic estimator on the MuJoCo twin's logs (realistic defaults): damping compensation
lowers Ē_MvRMS at 475 kg at least threefold (paper: 12.8 % → 2.9 %), and the options beyond the
paper improve on it. The estimators see only the sensor channels; the metrics read the truth."""

from __future__ import annotations

import pytest

from loadtwin.estimation import DynamicEstimator, evaluate, preset_settings


def paper_dynamic(machine="reference", **kw):
    """``dynamic`` with the paper's settings (preset ``tuerlinckx2025``) under ``kw``: these
    tests were written against the paper's configuration, which the defaults no longer are."""
    return DynamicEstimator(machine, **{**preset_settings("dynamic", "tuerlinckx2025"), **kw})


pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def twin_logs():
    sim = pytest.importorskip("loadtwin.twin.simulate")
    cal0 = sim.simulate("calibration", "reference", seed=0)
    cal475 = sim.simulate(
        "calibration", "reference", seed=0, payload=475.0, overrides={"start_loaded": True}
    )
    test = sim.simulate("tuerlinckx2025", "reference", seed=0, payload=475.0)
    return cal0.df, cal475.df, test.df


def _e(est, df):
    return evaluate(est.estimate(df), df["true_payload_mass"].to_numpy())


def test_damping_compensation_threefold_on_twin(twin_logs):
    cal0, cal475, test = twin_logs
    assert (test["true_payload_mass"] == 475.0).all()
    none = _e(paper_dynamic(damping="none").calibrate(cal0), test)
    paper = _e(paper_dynamic(damping="ideal").calibrate([cal0, cal475], [0.0, 475.0]), test)
    assert none["E_mvrms_percent"] >= 3 * paper["E_mvrms_percent"]
    assert paper["E_mvrms_percent"] < 8.0
    best = _e(
        paper_dynamic(damping="ls", friction="full", latency="identify").calibrate(cal0), test
    )
    assert best["E_mvrms_percent"] < paper["E_mvrms_percent"]
    assert best["valid_fraction"] > 0.9


def test_work_cycle_section_structure(tmp_path):
    """The report's work-cycle section on one payload: judged while loaded, full scale 1500 kg,
    never calibrated on a work cycle (the goal itself is measured by the report, not asserted)."""
    pytest.importorskip("loadtwin.twin.simulate")
    from loadtwin.studies import estimator_report as report

    cases = report.work_cycle_cases()
    assert {c.test[1] for c in cases} == {0.0, 500.0, 1000.0, 1500.0}
    assert all(e[0] != "work-cycle" for c in cases for e in c.calibration)
    case = next(c for c in cases if c.label == "paper, 1500 kg")
    src = report.twin_source(0, tmp_path)
    lg = src("work-cycle", 1500.0)
    tr = lg.df["true_payload_mass"].to_numpy()
    assert tr[0] == 0.0 and tr.max() == 1500.0 and tr[-1] == 0.0  # fills and dumps itself
    res = report.run_case(case, src, full_scale=report.WORK_CYCLE_FULL_SCALE)
    assert res["true_payload"] == pytest.approx(1500.0)
    assert 10.0 < res["window_part_s"] < res["loaded_s"]
    for key in ("mvrms", "mvmean"):
        fs = res[f"fs_error_{key}_percent"]
        assert fs == pytest.approx(100 * res[f"abs_error_{key}_kg"] / 1500.0)
        assert 0.0 <= fs <= res[f"max_fs_error_{key}_percent"]
        assert res[f"goal_{key}"] in ("yes", "no")
    text = report.format_report({"work-cycles": [case]}, "twin")
    assert "## 5. Work cycles" in text and "paper, 1500 kg" in text


def test_cached_logs_are_keyed_by_machine_and_code(tmp_path):
    """A cached twin log's name carries a hash of the machine file, the scenario, the
    overrides, the twin's code and the version: another machine or seed never reuses it."""
    from loadtwin.machine import load_machine
    from loadtwin.stability.weighing import write_machine
    from loadtwin.studies import estimator_report as report

    a = report._cache_name("work-cycle", 800.0, 0, "reference", None)
    assert a == report._cache_name("work-cycle", 800.0, 0, "reference", None)
    d = load_machine("reference").to_dict()
    d["chassis"]["mass"] += 1.0
    from loadtwin.machine.machine import Machine

    other = tmp_path / "other.toml"
    write_machine(Machine.from_dict(d), other)
    assert report._cache_name("work-cycle", 800.0, 0, str(other), None) != a
    assert report._cache_name("work-cycle", 800.0, 1, "reference", None) != a
    assert report._cache_name("work-cycle", 800.0, 0, "reference", {"start_loaded": True}) != a


def test_report_refuses_logs_of_two_machines():
    from types import SimpleNamespace

    from loadtwin.studies import estimator_report as report

    def log(meta):  # the check reads the logs' metadata only
        return SimpleNamespace(metadata=meta)

    one, two = log({"machine_as_built_hash": "aaaa"}), log({"machine_as_built_hash": "bbbb"})
    report.same_machine([one, one], ["cal", "test"])
    report.same_machine([one, log({})], ["cal", "synthetic"])
    with pytest.raises(ValueError, match=r"cal \(aaaa\), test \(bbbb\)"):
        report.same_machine([one, two], ["cal", "test"])


def test_work_cycle_within_one_percent_with_the_carry_calibration():
    """The work-cycle goal (full-scale error within 1 % of 1500 kg) on a 1000 kg work cycle the
    estimator was not calibrated on: calibrated on ``calibration-carry`` empty and with 1000 kg
    (seal friction, η identified), the 10 s moving mean while loaded is within 15 kg on average
    (report, seeds 0-2: 5.5 - 6.4 kg at 1000 kg)."""
    from loadtwin.studies import estimator_report as report

    case = next(
        c for c in report.work_cycle_cases() if c.label.startswith("carry") and c.test[1] == 1000.0
    )
    res = report.run_case(case, report.twin_source(0), full_scale=report.WORK_CYCLE_FULL_SCALE)
    assert res["abs_error_mvmean_kg"] < 15.0, res
    assert res["goal_mvmean"] == "yes"
