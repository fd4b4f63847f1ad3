"""Quick variant of the must-show accuracy table (issue 14): the default ``dynamic``
calibration (calibration-carry empty and with 2/3 of rated) on work cycles never calibrated on.
The full table (3 builds, 0 … rated) is generated into docs/estimators.md by
``python -m loadtwin.studies.estimator_report --accuracy``."""

from __future__ import annotations

from loadtwin.studies.estimator_report import accuracy_rows, format_accuracy


def test_default_calibration_on_work_cycles_quick():
    rows = accuracy_rows("reference", builds=(1,), payloads=(0.0, 500.0))
    text = format_accuracy(rows)
    assert "reference: mean over builds and payloads" in text
    for r in rows:
        assert r["verdict"] != "refused"
        assert r["fs_mvmean_percent"] <= 1.0, r  # the goal: 1 % of the rated payload
        assert r["valid"] >= 0.95, r
        assert r["in_2sigma"] >= 0.9, r  # σ honest: the coverage counts
        assert r["coverage"] == r["valid"]
