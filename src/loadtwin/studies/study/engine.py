"""Running a study on dask.distributed: cells cached by the hash of their inputs and the code.

:func:`run_study` expands the spec into cells, skips every cell whose result is already in
``OUT/cells/`` (its key: :func:`cell_key`, over the kind, the inputs, the machine file's
content and :func:`code_hash`), and submits the rest, with their dependencies (``OUT/needs/``),
to a dask cluster: a ``LocalCluster`` on 127.0.0.1 (one single-threaded worker process per
core, or ``workers``) or the scheduler at ``scheduler`` (``tcp://HOST:PORT``). Each result is
written as it arrives, atomically (temporary file + rename), so that a study killed at any
moment keeps every finished cell, and the next run computes only the missing ones.

Output: ``OUT/table.parquet`` (one row per cell: every input, every metric, ``error``,
``wall_s`` [s] of the cell on its worker, ``key``), ``OUT/summary.md`` and ``OUT/summary.csv``
(:mod:`loadtwin.studies.study.summary`), ``OUT/plots/*.png``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from distributed import Client, Future, LocalCluster, as_completed
from tqdm import tqdm

import loadtwin
from loadtwin.errors import StudyError
from loadtwin.files import write_bytes_atomic
from loadtwin.machine import BUILTIN as BUILTIN_MACHINES
from loadtwin.machine import load_machine
from loadtwin.studies.study.cells import KINDS, Resources, execute_cell, execute_need
from loadtwin.studies.study.spec import StudySpec, spec_cells
from loadtwin.twin.scenario import BUILTIN as BUILTIN_SCENARIOS
from loadtwin.twin.scenario import load_scenario
from loadtwin.twin.variants import twin_machine

_CODE_HASH: str | None = None


ORCHESTRATION = (
    "cli.py",
    "commands/",
    "studies/study/__init__.py",
    "studies/study/docs.py",
    "studies/study/engine.py",
    "studies/study/spec.py",
    "studies/study/specs/",
    "studies/study/summary.py",
)
"""Package files left out of :func:`code_hash`: they choose, schedule, store and summarize
cells (whose inputs are in the key) but compute no result; editing them keeps the cache."""


def code_hash() -> str:
    """SHA-256 (16 hex) over the package's sources and data files (``*.py``, ``*.toml``,
    ``*.dbc``) except :data:`ORCHESTRATION`: a changed estimator, twin, built-in machine or
    kind of cell never reuses a cached cell."""
    global _CODE_HASH
    if _CODE_HASH is None:
        root = Path(loadtwin.__file__).parent
        h = hashlib.sha256()
        files = [p for ext in ("py", "toml", "dbc") for p in root.rglob(f"*.{ext}")]
        for p in sorted(files):
            rel = p.relative_to(root).as_posix()
            if rel.startswith(ORCHESTRATION):
                continue
            h.update(rel.encode())
            h.update(p.read_bytes())
        _CODE_HASH = h.hexdigest()[:16]
    return _CODE_HASH


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:20]


def cell_key(kind: str, inputs: dict[str, Any], machine_hash: str, code: str) -> str:
    """The cache key of a cell (or of a dependency: ``kind`` ``"need:payload"``)."""
    return _digest({"kind": kind, "inputs": inputs, "machine": machine_hash, "code": code})


def _file(name: str, builtin: Any, base: Path | None) -> str | Path:
    """A built-in name as is; a relative file name from the spec's directory."""
    if name in builtin:
        return name
    p = Path(name)
    return p if p.is_absolute() or base is None else base / p


def load_resources(
    spec: StudySpec, cells: list[dict[str, Any]]
) -> tuple[list[Resources], list[str]]:
    """Per cell, what the client loads for it (:class:`Resources`: machine files read here,
    not on the workers) and the hash of their content (part of the cache key).

    Raises:
        MachineFileError, ScenarioFileError: naming the file.
    """
    machines: dict[tuple[str, str], Any] = {}
    mh: dict[tuple[str, str], str] = {}  # the whole file's content, the twin's section included
    scenarios: dict[str, Any] = {}
    out, hashes = [], []
    for c in cells:
        m = (c["machine"], c.get("twin", "fitted"))  # the machine file on the chosen twin
        if m not in machines:
            machines[m] = twin_machine(
                load_machine(_file(m[0], BUILTIN_MACHINES, spec.base_dir)), m[1]
            )
            mh[m] = _digest(machines[m].to_dict())
        sc, sh = None, ""
        if spec.kind == "twin":
            name = c["scenario"]
            if name not in scenarios:
                obj = load_scenario(_file(name, BUILTIN_SCENARIOS, spec.base_dir))
                scenarios[name] = (obj, _digest(obj.model_dump(mode="json")))
            sc, sh = scenarios[name]
        out.append(Resources(machines[m], sc))
        hashes.append(mh[m] + sh)
    return out, hashes


