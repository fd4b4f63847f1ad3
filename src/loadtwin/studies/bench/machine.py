"""What the benchmark ran on: CPU model, cores, RAM, versions and the load at the start."""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path
from typing import Any

import loadtwin


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _ram_gb() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2**20, 1)
    except (OSError, ValueError, IndexError):
        pass
    return None


def _version(mod: str) -> str | None:
    try:
        m = __import__(mod)
    except ImportError:
        return None
    return str(getattr(m, "__version__", None))


def describe_machine() -> dict[str, Any]:
    """The machine and software the benchmark runs on (plain JSON types).

    Keys: ``cpu`` (model name from ``/proc/cpuinfo``), ``cores`` (logical CPUs), ``cores_usable``
    (this process's affinity), ``ram_gb``, ``os``, ``python``, ``numpy``, ``scipy``, ``pandas``,
    ``mujoco``, ``loadtwin``, ``load_average`` (1, 5, 15 min at the start of the run).
    """

    usable: int | None
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "ram_gb": _ram_gb(),
        "os": f"{platform.system()} {platform.release()}",
        "python": f"{platform.python_implementation()} {sys.version.split()[0]}",
        "numpy": _version("numpy"),
        "scipy": _version("scipy"),
        "pandas": _version("pandas"),
        "mujoco": _version("mujoco"),
        "loadtwin": loadtwin.__version__,
        "load_average": load,
    }


def machine_line(m: dict[str, Any]) -> str:
    """One line naming the machine, for tables."""
    load = m.get("load_average")
    la = f", load average {load[0]:g} at start" if load else ""
    return (
        f"{m.get('cpu')}, {m.get('cores')} cores ({m.get('cores_usable')} usable), "
        f"{m.get('ram_gb')} GB RAM, {m.get('os')}; {m.get('python')}, NumPy {m.get('numpy')}, "
        f"SciPy {m.get('scipy')}, pandas {m.get('pandas')}, MuJoCo {m.get('mujoco')}{la}"
    )
