"""Batch throughput [samples/s] and streaming cost [µs/sample] of every payload estimator.

Usage: ``python benchmarks/bench_estimators.py [--batch N] [--stream N] [--json] [NAME ...]``
(names: interpolation, static, dynamic, dynamic+options, dynamic+median). The functions live in
:mod:`loadtwin.estimation.bench` (for ``loadtwin bench``). Goals: dynamic batch ≥ 2 M
samples/s, streaming ≤ 20 µs/sample.
"""

from __future__ import annotations

import argparse
import json
import sys

from loadtwin.estimation.bench import CONFIGS, as_dicts, bench_estimators, format_results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("names", nargs="*", choices=[*CONFIGS, []], metavar="NAME")
    p.add_argument("--batch", type=int, default=1_000_000, help="samples of the batch run")
    p.add_argument("--stream", type=int, default=20_000, help="samples of the streaming run")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    rows = bench_estimators(a.names or None, a.batch, a.stream)
    print(json.dumps(as_dicts(rows)) if a.json else format_results(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
