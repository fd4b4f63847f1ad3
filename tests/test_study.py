"""Studies on dask.distributed (issue 19): the spec, the cache, resume after kill -9, a local
cluster against an explicitly started scheduler, and a payload cell against the accuracy table.

The throughput figure (1 worker against 2) is a benchmark, not a test here: it needs the
machine to itself (``loadtwin study throughput --scaling``; docs/studies.md)."""

from __future__ import annotations

import errno
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from distributed import Client

from loadtwin.cli import main
from loadtwin.errors import MachineFileError, StudySpecError
from loadtwin.estimation.check import rated_payload
from loadtwin.machine import load_machine
from loadtwin.studies.estimator_report import format_accuracy
from loadtwin.studies.study import builtin_specs, engine, load_spec, parse_spec, run_study
from loadtwin.studies.study.cells import PAYLOAD, Resources, execute_cell, execute_need
from loadtwin.studies.study.spec import spec_cells
from loadtwin.studies.study.summary import summarize, write_summary

SMALL = """
name = "small"
kind = "twin"
design = "random"
samples = {n}
seed = 3
[factors]
machine = ["reference", "compact"]
build = {{from = 1, to = 1000}}
payload_kg = {{low = 0.0, high = 400.0}}
slope_roll_deg = [0.0, 5.0]
[settings]
duration_s = {d}
"""

METRICS = ["max_abs_pitch_deg", "max_abs_roll_deg", "p_arm_cap_max_bar", "min_wheel_load_kn"]


def _small(n: int = 6, d: float = 1.5):
    return parse_spec(SMALL.format(n=n, d=d), "small.toml")


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        (
            'name = "x"\nkind = "twin"\n[factors]\nmachin = ["reference"]\n',
            "factors.machin",
            "not a factor",
        ),
        (
            'name = "x"\nkind = "twin"\n[factors]\nbuild = {low = 1.0, high = 2.0}\n',
            "factors.build",
            "random",
        ),
        ('name = "x"\nkind = "twin"\n[factors]\nbuild = []\n', "factors", "empty"),
        (
            'name = "x"\nkind = "twin"\n[factors]\npayload_kg = ["heavy"]\n',
            "factors.payload_kg",
            "number",
        ),
        (
            'name = "x"\nkind = "twin"\n[factors]\nslope_roll_deg = [90.0]\n',
            "factors.slope_roll_deg",
            "outside",
        ),
        ('name = "x"\nkind = "tip"\n[factors]\nground = ["ice"]\n', "factors.ground", "not one of"),
        ('name = "x"\nkind = "twin"\n[factors]\ntwin = ["soft"]\n', "factors.twin", "not one of"),
        ('name = "x"\nkind = "twin"\ndesign = "random"\n', "samples", "number of cells"),
        ('name = "x"\nkind = "lunar"\n', "kind", ""),
        (
            'name = "x"\nkind = "twin"\n[factors]\nbuild = {from = 0, to = 2000000}\n'
            "seed = {from = 0, to = 2000000}\n",
            "factors",
            "cells",
        ),
        (
            'name = "x"\nkind = "twin"\n[settings]\nduration_s = 2.0\n[factors]\nduration_s = [1.0]\n',
            "settings.duration_s",
            "also",
        ),
    ],
)
def test_a_bad_spec_is_refused_naming_the_field(text: str, field: str, words: str) -> None:
    with pytest.raises(StudySpecError) as ei:
        parse_spec(text, "my-study.toml")
    msg = str(ei.value)
    assert "my-study.toml" in msg and f"field '{field}" in msg and words in msg, msg


def test_unreadable_specs_name_the_file(tmp_path: Path) -> None:
    p = tmp_path / "utf16.toml"
    p.write_bytes('name = "x"'.encode("utf-16"))
    with pytest.raises(StudySpecError, match=r"utf16.toml.*UTF-8"):
        load_spec(p)
    with pytest.raises(StudySpecError, match=r"nope.toml.*built-in"):
        load_spec(tmp_path / "nope.toml")