@dataclass
class StudyResult:
    """What :func:`run_study` did: the ``table``, how many cells it ``computed`` now, found
    ``cached``, ``failed`` (a result that is an error raised on purpose by loadtwin, such as a
    diverged run: cached like any result), ``lost`` (an exception on the worker or a lost
    worker: not cached, run again next time), its ``wall_s`` [s] (from the first submission to
    the last result, the cluster's start excluded: ``startup_s`` [s]), and the ``workers``."""

    table: pd.DataFrame
    out: Path
    computed: int = 0
    cached: int = 0
    failed: int = 0
    lost: int = 0
    wall_s: float = 0.0
    startup_s: float = 0.0
    workers: int = 0
    errors: list[str] = field(default_factory=list)

    @property
    def throughput(self) -> float:
        """Computed cells per second of wall time [1/s]."""
        return self.computed / self.wall_s if self.wall_s > 0 else float("nan")


@contextmanager
def study_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[Client]:
    """A dask client: to ``scheduler`` (``tcp://HOST:PORT``) or to a new ``LocalCluster`` on
    127.0.0.1 with ``workers`` single-threaded worker processes (default: one per core)."""
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="30s")
        except (OSError, TimeoutError) as exc:
            raise StudyError(f"cannot reach the dask scheduler at {scheduler}: {exc}") from None
        with client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    try:
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # its HTTP server starts anyway: loopback, any port
            silence_logs=logging.ERROR,
        )
    except RuntimeError as exc:  # "Nanny failed to start"
        raise StudyError(
            f"the local dask workers did not start ({exc}); they are new Python processes that "
            "import the main script: a script that calls loadtwin must guard its call with "
            "`if __name__ == '__main__':`"
        ) from None
    with cluster, Client(cluster) as c:
        yield c


def _warm(c: Client) -> int:
    """Import the library on every worker (outside the timed part); → the number of workers."""

    def imp() -> bool:
        import loadtwin.studies.study.cells  # noqa: F401  (a worker's first import)

        return True

    c.wait_for_workers(1, timeout=60)
    return len(c.run(imp))


def run_study(
    spec: StudySpec,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    on_result: Callable[[int, int], None] | None = None,
    max_cells: int | None = None,
) -> StudyResult:
    """Run ``spec`` into the directory ``out`` (module docstring); cached cells are not rerun.

    Args:
        workers: Worker processes of the local cluster (default one per core).
        scheduler: Address of a running dask scheduler instead of a local cluster.
        progress: A progress bar on stderr.
        on_result: Called with (finished, total) after each new result (tests use it).
        max_cells: Only the spec's first cells (a quick look at a long study).
    """
    out = Path(out)
    (out / "cells").mkdir(parents=True, exist_ok=True)
    (out / "needs").mkdir(exist_ok=True)
    kind = KINDS[spec.kind]
    cells = spec_cells(spec)[:max_cells]
    code = code_hash()
    resources, rhash = load_resources(spec, cells)
    keys = [cell_key(spec.kind, c, h, code) for c, h in zip(cells, rhash, strict=True)]
    results: dict[str, dict[str, Any]] = {}
    for k in keys:
        p = out / "cells" / f"{k}.json"
        if p.exists():
            try:
                results[k] = json.loads(p.read_text())
            except (OSError, ValueError):  # unreadable: compute again
                p.unlink(missing_ok=True)
    res = StudyResult(table=pd.DataFrame(), out=out, cached=len(results))
    todo, seen = [], set()
    for k, c, r, h in zip(keys, cells, resources, rhash, strict=True):
        if k not in results and k not in seen:
            seen.add(k)
            todo.append((k, c, r, h))
    if todo:
        t_start = time.perf_counter()
        with study_client(workers, scheduler) as client:
            res.workers = _warm(client)
            res.startup_s = time.perf_counter() - t_start
            t0 = time.perf_counter()
            _compute(
                client,
                spec.kind,
                kind.need,
                todo,
                code,
                out,
                results,
                res,
                progress,
                on_result,
            )
            res.wall_s = time.perf_counter() - t0
    res.table = _table(spec, cells, keys, results)
    res.table.to_parquet(out / "table.parquet", index=False)
    return res


