"""Reproductions of the two papers' experiments on the twin (``loadtwin reproduce``).

* :mod:`~loadtwin.studies.reproduce.tuerlinckx2025` — Tuerlinckx et al. 2025: Fig. 10-12, Table 2
  (dynamic estimator with and without the damping model), and where the remaining error comes
  from.
* :mod:`~loadtwin.studies.reproduce.yung2016` — Yung et al. 2016: Table 1 and Fig. 4 (the proposed
  static method against linear interpolation), on the realistic twin and without its
  dissipative effects.
* :mod:`~loadtwin.studies.reproduce.crossover` — the three methods on each other's data.
* :mod:`~loadtwin.studies.reproduce.docs` — ``docs/results.md`` from those results.

Twin logs come from :class:`~loadtwin.studies.reproduce.data.LogCache` (generated once, cached
on disk).
"""

from __future__ import annotations

import sys
from pathlib import Path

from loadtwin.studies.reproduce import crossover, tuerlinckx2025, yung2016
from loadtwin.studies.reproduce.common import Result, Settings
from loadtwin.studies.reproduce.data import LogCache, Run
from loadtwin.studies.reproduce.docs import write_results
from loadtwin.studies.reproduce.fit import comparison_table, fit_record_table, twin_values


def papers_result(rt: Result, ry: Result, settings: Settings) -> Result:
    """``papers``: the twin beside both papers' figures (Table F1) and the frozen fit (F0),
    from one run's ``tuerlinckx2025`` and ``yung2016`` results."""
    res = Result("papers", settings)
    vals = twin_values(rt, ry)
    res.tables += [fit_record_table(), comparison_table(vals, settings.twin)]
    res.data = {"values": vals}
    return res.finish()


EXPERIMENTS = ("tuerlinckx2025", "yung2016", "crossover")


def run_experiment(
    name: str,
    cache: LogCache,
    settings: Settings,
    out: Path,
    docs: Path | None = None,
    progress: bool = False,
) -> list[Result]:
    """Run one experiment (or ``"all"``), write its outputs to ``out``; with ``docs`` (only
    for ``"all"``) also the results page. Returns the results in order."""

    mods = {"tuerlinckx2025": tuerlinckx2025, "yung2016": yung2016, "crossover": crossover}
    names = list(EXPERIMENTS) if name == "all" else [name]
    if any(n not in mods for n in names):
        raise ValueError(f"unknown experiment {name!r}; choose from {[*EXPERIMENTS, 'all']}")
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for n in names:
        if progress:
            print(
                f"reproduce: {n}{' (quick)' if settings.quick else ''} ...",
                file=sys.stderr,
                flush=True,
            )
        r = mods[n].run(cache, settings, out)
        r.write(out)
        results.append(r)
    if name == "all":
        rp = papers_result(results[0], results[1], settings)
        rp.write(out)
        results.append(rp)
    if docs is not None:
        if name != "all":
            raise ValueError("the results page needs every experiment ('all')")

        write_results(docs, {r.name: r for r in results}, cache)
    return results


__all__ = [
    "EXPERIMENTS",
    "LogCache",
    "Result",
    "Run",
    "Settings",
    "papers_result",
    "run_experiment",
]
