"""``loadtwin study SPEC.toml``: a study over machines, builds, payloads, slopes, … on Dask.

Runs every cell of the spec (a file, or a built-in name: ``--list``) on a dask ``LocalCluster``
on 127.0.0.1 (one worker process per core; ``--workers N``) or on a running scheduler
(``--scheduler tcp://HOST:PORT``), into ``--out DIR`` (default ``study-NAME``): the tidy table
``table.parquet``, ``summary.md``/``summary.csv`` and ``plots/``. Cells already in ``DIR`` (same
inputs, same code) are not run again: a killed study resumes. ``--scaling`` measures the
engine's throughput with 1 worker and with ``--workers`` (default 2), each from an empty cache.
``LOADTWIN_STUDY_MAX_CELLS=N`` runs only the spec's first N cells (a quick look; the README's
commands are run by a test that way).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

MAX_CELLS_ENV = "LOADTWIN_STUDY_MAX_CELLS"


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "study",
        help="Monte-Carlo studies over machines, builds, payloads and slopes on Dask",
        description="Run a study spec (TOML) on dask.distributed: a cached, resumable table "
        "of cells, a summary and plots.",
    )
    p.add_argument("spec", nargs="?", metavar="SPEC", help="spec file, or a built-in name")
    p.add_argument("--list", action="store_true", help="list the built-in specs")
    p.add_argument("--out", metavar="DIR", help="output directory (default study-NAME)")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="local worker processes")
    p.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", help="a running dask scheduler instead"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--scaling",
        action="store_true",
        help="throughput with 1 worker and with --workers (default 2), empty caches",
    )
    p.add_argument("--json", action="store_true", help="print the run's figures as JSON")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from loadtwin.studies.study import builtin_specs, load_spec, run_study
    from loadtwin.studies.study.engine import scaling
    from loadtwin.studies.study.summary import write_summary

    if args.list:
        for name in builtin_specs():
            spec, _ = load_spec(name)
            print(f"{name:16s} {spec.kind:8s} {spec.description}")
        return 0
    if args.spec is None:
        print("loadtwin study: give a SPEC (file or built-in name; --list)", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print("loadtwin study: --workers must be at least 1", file=sys.stderr)
        return 2
    if args.scheduler is not None and not args.scheduler.startswith(("tcp://", "tls://")):
        print("loadtwin study: --scheduler takes tcp://HOST:PORT", file=sys.stderr)
        return 2
    spec, _ = load_spec(args.spec)
    if args.scaling:
        fig = scaling(spec, workers=args.workers or 2, progress=not args.no_progress)
        if args.json:
            print(json.dumps(fig))
        else:
            for r in fig["runs"]:
                print(
                    f"{r['workers']} worker(s): {r['cells']} cells in {r['wall_s']:.1f} s "
                    f"({r['throughput']:.2f} cells/s; cluster start {r['startup_s']:.1f} s)"
                )
            print(f"speed-up: {fig['speedup']:.2f}x with {fig['runs'][-1]['workers']} workers")
        return 0
    out = Path(args.out or f"study-{spec.name}")
    limit = os.environ.get(MAX_CELLS_ENV)
    max_cells = None
    if limit:
        if not limit.isdigit() or int(limit) < 1:
            print(f"loadtwin study: {MAX_CELLS_ENV} must be a positive integer", file=sys.stderr)
            return 2
        max_cells = int(limit)
        print(f"only the first {max_cells} cells ({MAX_CELLS_ENV})", file=sys.stderr)
    try:
        res = run_study(
            spec,
            out,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=not args.no_progress,
            max_cells=max_cells,
        )
        md = write_summary(spec, res.table, out, header=f"Run: `loadtwin study {args.spec}`.\n")
    except OSError as exc:  # a full disk, a read-only directory: the cells written stay
        where = exc.filename or out
        print(f"loadtwin study: cannot write {where}: {exc.strerror or exc}", file=sys.stderr)
        print("  the cells already written are kept; run again to resume", file=sys.stderr)
        return 1
    where = args.scheduler or f"local cluster of {res.workers} worker(s)"
    summary = {
        "cells": len(res.table),
        "computed": res.computed,
        "cached": res.cached,
        "failed": res.failed,
        "lost": res.lost,
        "wall_s": res.wall_s,
        "workers": res.workers,
        "table": str(out / "table.parquet"),
        "summary": str(md),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"study {spec.name}: {len(res.table)} cells: {res.computed} computed, "
            f"{res.cached} from the cache, {res.failed} with an error, {res.lost} lost"
            + (f" ({where}, {res.wall_s:.1f} s)" if res.computed or res.failed else "")
        )
        for e in res.errors[:10]:
            print(f"  failed: {e}")
        print(f"table: {out / 'table.parquet'}; summary: {md}")
    return 1 if res.lost else 0