def test_builtin_specs_parse_with_the_sizes_the_docs_say() -> None:
    assert {"throughput", "payload-builds", "tip-builds"} <= set(builtin_specs())
    thr, _ = load_spec("throughput")
    assert len(spec_cells(thr)) >= 200  # issue 19: >= 200 short twin runs
    for name in ("payload-builds", "tip-builds"):
        cells = pd.DataFrame(spec_cells(load_spec(name)[0]))
        assert set(cells.machine) == {"reference", "compact"}
        assert (cells.groupby("machine")["build"].nunique() >= 50).all()  # >= 50 builds each
    # the tyres twin's tip study: both machines, >= 5 builds each (issue 17, item 5), the
    # slope where the contact patches matter
    cells = pd.DataFrame(spec_cells(load_spec("tip-builds-tyres")[0]))
    assert set(cells.twin) == {"tyres"} and set(cells.machine) == {"reference", "compact"}
    assert (cells.groupby("machine")["build"].nunique() >= 5).all()
    assert set(cells.ground) == {"level", "nose-down 10°"}


def test_random_design_is_reproducible_and_inside_its_ranges() -> None:
    a, b = spec_cells(_small(50)), spec_cells(_small(50))
    assert a == b
    pl = np.array([c["payload_kg"] for c in a])
    assert pl.min() >= 0.0 and pl.max() <= 400.0 and np.unique(pl).size == 50
    assert {c["slope_roll_deg"] for c in a} == {0.0, 5.0}
    assert all(c["duration_s"] == 1.5 and c["scenario"] == "hold" for c in a)


def test_local_cluster_runs_caches_and_summarizes(tmp_path: Path) -> None:
    spec = _small(6)
    seen: list[tuple[int, int]] = []
    r1 = run_study(
        spec, tmp_path, workers=2, progress=False, on_result=lambda i, n: seen.append((i, n))
    )
    assert (r1.computed, r1.cached, r1.failed, r1.lost, r1.workers) == (6, 0, 0, 0, 2)
    assert seen[-1] == (6, 6)
    t = pd.read_parquet(tmp_path / "table.parquet")
    assert len(t) == 6 and t["error"].isna().all()
    assert np.isfinite(t[METRICS].to_numpy(float)).all()
    # a rolled ground shows in the twin's response: the cells are not all alike
    rolled = t.slope_roll_deg == 5.0
    assert rolled.any() and (~rolled).any()
    assert t.loc[rolled, "max_abs_roll_deg"].min() > 4.0 > t.loc[~rolled, "max_abs_roll_deg"].max()
    r2 = run_study(spec, tmp_path, workers=2, progress=False)
    assert (r2.computed, r2.cached) == (0, 6)
    pd.testing.assert_frame_equal(r2.table, t)
    # one more sample: the first six are the same cells (same seed), only one is computed
    r3 = run_study(_small(7), tmp_path, workers=1, progress=False)
    assert (r3.computed, r3.cached) == (1, 6)
    md = write_summary(spec, r2.table, tmp_path)
    s = summarize(spec, r2.table)
    row = s[(s.metric == "min_wheel_load_kn") & (s.factor == "all")].iloc[0]
    assert row.n == 6 and row.worst == pytest.approx(t.min_wheel_load_kn.min())
    assert set(s.factor) == {"all", "machine", "slope_roll_deg"}  # not per build
    assert "min_wheel_load_kn" in md.read_text() and (tmp_path / "summary.csv").exists()
    assert list((tmp_path / "plots").glob("*.png"))


WORKER_ARGS = ("--nworkers", "2", "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1")


