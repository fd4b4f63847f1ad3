"""``loadtwin bench``: the smoke run exercises every section end to end (CLI, fresh batch
processes, twin logs, calibration file, UDP service) and the JSON is complete: keys and types,
never speeds. Plus the README section writer and the goal bookkeeping."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from loadtwin.cli import main
from loadtwin.studies.bench.estimators import CONFIGS
from loadtwin.studies.bench.report import markdown, update_section
from loadtwin.studies.bench.runner import SECTIONS, _goal

NUM = (int, float)
METHODS = set(CONFIGS)


def _num(x: Any) -> bool:
    return isinstance(x, NUM) and not isinstance(x, bool) and math.isfinite(float(x))


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path, str]:
    d = tmp_path_factory.mktemp("bench")
    readme = d / "README.md"
    readme.write_text("# project\n\nthe lead's text\n", encoding="utf-8")
    out = d / "bench.json"
    code = main(
        [
            "bench",
            "--smoke",
            "--json",
            str(out),
            "--readme",
            str(readme),
            "--cache",
            str(d / "cache"),
        ]
    )
    assert code == 0
    return json.loads(out.read_text(encoding="utf-8")), readme, readme.read_text("utf-8")


@pytest.mark.slow
def test_smoke_json_is_complete(smoke: tuple[dict[str, Any], Path, str]) -> None:
    doc, _, _ = smoke
    assert doc["errors"] == {}
    assert doc["schema"] == "loadtwin-bench/1"
    assert doc["quick"] is True and doc["size"] == "smoke"
    # headline figures
    for k in (
        "twin_rtf",
        "stream_us_per_sample",
        "stream_baseline_us_per_sample",
        "latency_p50_ms",
        "latency_p99_ms",
        "cpu_share",
        "peak_rss_mb_max",
    ):
        assert _num(doc[k]), k
    for k in ("batch_samples_per_s", "peak_rss_mb"):
        assert set(doc[k]) == METHODS, k
        assert all(_num(v) and v > 0 for v in doc[k].values()), k
    assert set(doc["accuracy"]) == METHODS
    for name, a in doc["accuracy"].items():
        assert set(a) == {"E_percent", "E_mvrms_percent"}
        assert all(_num(v) for v in a.values()), name
    # the machine it ran on
    m = doc["machine"]
    for k in ("cpu", "os", "python", "numpy", "scipy", "pandas", "loadtwin"):
        assert isinstance(m[k], str) and m[k], k
    assert isinstance(m["cores"], int) and m["cores"] >= 1
    assert _num(m["ram_gb"])
    assert isinstance(m["load_average"], list) and len(m["load_average"]) == 3
    # baselines and ratios, same run
    b, r = doc["baselines"], doc["ratios"]
    assert b["twin_rtf"] == 1.0 and _num(b["stream_baseline_us_per_sample"])
    assert set(b["batch_stream_samples_per_s"]) == METHODS and set(b["log_mb"]) == METHODS
    assert _num(b["latency_transport_p99_ms"]) and _num(b["cpu_share_transport"])
    assert "dynamic" in b["accuracy_reference"]
    for k in (
        "twin_rtf_vs_real_time",
        "stream_speedup_vs_baseline",
        "latency_p99_vs_transport",
        "cpu_share_vs_transport",
    ):
        assert _num(r[k]), k
    assert set(r["batch_vs_stream"]) == METHODS and set(r["peak_rss_over_log"]) == METHODS
    # goals: measured, or marked not applicable at this size (the 1-hour ones)
    g = doc["goals"]
    startup = {"startup_help", "startup_version", "startup_machine_check"}
    assert set(g) == {
        "twin_rtf",
        "batch_dynamic",
        "stream",
        "latency_p99",
        "capacity",
        "peak_rss",
        *startup,
    }
    for k in ("twin_rtf", "stream", "latency_p99", *startup):
        assert isinstance(g[k]["met"], bool), k
    assert g["batch_dynamic"]["met"] is None and g["peak_rss"]["met"] is None
    assert g["capacity"]["met"] is None  # the smoke ladder's one low rate says nothing of 3 kHz
    # wall time of every section
    wt = doc["wall_time_s"]
    assert set(wt) == {*SECTIONS, "total"} and all(_num(v) for v in wt.values())
    # section details
    s = doc["sections"]
    assert set(s) == set(SECTIONS) - {"setup"}
    for name, per in s["batch"]["per_method"].items():
        assert per["samples"] == doc["settings"]["batch_samples"], name
        assert per["peak_rss_mb"] >= per["rss_before_estimate_mb"] > 0
        assert 0.0 < per["valid_fraction"] <= 1.0
    agree = s["stream"]["baseline_agreement"]
    assert agree["valid_mismatch"] == 0 and agree["status_mismatch"] == 0
    for q in ("payload_mass", "payload_mvrms", "min_margin", "allowable_static_kg"):
        assert agree[q]["nan_mismatch"] == 0 and agree[q]["max_rel_diff"] <= 1e-9, q
        assert agree[q]["compared"] > 0, q
    assert s["latency"]["received"] > 0 and s["latency"]["baseline_stats"]["received"] > 0
    assert s["twin"]["mujoco_step_us"] > 0
    # capacity: the real serve and the transport-only baseline each ran the ladder, with the
    # serve counters read back (every datagram accounted for) and the results' ages
    ca = s["capacity"]
    for steps in (ca["steps"], ca["baseline_steps"]):
        assert steps, ca
        for st in steps:
            assert st["received"] + st["kernel_drops"] == st["sent"], st
            assert st["results"] + st["shed"] <= st["received"], st
            assert st["results"] > 0 and _num(st["age_p99_ms"]) and st["age_p99_ms"] >= 0, st
            assert isinstance(st["holds"], bool)
    su = s["startup"]
    assert su["baseline_s"] > 0 and len(su["baseline_runs_s"]) == su["runs"] >= 1
    assert set(su["commands"]) == {"help", "version", "machine_check"}
    for k, c in su["commands"].items():
        assert c["median_s"] > 0 and len(c["runs_s"]) == su["runs"], k
        assert c["ratio_vs_baseline"] == pytest.approx(c["median_s"] / su["baseline_s"]), k
        assert doc["startup_s"][k] == c["median_s"], k


@pytest.mark.slow
def test_smoke_readme_section(smoke: tuple[dict[str, Any], Path, str]) -> None:
    doc, readme, text = smoke
    assert text.startswith("# project\n\nthe lead's text\n")
    assert text.count("<!-- bench:start -->") == 1 and text.rstrip().endswith("<!-- bench:end -->")
    body = text.split("<!-- bench:start -->")[1]
    assert "| measure | result | baseline (same run) | ratio | goal |" in body
    assert doc["machine"]["cpu"] in body
    assert "`dynamic`" in body and "Wall time" in body
    # the start-up rows, with their same-run baseline and goal
    for cmd, goal in (("--help", "0.5 s"), ("--version", "0.5 s"), ("machine check", "1 s")):
        row = next(ln for ln in body.splitlines() if f"start-up `loadtwin {cmd}" in ln)
        assert "`python -c pass`" in row and goal in row, row
    # --from-json re-renders the same table without measuring
    assert (
        main(["bench", "--from-json", str(readme.with_name("bench.json")), "--readme", str(readme)])
        == 0
    )
    assert readme.read_text("utf-8") == text


def test_update_section_touches_only_the_markers(tmp_path: Path) -> None:
    p = tmp_path / "R.md"
    p.write_text("head\n<!-- bench:start -->\nold\n<!-- bench:end -->\ntail\n", encoding="utf-8")
    update_section(p, "new table\n")
    assert (
        p.read_text("utf-8") == "head\n<!-- bench:start -->\nnew table\n<!-- bench:end -->\ntail\n"
    )
    q = tmp_path / "S.md"
    q.write_text("no markers", encoding="utf-8")
    update_section(q, "T")
    assert q.read_text("utf-8") == "no markers\n\n<!-- bench:start -->\nT\n<!-- bench:end -->\n"


def test_goals_and_markdown_without_sections() -> None:
    assert _goal("twin_rtf", 25.0)["met"] is False
    assert _goal("twin_rtf", 25.0)["ratio_to_goal"] == pytest.approx(0.5)
    assert _goal("stream", 10.0)["met"] is True
    assert _goal("peak_rss", None)["met"] is None
    text = markdown({"machine": {}, "sections": {}, "goals": {}})
    assert text.startswith("## Performance")


def test_startup_section_produces_its_rows() -> None:
    """The start-up section alone (one run each: ``python -c pass`` and three commands)."""
    from loadtwin.studies.bench.report import summary_rows
    from loadtwin.studies.bench.runner import run_bench

    doc = run_bench("smoke", sections=["startup"], log=lambda _: None)
    assert doc["errors"] == {} and set(doc["sections"]) == {"startup"}
    rows = [r for r in summary_rows(doc) if r[0].startswith("start-up")]
    assert [r[0].split("`")[1] for r in rows] == [
        "loadtwin --help",
        "loadtwin --version",
        "loadtwin machine check reference.toml",
    ]
    for r in rows:
        assert float(r[1]) > 0 and r[2].startswith("`python -c pass`") and r[4], r
    assert isinstance(doc["goals"]["startup_machine_check"]["met"], bool)


def test_compare_flags_an_accuracy_loss() -> None:
    from loadtwin.studies.bench.report import compare_docs, comparison_markdown

    old = {
        "created": "a",
        "size": "quick",
        "twin_rtf": 40.0,
        "batch_samples_per_s": {"x": 2e6},
        "accuracy": {"dynamic": {"E_percent": 10.0, "E_mvrms_percent": 3.0}},
    }
    new = {
        "created": "b",
        "size": "quick",
        "twin_rtf": 44.0,
        "batch_samples_per_s": {"x": 3e6},
        "accuracy": {"dynamic": {"E_percent": 10.0, "E_mvrms_percent": 3.2}},
    }
    c = compare_docs(old, new)
    assert c["accuracy_worse"] == ["dynamic"]
    assert c["figures"]["twin_rtf"]["ratio"] == pytest.approx(1.1)
    assert c["batch"]["x"]["ratio"] == pytest.approx(1.5)
    assert "**Accuracy got worse**" in comparison_markdown(c)
    assert compare_docs(new, new)["accuracy_worse"] == []


@pytest.mark.slow
def test_markdown_explains_every_missed_goal(smoke: tuple[dict[str, Any], Path, str]) -> None:
    """Whichever goals a run misses, the README section explains each from the run's own
    breakdown (a missed `dynamic` batch goal once raised KeyError here)."""
    import copy

    doc = copy.deepcopy(smoke[0])
    for g in doc["goals"].values():
        g["met"] = False
        g.setdefault("miss", "missed")
    text = markdown(doc)
    for needle in ("**Twin", "**Batch `dynamic`", "**Peak memory", "**Streaming"):
        assert needle in text
    # the streaming breakdown names each part, the dynamic stability measure too, and the
    # parts add up to the whole (each difference is clamped at 0: a noisy part reads 0)
    b = doc["sections"]["stream"]["breakdown_us"]
    assert "the dynamic stability measure (`DynamicStream`" in text
    parts = ("estimator_update", "stability_evaluate_one", "dynamic_stability", "pipeline_rest")
    assert all(b[k] >= 0.0 for k in parts)
    assert sum(b[k] for k in parts) >= doc["sections"]["stream"]["us_per_sample"] - 1e-9