def _compute(
    client: Client,
    kind_name: str,
    need_of: Callable[[dict[str, Any]], dict[str, Any] | None],
    todo: list[tuple[str, dict[str, Any], Resources, str]],
    code: str,
    out: Path,
    results: dict[str, dict[str, Any]],
    res: StudyResult,
    progress: bool,
    on_result: Callable[[int, int], None] | None,
) -> None:
    need_futs: dict[str, Future[bytes]] = {}
    need_vals: dict[str, bytes] = {}
    futs: list[Future[Any]] = []
    what: dict[Any, tuple[str, str]] = {}  # future key → ("cell" | "need", cache key)
    for k, c, r, h in todo:
        ni = need_of(c)
        arg: Any = None
        if ni is not None:
            nk = cell_key(f"need:{kind_name}", ni, h, code)
            np_ = out / "needs" / f"{nk}.bin"
            if nk in need_vals:
                arg = need_vals[nk]
            elif nk in need_futs:
                arg = need_futs[nk]
            elif np_.exists():
                arg = need_vals[nk] = np_.read_bytes()
            else:
                f = client.submit(execute_need, kind_name, ni, r, key=f"need-{nk}", pure=False)
                need_futs[nk] = arg = f
                what[f.key] = ("need", nk)
                futs.append(f)
        fc: Future[dict[str, Any]] = client.submit(
            execute_cell, kind_name, c, arg, r, key=f"cell-{k}", pure=False
        )
        what[fc.key] = ("cell", k)
        futs.append(fc)
    total = len(todo) + res.cached
    bar = tqdm(total=total, initial=res.cached, unit="cell", disable=not progress, file=sys.stderr)
    try:
        for f in as_completed(futs):
            role, key = what[f.key]
            if f.status != "finished":
                exc = f.exception()
                if role == "cell":
                    res.lost += 1
                    res.errors.append(f"{key}: {type(exc).__name__}: {exc}")
                    results[key] = {"error": f"{type(exc).__name__}: {exc}", "wall_s": None}
                    bar.update(1)
                continue
            value = f.result()
            if role == "need":
                write_bytes_atomic(out / "needs" / f"{key}.bin", value)
                continue
            if "error" in value:
                res.failed += 1
                res.errors.append(f"{key}: {value['error']}")
            results[key] = value
            write_bytes_atomic(
                out / "cells" / f"{key}.json", json.dumps(value, allow_nan=True).encode()
            )
            res.computed += 1
            bar.update(1)
            if on_result is not None:
                on_result(res.computed + res.cached, total)
    finally:
        bar.close()


def _table(
    spec: StudySpec,
    cells: list[dict[str, Any]],
    keys: list[str],
    results: dict[str, dict[str, Any]],
) -> pd.DataFrame:
    metrics = list(KINDS[spec.kind].metrics)
    rows = []
    for c, k in zip(cells, keys, strict=True):
        r = results.get(k, {})
        m = r.get("metrics") or {}
        rows.append(
            {
                **c,
                **{name: m.get(name) for name in metrics},
                "error": r.get("error"),
                "wall_s": r.get("wall_s"),
                "key": k,
            }
        )
    df = pd.DataFrame(rows)
    for name in metrics:  # numbers with None → float columns with NaN
        vals = [v for v in df[name] if v is not None]
        if vals and all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            df[name] = df[name].astype(float)
    return df


SCALING_GOAL = 1.8
"""Issue 19: 2 workers give at least this throughput ratio over 1 worker."""


def scaling(spec: StudySpec, workers: int = 2, progress: bool = False) -> dict[str, Any]:
    """Throughput of ``spec`` with 1 worker and with ``workers``, each from an empty cache
    (computed cells per second of wall time from the first submission to the last result;
    the cluster's start and the workers' first import are timed apart) → figures."""
    runs = []
    for n in (1, workers):
        d = Path(tempfile.mkdtemp(prefix="loadtwin-scaling-"))
        try:
            r = run_study(spec, d, workers=n, progress=progress)
        finally:
            shutil.rmtree(d, ignore_errors=True)
        if r.lost or r.failed:
            raise RuntimeError(f"scaling with {n} worker(s): cells failed: {r.errors[:3]}")
        runs.append(
            {
                "workers": r.workers,
                "cells": r.computed,
                "wall_s": r.wall_s,
                "startup_s": r.startup_s,
                "throughput": r.throughput,
                "cell_cpu_s_mean": float(r.table["wall_s"].mean()),
            }
        )
    return {
        "spec": spec.name,
        "cells": len(spec_cells(spec)),
        "runs": runs,
        "speedup": runs[1]["throughput"] / runs[0]["throughput"]
        if runs[0]["throughput"] > 0
        else float("nan"),
        "goal": SCALING_GOAL,
        "cores": os.cpu_count(),
    }
