"""``loadtwin reproduce EXPERIMENT --out DIR``: the papers' experiments on the twin.

Experiments: ``tuerlinckx2025`` (Fig. 10-12, Table 2), ``yung2016`` (Table 1, Fig. 4),
``crossover`` (the three methods on each other's data), ``all`` (the three; ``--docs FILE``
also writes ``docs/results.md`` and its figures). Tables go to stdout as Markdown (exactly what
the docs embed) and to ``DIR/<experiment>_tables.md``; numbers to ``DIR/<experiment>_results.json``;
figures to ``DIR/*.png``. Twin logs are generated once and cached (``--cache``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from loadtwin.commands import add_machine_option
from loadtwin.studies.reproduce import run_experiment
from loadtwin.studies.reproduce.common import Settings
from loadtwin.studies.reproduce.data import LogCache, default_cache_dir
from loadtwin.twin.variants import TWINS

EXPERIMENTS = ("tuerlinckx2025", "yung2016", "crossover", "all", "fit")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser(
        "reproduce",
        help="reproduce the papers' experiments on the twin (figures and tables)",
        description="Run Tuerlinckx et al. 2025 (Fig. 10-12, Table 2) and Yung et al. 2016 "
        "(Table 1, Fig. 4) on the digital twin, and the three estimators on each other's data. "
        "Prints the tables as Markdown; writes figures (PNG), tables and numbers to --out.",
    )
    p.add_argument(
        "experiment",
        choices=EXPERIMENTS,
        metavar="EXPERIMENT",
        help="tuerlinckx2025 | yung2016 | crossover | all | fit (search the twin's loss "
        "factors again; the built-in machines hold the frozen result)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--quick",
        action="store_true",
        help="shorter twin runs (same tables and figures; what the tests run)",
    )
    p.add_argument(
        "--cache",
        default=None,
        metavar="DIR",
        help="twin log cache (default $LOADTWIN_CACHE or ~/.cache/loadtwin/reproduce)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=min(2, os.cpu_count() or 1),
        metavar="N",
        help="simulate missing logs in N processes (default: min(2, CPUs))",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="seed of every twin run (machine as built, sensor noise)",
    )
    add_machine_option(p)
    p.add_argument(
        "--twin",
        choices=TWINS,
        default="fitted",
        help="which twin: fitted (the machine file as written, the default), stress (the "
        "first twin's losses, far harsher than the papers' machines) or tyres (the "
        "progressive [twin.tyres], opt-in: docs/twin.md)",
    )
    p.add_argument(
        "--docs",
        default=None,
        metavar="FILE",
        help="with 'all': write this results page (e.g. docs/results.md) and its "
        "figures into the img/ folder beside it",
    )
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(run=run)


def _fit(cache: LogCache, out: Path, quiet: bool) -> int:
    """``loadtwin reproduce fit``: the search of :mod:`loadtwin.studies.reproduce.fit`."""
    from loadtwin.studies.reproduce import fit as fitmod

    log = None if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    r = fitmod.fit(cache, log=log)
    t = fitmod.search_table(r)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fit_tables.md").write_text(t.markdown() + "\n", encoding="utf-8")
    print(t.markdown())
    fr = fitmod.FITTED_FACTORS
    print(
        f"\nfound: damping ×{r.losses.damping:g}, friction ×{r.losses.friction:g}, line loss "
        f"×{r.losses.line_loss:g} ({len(r.evaluations)} evaluations, {r.seconds:.0f} s); "
        f"frozen in the machine files: damping ×{fr.damping:g}, friction ×{fr.friction:g}, "
        f"line loss ×{fr.line_loss:g}"
    )
    return 0


def run(args: argparse.Namespace) -> int:

    if args.docs and args.experiment != "all":
        print("loadtwin reproduce: --docs needs the experiment 'all'", file=sys.stderr)
        return 2
    if args.experiment == "fit":
        # the fit is defined on the reference machine, seed 0, from the harsh losses, on
        # full-length logs (the Settings defaults): an option that would change that is
        # refused, not ignored
        d = Settings()
        given = [
            f"--{k}"
            for k in ("machine", "seed", "twin", "quick")
            if getattr(args, k) != getattr(d, k)
        ]
        if given:
            print(
                f"loadtwin reproduce fit: {', '.join(given)} not supported (the fit runs on "
                "the reference machine, seed 0, full-length logs, from the harsh losses)",
                file=sys.stderr,
            )
            return 2
    cache = LogCache(
        Path(args.cache) if args.cache else default_cache_dir(),
        jobs=max(1, args.jobs),
        verbose=not args.quiet,
    )
    s = Settings(quick=args.quick, seed=args.seed, machine=args.machine, twin=args.twin)
    out = Path(args.out)
    t0 = time.perf_counter()
    if args.experiment == "fit":
        return _fit(cache, out, args.quiet)
    results = run_experiment(
        args.experiment,
        cache,
        s,
        out,
        docs=Path(args.docs) if args.docs else None,
        progress=not args.quiet,
    )
    for r in results:
        print(r.markdown())
    if not args.quiet:
        for r in results:
            print(f"reproduce {r.name}: {r.seconds:.1f} s", file=sys.stderr)
        print(
            f"reproduce {args.experiment}: {time.perf_counter() - t0:.1f} s wall "
            f"({len(cache.generated)} twin log(s) simulated); outputs in {out}",
            file=sys.stderr,
        )
    return 0
