"""``loadtwin reproduce``: the papers' orderings on the twin, the results page's structure, the
figures, the log cache and the command line.

The module fixture runs the three ``--quick`` reproductions once on a fresh log cache (cold: the
wall times include simulating the twin logs). Set ``LOADTWIN_TEST_CACHE`` to reuse a cache.
"""

from __future__ import annotations

import os
import struct
import time
from pathlib import Path

import pytest

from loadtwin.cli import main
from loadtwin.errors import MachineFileError
from loadtwin.machine import load_machine
from loadtwin.studies.reproduce import LogCache, Settings, papers_result, run_experiment
from loadtwin.studies.reproduce import docs as rdocs
from loadtwin.studies.reproduce import fit as rfit
from loadtwin.studies.reproduce import tuerlinckx2025 as tu
from loadtwin.studies.reproduce import yung2016 as yu
from loadtwin.studies.reproduce.data import Run
from loadtwin.studies.reproduce.tables import Table, fmt, parse_tables
from loadtwin.twin.variants import FITTED_FACTORS, STRESS_LOSSES, Losses, twin_machine

ROOT = Path(__file__).resolve().parents[1]
RESULTS_MD = ROOT / "docs" / "results.md"


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> dict:
    env = os.environ.get("LOADTWIN_TEST_CACHE")
    cache_dir = Path(env) if env else tmp_path_factory.mktemp("reproduce-cache")
    out = tmp_path_factory.mktemp("reproduce-out")
    cache = LogCache(cache_dir, jobs=2, verbose=False)
    s = Settings(quick=True)
    res, times = {}, {}
    for name in ("tuerlinckx2025", "yung2016", "crossover"):
        t0 = time.perf_counter()
        (r,) = run_experiment(name, cache, s, out)
        times[name] = time.perf_counter() - t0
        res[name] = r
    res["papers"] = papers_result(res["tuerlinckx2025"], res["yung2016"], s)
    return {
        "res": res,
        "out": out,
        "times": times,
        "cache": cache,
        "cache_dir": cache_dir,
        "cold": env is None,
    }


# --- the twin fitted to the papers (issue 17) ------------------------------------------------
def test_fitted_twin_meets_the_fit_targets_within_10_percent(quick: dict) -> None:
    """The frozen fit, re-evaluated on the full-length logs of the fitted twin (the built-in
    machine file as written): each fitted target within 10 % of the paper, and the papers'
    orderings on the same logs (the damping model beats none; Yung's static method beats
    linear interpolation)."""
    v = rfit.evaluate(quick["cache"], Losses(), twin="fitted")
    for tg in rfit.TARGETS:
        if tg.fitted:
            assert abs(v[tg.key] / tg.paper - 1.0) <= rfit.TOLERANCE, (tg.key, v[tg.key])
    assert v["E_comp"] < v["E_none"] and v["Emv_comp"] < v["Emv_none"], v
    assert v["static_max"] < v["interp_max"], v
    # the same machine reached through the stress twin and the frozen factors: the same logs
    assert (
        rfit.fit_runs(FITTED_FACTORS)["cal0"].key()
        == rfit.fit_runs(Losses(), twin="fitted")["cal0"].key()
    )


@pytest.mark.parametrize("name", ["reference", "compact"])
def test_builtin_losses_are_the_stress_twin_times_the_frozen_factors(name: str) -> None:
    m = load_machine(name)
    s = twin_machine(m, STRESS_LOSSES)  # the harsh losses, the file's tyres
    assert FITTED_FACTORS.apply(s).twin == m.twin
    # the harsh twin itself: those losses on the first twin's linear tyres
    assert twin_machine(m, "stress").twin == s.twin.model_copy(
        update={"tyres": m.twin.tyres.model_copy(update={"model": "linear"})}
    )
    assert s.twin.damping.arm_cylinder > 0 and m.twin.damping.arm_cylinder == 0.0
    assert s.hash == m.hash  # the twin's settings are not the machine's identity


def test_stress_twin_needs_its_table(tmp_path: Path) -> None:
    text = (ROOT / "src/loadtwin/machine/reference.toml").read_text(encoding="utf-8")
    head, rest = text.split("\n[twin.stress]\n", 1)
    tail = rest.split("\n[", 1)[1]
    f = tmp_path / "m.toml"
    f.write_text(head + "\n[" + tail, encoding="utf-8")
    m = load_machine(f)
    with pytest.raises(MachineFileError, match=r"twin\.stress") as e:
        twin_machine(m, "stress")
    assert str(f) in str(e.value)
    with pytest.raises(ValueError, match="fitted"):
        twin_machine(m, "harsh")


