"""Start-up of the command line: wall time of a fresh ``loadtwin`` process, against Python's own.

Each command runs as a new process (``python -m loadtwin.cli ARGS``, what the console script
runs), with the repeats of the commands and of the baseline ``python -c pass`` interleaved, so
both see the same machine load. Reported: the median wall time of each [s], the ratio to the
baseline's median, and what the command adds to a bare interpreter (median minus baseline).
The file ``machine check`` validates is the built-in reference machine file.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from loadtwin.studies.bench.config import Size

REFERENCE_FILE = Path(__file__).resolve().parents[2] / "machine" / "reference.toml"
"""The machine file ``machine check`` reads (the package's reference machine)."""

COMMANDS: dict[str, tuple[str, ...]] = {
    "help": ("--help",),
    "version": ("--version",),
    "machine_check": ("machine", "check", str(REFERENCE_FILE)),
}
"""Row key → ``loadtwin`` arguments."""


def _wall(cmd: list[str], timeout: float) -> float:
    """Wall time of one process run [s]; a failing command raises (its stderr's last line)."""
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or [""]
        raise RuntimeError(f"{' '.join(cmd)}: exit {p.returncode}: {tail[0]}")
    return dt


def bench_startup(size: Size, timeout: float = 120.0) -> dict[str, Any]:
    """The start-up section (module docstring): ``size.startup_runs`` runs of each command."""
    runs = max(1, size.startup_runs)
    base_cmd = [sys.executable, "-c", "pass"]
    cmds = {k: [sys.executable, "-m", "loadtwin.cli", *a] for k, a in COMMANDS.items()}
    times: dict[str, list[float]] = {"baseline": [], **{k: [] for k in cmds}}
    for _ in range(runs):
        times["baseline"].append(_wall(base_cmd, timeout))
        for k, c in cmds.items():
            times[k].append(_wall(c, timeout))
    base = statistics.median(times["baseline"])
    out: dict[str, Any] = {
        "runs": runs,
        "baseline": "python -c pass (fresh interpreter, same run, interleaved)",
        "baseline_s": base,
        "baseline_runs_s": times["baseline"],
        "commands": {},
    }
    for k, args in COMMANDS.items():
        med = statistics.median(times[k])
        out["commands"][k] = {
            "argv": [
                "loadtwin",
                *(a if a != str(REFERENCE_FILE) else "reference.toml" for a in args),
            ],
            "median_s": med,
            "runs_s": times[k],
            "ratio_vs_baseline": med / base if base > 0 else None,
            "added_s": med - base,
        }
    return out