def test_machine_and_scenario_files_are_read_where_the_spec_is(tmp_path: Path) -> None:
    """A spec names its own files relative to itself; the client reads them (workers get the
    loaded machine, so a cluster's workers need not see the file), and their content is part
    of the cache key: an edited machine file computes again."""
    root = Path(__file__).resolve().parents[1]
    d = tmp_path / "spec"
    d.mkdir()
    shutil.copy(root / "src/loadtwin/machine/compact.toml", d / "mine.toml")
    shutil.copy(root / "src/loadtwin/twin/scenarios/hold.toml", d / "my-hold.toml")
    text = (
        'name = "files"\nkind = "twin"\n[settings]\nmachine = "mine.toml"\n'
        'scenario = "my-hold.toml"\nduration_s = 1.0\n[factors]\nbuild = [1, 2]\n'
    )
    (d / "files.toml").write_text(text)
    spec, _ = load_spec(d / "files.toml")  # run from the test's cwd, not the spec's
    r1 = run_study(spec, tmp_path / "out", workers=1, progress=False)
    assert (r1.computed, r1.lost, r1.failed) == (2, 0, 0), r1.errors
    assert list(r1.table.machine) == ["mine.toml"] * 2
    r2 = run_study(spec, tmp_path / "out", workers=1, progress=False)
    assert (r2.computed, r2.cached) == (0, 2)
    m = (d / "mine.toml").read_text()
    (d / "mine.toml").write_text(m.replace("[loader]", "# edited\n[loader]", 1) + "\n")
    assert m != (d / "mine.toml").read_text()
    r3 = run_study(load_spec(d / "files.toml")[0], tmp_path / "out", workers=1, progress=False)
    assert (r3.computed, r3.cached) == (0, 2)  # a comment is not content
    (d / "mine.toml").write_text(m.replace("rated_payload = 500.0", "rated_payload = 600.0"))
    r4 = run_study(load_spec(d / "files.toml")[0], tmp_path / "out", workers=1, progress=False)
    assert (r4.computed, r4.cached) == (2, 0)  # another machine: computed again
    (d / "mine.toml").write_text(m.replace("[loader]", "[loader]\nbogus = 1", 1))
    with pytest.raises(MachineFileError, match=r"mine\.toml.*bogus"):
        run_study(load_spec(d / "files.toml")[0], tmp_path / "out", workers=1, progress=False)


def test_a_spec_chooses_the_twin(tmp_path: Path) -> None:
    """The ``twin`` factor (default ``fitted``) runs the cells on a named twin: on the
    progressive tyres (``tyres``) the compact machine settles pitched on its own tyres, so its
    attitude and wheel loads differ from the fitted twin's; each twin's cells are cached apart."""
    text = (
        'name = "twins"\nkind = "twin"\n[settings]\nmachine = "compact"\nduration_s = 1.0\n'
        '[factors]\ntwin = ["fitted", "tyres"]\n'
    )
    spec = parse_spec(text, "twins.toml")
    res = run_study(spec, tmp_path / "out", workers=1, progress=False)
    assert (res.computed, res.failed) == (2, 0), res.errors
    t = res.table.set_index("twin")
    assert t.loc["tyres", "max_abs_pitch_deg"] != t.loc["fitted", "max_abs_pitch_deg"]
    assert t.loc["tyres", "min_wheel_load_kn"] != t.loc["fitted", "min_wheel_load_kn"]
    again = run_study(spec, tmp_path / "out", workers=1, progress=False)
    assert (again.computed, again.cached) == (0, 2)


def _dask() -> str:
    return str(Path(sys.executable).parent / "dask")


def _read_address(proc: subprocess.Popen[str], timeout: float = 60.0) -> str:
    assert proc.stderr is not None
    end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < end:
        line = proc.stderr.readline()
        seen.append(line)
        m = re.search(r"Scheduler at:\s+(tcp://127\.0\.0\.1:\d+)", line)
        if m:
            return m.group(1)
    raise AssertionError("no scheduler address in: " + "".join(seen))


