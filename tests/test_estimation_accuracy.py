"""Quick variant of the must-show accuracy table (issue 14): the default ``dynamic``
calibration (calibration-carry empty and with 2/3 of rated) on work cycles never calibrated on,
on both built-in machines. The full table (3 builds × 0 … rated × both machines) is generated
into docs/estimators.md by ``python -m loadtwin.studies.estimator_report --accuracy``."""

from __future__ import annotations

from pathlib import Path

import pytest

from loadtwin.studies.estimator_report import accuracy_rows, format_accuracy


@pytest.mark.parametrize(
    ("machine", "payloads"), [("reference", (0.0, 1500.0)), ("compact", (0.0, 500.0))]
)
def test_default_calibration_on_work_cycles_quick(machine: str, payloads: tuple[float, ...]):
    """Build 1 at 0 kg and at the rated payload (the calibration's known load is 2/3 of it: the
    rated payload is extrapolated, the hardest row), on the default (fitted) twin. The goal is
    1 % of rated for the 10 s moving mean the operator reads, on average; the single 1 kHz
    estimate is measured in the docs' table, not asserted."""
    rows = accuracy_rows(machine, builds=(1,), payloads=payloads)
    text = format_accuracy(rows)
    assert f"{machine}: mean over builds and payloads" in text
    # the generated table in the docs holds these very rows (same seeds): it is not stale
    doc = (Path(__file__).resolve().parents[1] / "docs/estimators.md").read_text("utf-8")
    table = doc.split("<!-- accuracy:begin", 1)[1].split("<!-- accuracy:end -->", 1)[0]
    for line in text.splitlines():
        if line.startswith(f"| {machine} |"):
            assert line in table, f"docs/estimators.md is stale (regenerate it):\n{line}"
    # the goal: 1 % of the rated payload on average over the machine's cycles (here the two
    # computed); a single row may exceed it: the docs' full table names the worst row (its
    # summary line, "Worst row of M̂_MvMean"), bounded here at 2 %
    assert sum(r["fs_mvmean_percent"] for r in rows) / len(rows) <= 1.0, rows
    for r in rows:
        assert r["verdict"] != "refused"
        assert r["fs_mvmean_percent"] <= 2.0, r
        assert r["valid"] >= 0.95, r
        assert r["in_2sigma"] >= 0.9, r  # σ honest: the coverage counts
        assert r["coverage"] == r["valid"]


@pytest.mark.parametrize("tag", ["accuracy", "accuracy-stress", "accuracy-tyres"])
def test_every_generated_accuracy_table_is_there(tag: str) -> None:
    """Each of the three generated tables of docs/estimators.md holds its rows: 3 builds × 4
    payloads × both machines, and a summary line per machine (one was once left empty)."""
    doc = (Path(__file__).resolve().parents[1] / "docs/estimators.md").read_text("utf-8")
    block = doc.split(f"<!-- {tag}:begin", 1)[1].split(f"<!-- {tag}:end -->", 1)[0]
    rows = [ln for ln in block.splitlines() if ln.startswith(("| reference |", "| compact |"))]
    assert len(rows) == 2 * 3 * 4, block
    for machine in ("reference", "compact"):
        assert f"{machine}: mean over builds and payloads" in block