def test_papers_table_lists_every_figure_with_its_factor(quick: dict) -> None:
    t = quick["res"]["papers"].table("F1")
    assert len(t.rows) == sum(tg.fitted for tg in rfit.TARGETS) + len(rfit.PREDICTIONS)
    for row in t.rows:
        assert row[4] == pytest.approx(row[3] / row[2]), row[0]
        assert row[5] in ("yes", "**no**")


# --- the papers' orderings -----------------------------------------------------------------
def test_damping_model_beats_none_at_every_payload(quick: dict) -> None:
    met = quick["res"]["tuerlinckx2025"].data["metrics"]
    for m in tu.PAYLOADS:
        c, n = met["compensated"][f"{m:g}"], met["none"][f"{m:g}"]
        if m > 0:
            assert c["E_percent"] < n["E_percent"], m
            assert c["E_mvrms_percent"] < n["E_mvrms_percent"], m
        else:
            assert c["E_percent"] is None and n["E_percent"] is None
            assert c["abs_error_kg"] < n["abs_error_kg"]
            assert c["abs_error_mvrms_kg"] < n["abs_error_mvrms_kg"]


def test_damping_model_beats_none_in_sample(quick: dict) -> None:
    ins = quick["res"]["tuerlinckx2025"].data["insample"]
    assert ins["compensated"]["E_percent"] < ins["none"]["E_percent"]
    assert ins["compensated"]["E_mvrms_percent"] < ins["none"]["E_mvrms_percent"]


def test_moving_rms_beats_the_instantaneous_estimate(quick: dict) -> None:
    met = quick["res"]["tuerlinckx2025"].data["metrics"]["compensated"]
    for m in tu.PAYLOADS[1:]:
        assert met[f"{m:g}"]["E_mvrms_percent"] < met[f"{m:g}"]["E_percent"]


@pytest.mark.parametrize("variant", [k for k, _, _ in yu.VARIANTS])
def test_yung_beats_interpolation_on_max_full_scale_error(quick: dict, variant: str) -> None:
    sm = quick["res"]["yung2016"].data["summary"][variant]
    assert sm["static"]["missing"] == 0 and sm["interpolation"]["missing"] == 0
    assert sm["static"]["max"] < sm["interpolation"]["max"]


def test_twin_without_dissipation_reproduces_yungs_figures(quick: dict) -> None:
    """Without the speed-dependent forces, the paper's 5 % / 10 % picture."""
    sm = quick["res"]["yung2016"].data["summary"]["no_dissipation"]
    assert sm["static"]["max"] < 5.0
    assert sm["interpolation"]["max"] > 7.0
    # interpolation's error is at the maximum bucket angle, not at the calibration's mid angle
    assert sm["interpolation"]["max_angle"] > 2 * sm["interpolation"]["mid_angle"]


def test_dissipation_explains_the_realistic_twins_yung_errors(quick: dict) -> None:
    sm = quick["res"]["yung2016"].data["summary"]
    for meth in ("static", "interpolation"):
        real, nod, nodis = (sm[k][meth] for k in ("realistic", "no_damping", "no_dissipation"))
        # the fitted twin has no viscous C_HC: without it nothing changes; without the
        # friction and line losses too, the low-speed lifts read better
        assert real["max"] >= nod["max"] > nodis["max"]
        assert real["low_speed"] > nodis["low_speed"]


def test_breakdown_names_the_remaining_error(quick: dict) -> None:
    d = quick["res"]["tuerlinckx2025"].data
    bd = d["breakdown"]
    real = d["metrics"]["compensated"]["475"]["E_percent"]
    both = bd["without line losses and sensor timing"]["compensated"]["E_percent"]
    assert both < real
    assert bd["without sensor rates and latencies"]["compensated"]["E_percent"] < real
    # the identified C_HC is a lumped coefficient: above the twin's true one (0 as fitted),
    # and the line losses inflate it
    true = d["chc"]["twin_true"]["arm"]
    assert d["chc"]["identified"]["arm"] > true
    assert bd["without line losses"]["chc_arm"] < d["chc"]["identified"]["arm"]