def test_an_explicit_scheduler_gives_the_same_table(tmp_path: Path) -> None:
    spec = _small(5)
    local = run_study(spec, tmp_path / "local", workers=2, progress=False)
    sched = subprocess.Popen(
        [_dask(), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    workers = None
    try:
        addr = _read_address(sched)
        workers = subprocess.Popen(
            [_dask(), "worker", addr, *WORKER_ARGS],
            stderr=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            start_new_session=True,
        )
        with Client(addr, timeout="30s") as c:
            c.wait_for_workers(2, timeout=90)
        remote = run_study(spec, tmp_path / "remote", scheduler=addr, progress=False)
    finally:
        for p in (workers, sched):
            if p is not None:
                os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
    assert (remote.computed, remote.workers) == (5, 2)
    cols = [c for c in local.table.columns if c != "wall_s"]  # the cells' times differ
    pd.testing.assert_frame_equal(remote.table[cols], local.table[cols])


def test_a_study_killed_at_random_resumes_with_only_the_missing_cells(tmp_path: Path) -> None:
    spec_path = tmp_path / "small.toml"
    spec_path.write_text(SMALL.format(n=8, d=3.0))
    out = tmp_path / "out"
    cells = out / "cells"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "loadtwin.cli",
            "study",
            str(spec_path),
            "--out",
            str(out),
            *("--workers", "1", "--no-progress"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        end = time.monotonic() + 240
        while time.monotonic() < end and len(list(cells.glob("*.json"))) < 2:
            assert proc.poll() is None, "the study ended before it could be killed"
            time.sleep(0.05)
        # mid-run, at a moment the cells do not choose: up to half a cell later
        time.sleep(float(np.random.default_rng().uniform(0.0, 0.3)))
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the study and its cluster, as kill -9 of the job
        proc.wait()
    done = len(list(cells.glob("*.json")))
    assert 2 <= done < 8
    res = run_study(parse_spec(spec_path.read_text(), spec_path), out, workers=1, progress=False)
    assert (res.cached, res.computed) == (done, 8 - done)
    assert len(res.table) == 8 and res.table["error"].isna().all()
    assert np.isfinite(res.table[METRICS].to_numpy(float)).all()


def test_a_payload_cell_reproduces_the_accuracy_table_row() -> None:
    """The ``payload`` kind is the accuracy table's code with its seeds: its cell for the
    compact machine, build 1, 0 kg is that row of docs/estimators.md, digit for digit."""
    inputs = spec_cells(
        parse_spec(
            'name = "a"\nkind = "payload"\n[settings]\nmachine = "compact"\n'
            "build = 1\npayload_fraction = 0.0\n"
        )
    )[0]
    res = Resources(load_machine("compact"))
    cal = execute_need("payload", PAYLOAD.need(inputs) or {}, res)
    got = execute_cell("payload", inputs, cal, res)
    assert "error" not in got, got
    m = load_machine("compact")
    row = {"machine": m.name, "build": 1, "rated_kg": rated_payload(m), **got["metrics"]}
    line = next(x for x in format_accuracy([row]).splitlines() if x.startswith("| compact |"))
    doc = (Path(__file__).resolve().parents[1] / "docs/estimators.md").read_text("utf-8")
    assert line in doc.split("<!-- accuracy:begin", 1)[1], line


def test_a_full_disk_stops_the_study_naming_the_file_and_keeps_the_cells(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Fault injection: the third cell's write fails with ENOSPC."""
    spec_path = tmp_path / "small.toml"
    spec_path.write_text(SMALL.format(n=4, d=1.0))
    out = tmp_path / "out"
    real = engine.write_bytes_atomic
    writes = []

    def full(path: Path, data: bytes) -> Path:
        writes.append(path)
        if len(writes) == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, data)

    monkeypatch.setattr(engine, "write_bytes_atomic", full)
    argv = ["study", str(spec_path), "--out", str(out), "--workers", "1", "--no-progress"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"cannot write {writes[2]}: No space left on device" in err and "kept" in err
    assert len(list((out / "cells").glob("*.json"))) == 2
    monkeypatch.setattr(engine, "write_bytes_atomic", real)
    assert main(argv) == 0
    assert "2 computed, 2 from the cache" in capsys.readouterr().out


def test_an_unguarded_script_gets_the_reason_not_a_traceback(tmp_path: Path) -> None:
    """Dask starts its workers by spawn, which imports the caller's main script: a script
    that calls loadtwin without ``if __name__ == '__main__':`` is told so, exit code 1."""
    spec_path = tmp_path / "small.toml"
    spec_path.write_text(SMALL.format(n=1, d=1.0))
    script = tmp_path / "unguarded.py"
    argv = ["study", str(spec_path), "--out", str(tmp_path / "out"), "--workers", "1"]
    script.write_text(f"import sys\nfrom loadtwin.cli import main\nsys.exit(main({argv!r}))\n")
    r = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=180, cwd=tmp_path
    )
    assert r.returncode == 1, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("loadtwin study: error: the local dask workers did not start"), last
    assert "if __name__ == '__main__':" in last


def test_the_code_hash_covers_what_computes_a_cell_and_not_the_orchestration() -> None:
    import hashlib

    root = Path(engine.__file__).resolve().parents[2]  # the loadtwin package
    rels = sorted(
        p.relative_to(root).as_posix()
        for ext in ("py", "toml", "dbc")
        for p in root.rglob(f"*.{ext}")
    )
    kept = [r for r in rels if not r.startswith(engine.ORCHESTRATION)]
    assert "studies/study/cells.py" in kept and "twin/hydraulics.py" in kept
    assert "estimation/dynamic.py" in kept and "machine/compact.toml" in kept
    assert "studies/study/engine.py" not in kept and "commands/study.py" not in kept
    h = hashlib.sha256()
    for r in kept:
        h.update(r.encode())
        h.update((root / r).read_bytes())
    assert engine.code_hash() == h.hexdigest()[:16]


def test_the_docs_tables_are_builtin_specs_of_the_same_runs() -> None:
    """``accuracy`` and ``tip-validation`` are the cells of docs/estimators.md's accuracy table
    and docs/stability.md's tip table (same machines, builds, payloads, cases, seeds)."""
    from loadtwin.studies.estimator_report import work_cycle_seed
    from loadtwin.studies.stability_validation import TipCase, tip_cases

    acc = spec_cells(load_spec("accuracy")[0])
    want = set()
    for name in ("reference", "compact"):
        rated = rated_payload(load_machine(name))
        for b in (1, 2, 3):
            for pl in (0.0, rated / 3, 2 * rated / 3, rated):  # accuracy_rows' default grid
                want.add((name, b, round(pl, 6), work_cycle_seed(b, pl, rated)))
    got = set()
    for c in acc:
        rated = rated_payload(load_machine(c["machine"]))
        pl = c["payload_fraction"] * rated
        got.add((c["machine"], c["build"], round(pl, 6), work_cycle_seed(c["build"], pl, rated)))
    assert got == want and len(acc) == 24
    tips = spec_cells(load_spec("tip-validation")[0])
    cases = {TipCase(c["arm_height"], c["ground"], c["rear_ballast"]) for c in tips}
    assert cases == set(tip_cases()) and {c["build"] for c in tips} == {0}
    assert all(c["machine"] == "reference" and c["estimate"] for c in tips)


def test_scaling_measures_one_worker_against_two(capsys: pytest.CaptureFixture[str]) -> None:
    """The benchmark's plumbing on a small spec (the figure itself is measured alone:
    docs/studies.md); its JSON is what docs generation reads with ``--scaling``."""
    from loadtwin.studies.study.engine import scaling

    fig = scaling(_small(4, 1.0), workers=2)
    assert [r["workers"] for r in fig["runs"]] == [1, 2]
    assert all(r["cells"] == 4 and r["wall_s"] > 0 for r in fig["runs"])
    assert fig["speedup"] == pytest.approx(
        fig["runs"][1]["throughput"] / fig["runs"][0]["throughput"]
    )