def test_crossover_dynamic_with_damping_model_is_robust_to_lift_speed(quick: dict) -> None:
    sm = quick["res"]["crossover"].data["yung_summary"]
    assert sm["dynamic_comp"]["missing"] == 0
    assert sm["dynamic_comp"]["max"] < min(sm["static"]["max"], sm["interpolation"]["max"])
    assert sm["dynamic_comp"]["max"] < sm["dynamic_none"]["max"]


# --- docs/results.md -------------------------------------------------------------------------
def test_printed_tables_are_what_the_page_embeds(quick: dict, tmp_path: Path) -> None:
    page = rdocs.write_results(tmp_path / "results.md", quick["res"], quick["cache"])
    text = page.read_text(encoding="utf-8")
    for r in quick["res"].values():
        for t in r.tables:
            assert t.markdown() in text, t.id
    assert (tmp_path / "img" / "reproduce_yung2016_fig4.png").exists()


def test_results_page_has_the_quick_runs_structure(quick: dict, tmp_path: Path) -> None:
    """docs/results.md (full runs) and a fresh quick run: same tables, columns and rows."""
    assert RESULTS_MD.exists(), "run: loadtwin reproduce all --out DIR --docs docs/results.md"
    page = rdocs.write_results(tmp_path / "results.md", quick["res"], quick["cache"])
    fresh = parse_tables(page.read_text(encoding="utf-8"))
    committed = parse_tables(RESULTS_MD.read_text(encoding="utf-8"))
    assert [t.id for t in fresh] == [t.id for t in committed]
    labels = {t.id: t.labels for r in quick["res"].values() for t in r.tables}
    for a, b in zip(fresh, committed, strict=True):
        assert a.title == b.title, a.id
        assert a.headers == b.headers, a.id
        assert len(a.rows) == len(b.rows), a.id
        k = labels[a.id]
        assert [row[:k] for row in a.rows] == [row[:k] for row in b.rows], a.id
    # the page was made from full runs and has the orderings table and every figure
    text = RESULTS_MD.read_text(encoding="utf-8")
    assert "full runs" in text
    for name in (
        "tuerlinckx2025_fig10",
        "tuerlinckx2025_fig11",
        "tuerlinckx2025_fig12",
        "yung2016_fig4",
    ):
        assert f"img/reproduce_{name}.png" in text
        assert (RESULTS_MD.parent / "img" / f"reproduce_{name}.png").exists()


def test_results_page_is_of_the_current_machine_and_twin() -> None:
    """The page's header names the hashes it was made with: the nominal machine file's and
    the twin's sources' (the log cache's key). A change to either (a scenario, the twin's
    code, the machine file) makes the page stale until it is regenerated."""
    from loadtwin import __version__
    from loadtwin.studies.reproduce.data import twin_code_hash

    head = RESULTS_MD.read_text(encoding="utf-8").split("\n\n", 2)[1]
    regen = "regenerate: loadtwin reproduce all --out DIR --docs docs/results.md"
    assert f"machine `reference` hash `{load_machine('reference').hash}`" in head, regen
    assert f"twin sources `{twin_code_hash()}`" in head, regen
    assert f"(loadtwin {__version__}," in head, regen


def test_results_page_states_every_ordering_holds() -> None:
    text = RESULTS_MD.read_text(encoding="utf-8")
    block = text.split("## The papers' orderings on the twin", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in block.splitlines() if ln.startswith("| ") and "---" not in ln][1:]
    assert len(rows) == len(tu.PAYLOADS) + len(yu.VARIANTS)
    assert all("| yes |" in r for r in rows), rows


# --- figures -------------------------------------------------------------------------------
def _png_size(p: Path) -> tuple[int, int]:
    head = p.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", p
    return struct.unpack(">II", head[16:24])


@pytest.mark.parametrize(
    "name",
    ["tuerlinckx2025_fig10", "tuerlinckx2025_fig11", "tuerlinckx2025_fig12", "yung2016_fig4"],
)
def test_figures_are_readable_pngs(quick: dict, name: str) -> None:
    p = quick["out"] / f"{name}.png"
    w, h = _png_size(p)
    assert w >= 900 and h >= 500
    assert p.stat().st_size > 30_000  # not an empty canvas


def test_outputs_written(quick: dict) -> None:
    out = quick["out"]
    for name in ("tuerlinckx2025", "yung2016", "crossover"):
        assert (out / f"{name}_tables.md").read_text(encoding="utf-8") == quick["res"][
            name
        ].markdown()
        assert (out / f"{name}_results.json").stat().st_size > 100


# --- the cache -------------------------------------------------------------------------------
def test_cache_key_names_what_decides_the_log() -> None:
    base = Run.make("tuerlinckx2025", 475.0, seed=0)
    same = Run.make("tuerlinckx2025", 475, seed=0)
    assert base.key() == same.key() and base.filename() == same.filename()
    others = [
        Run.make("tuerlinckx2025", 200.0),
        Run.make("tuerlinckx2025", 475.0, seed=1),
        Run.make("calibration", 475.0),
        Run.make("tuerlinckx2025", 475.0, duration=30.0),
        Run.make("tuerlinckx2025", 475.0, effects_off=["damping"]),
        Run.make("tuerlinckx2025", 475.0, overrides={"slope_pitch": 0.05}),
    ]
    keys = {r.key() for r in others}
    assert len(keys) == len(others) and base.key() not in keys
    assert base.filename().startswith("tuerlinckx2025_475kg_s0_")


def test_cache_is_reused(quick: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    import loadtwin.studies.reproduce.data as data

    def boom(*a: object, **k: object) -> None:
        raise AssertionError("the log should have come from the cache")

    monkeypatch.setattr(data, "_simulate_to", boom)
    cache = LogCache(quick["cache_dir"], jobs=1, verbose=False)
    s = Settings(quick=True)
    assert cache.missing(tu.all_runs(s) + yu.all_runs(s)) == []
    lg = cache.get(tu.test_run(s, 475.0))
    assert lg.metadata["reproduce_key"] == tu.test_run(s, 475.0).key()
    assert float(lg.df["true_payload_mass"].median()) == pytest.approx(475.0)


# --- pieces ----------------------------------------------------------------------------------
def test_table_markdown_round_trip() -> None:
    t = Table(
        "Z9", "A title", [("payload [kg]", ".0f"), ("source", ""), ("E [%]", ".2f")], labels=2
    )
    t.add(100.0, "paper", 19.56)
    t.add(0.0, "twin", None)
    t.add(0.0, "paper", float("inf"))
    (p,) = parse_tables(t.markdown())
    assert p.id == "Z9" and p.title == "A title"
    assert p.headers == ["payload [kg]", "source", "E [%]"]
    assert p.rows == [["100", "paper", "19.56"], ["0", "twin", "—"], ["0", "paper", "∞"]]
    assert fmt(-3.25, ".1f") == "−3.2" or fmt(-3.25, ".1f") == "−3.3"
    assert t.value("E [%]", "100", "paper") == 19.56


def test_condition_slice_starts_before_the_calibration_lift(quick: dict) -> None:
    cache = quick["cache"]
    lg = cache.get(yu.yung_run(Settings(quick=True), 1016.0))
    a, b = yu.lift_window(lg, yu.CAL_CONDITION)
    sl = yu.condition_slice(lg, yu.CAL_CONDITION)
    t = sl.df["t"].to_numpy()
    assert t[0] == pytest.approx(a - yu.CAL_LEAD_S, abs=2e-3)
    assert t[-1] >= b  # the last lift: to the end of the log, past the lift
    assert len(sl.df) < len(lg.df)


# --- command line ----------------------------------------------------------------------------
def test_cli_prints_the_tables(
    quick: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "reproduce",
            "yung2016",
            "--quick",
            "--out",
            str(tmp_path),
            "--cache",
            str(quick["cache_dir"]),
            "--quiet",
            "--jobs",
            "1",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert out.strip() == quick["res"]["yung2016"].markdown().strip()
    assert (tmp_path / "yung2016_fig4.png").exists()


def test_cli_docs_needs_all(tmp_path: Path) -> None:
    code = main(
        [
            "reproduce",
            "yung2016",
            "--quick",
            "--out",
            str(tmp_path),
            "--docs",
            str(tmp_path / "r.md"),
            "--quiet",
        ]
    )
    assert code == 2


@pytest.mark.parametrize(
    "extra", [["--machine", "compact"], ["--seed", "3"], ["--twin", "stress"], ["--quick"]]
)
def test_cli_fit_refuses_what_it_would_ignore(
    tmp_path: Path, extra: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    """``reproduce fit`` is defined on the reference machine, seed 0, full-length logs: an
    option that would change that is refused, naming it, before any twin run."""
    code = main(["reproduce", "fit", "--out", str(tmp_path), "--quiet", *extra])
    assert code == 2
    assert extra[0] in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
