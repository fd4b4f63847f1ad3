"""Twin logs and calibrated estimators shared by the sections of ``loadtwin bench``.

The logs are the reproductions' twin runs (``loadtwin.studies.reproduce.data``: cached as Parquet,
keyed by machine, scenario, payload, seed, duration and the twin's own source code, so a changed
twin never serves a stale log).

Accuracy cases, one per benchmark configuration of :data:`loadtwin.studies.bench.estimators.CONFIGS`
(the same configurations the batch section times):

* ``dynamic*`` — calibrated on ``calibration`` at 0 kg and 475 kg (the 2025 paper's method with
  its damping fit; the options' LS variants fit over both logs), tested on ``tuerlinckx2025`` at
  475 kg (the paper's Table 2 row).
* ``interpolation`` — curves from Yung et al.'s calibration lift (``yung2016``, the lift phase of
  :attr:`~loadtwin.studies.bench.config.Size.lift_phase`) at 0 and 1016 kg; ``static`` — the
  same lift at 1016 kg; both tested on ``yung2016`` at 392 kg (one of Yung et al.'s payloads).

The ``dynamic`` estimator is also saved as a calibration file and loaded back
(:meth:`Fixtures.calibration_file`): the streaming and latency sections run what
``loadtwin serve --calibration`` runs.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from loadtwin.estimation import load_calibration, make_estimator
from loadtwin.estimation.base import PayloadEstimator
from loadtwin.io.logs import Log
from loadtwin.studies.bench.config import Size
from loadtwin.studies.bench.estimators import CONFIGS
from loadtwin.studies.reproduce.data import LogCache, Run, default_cache_dir

T0 = 2.0
"""Start of the error averages, eq. (16)/(18)'s T0 [s] (after the scenarios' settle phase)."""

CAL_PAYLOAD = 475.0
LIFT_LOW, LIFT_HIGH, LIFT_TEST = 0.0, 1016.0, 392.0


@dataclass(frozen=True)
class Case:
    """One accuracy case: the configuration, its calibration logs and its test log.

    ``calibration`` entries are ``(scenario, payload, phase or None)``; ``test`` is
    ``(scenario, payload)``.
    """

    name: str
    method: str
    settings: dict[str, Any]
    calibration: tuple[tuple[str, float, str | None], ...]
    test: tuple[str, float]

    def describe(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "settings": dict(self.settings),
            "calibration": [
                f"{s} {p:g} kg" + (f" ({ph})" if ph else "") for s, p, ph in self.calibration
            ],
            "test": f"{self.test[0]} {self.test[1]:g} kg",
        }


def cases(size: Size) -> list[Case]:
    """The accuracy cases (module docstring), in :data:`CONFIGS` order."""
    out = []
    for name, (method, settings) in CONFIGS.items():
        if method == "dynamic":
            cal: tuple[tuple[str, float, str | None], ...] = (
                ("calibration", 0.0, None),
                ("calibration", CAL_PAYLOAD, None),
            )
            test = ("tuerlinckx2025", CAL_PAYLOAD)
        elif method == "interpolation":
            ph = size.lift_phase
            cal = (("yung2016", LIFT_LOW, ph), ("yung2016", LIFT_HIGH, ph))
            test = ("yung2016", LIFT_TEST)
        else:
            cal = (("yung2016", LIFT_HIGH, size.lift_phase),)
            test = ("yung2016", LIFT_TEST)
        out.append(Case(name, method, dict(settings), cal, test))
    return out


def phase_slice(lg: Log, phase: str) -> Log:
    """The samples of one scenario phase, from the start of the phase before it (so that the
    estimator's filters have settled when the phase begins)."""
    phases = lg.metadata.get("phases") or []
    names = [p["name"] for p in phases]
    if phase not in names:
        raise ValueError(f"the log has no phase {phase!r} (it has: {', '.join(names)})")
    k = names.index(phase)
    t0 = phases[max(k - 1, 0)]["t_start"]
    t1 = phases[k]["t_end"]
    t = lg.df["t"]
    return Log(
        df=lg.df.loc[(t >= t0) & (t <= t1)].reset_index(drop=True),
        metadata=lg.metadata,
        path=lg.path,
    )


class Fixtures:
    """Lazily built twin logs, calibrated estimators and a calibration file.

    Args:
        size: The benchmark size (log durations, calibration lift).
        cache: Folder of the cached twin logs (default: the reproductions' cache,
            ``$LOADTWIN_CACHE`` or ``~/.cache/loadtwin/reproduce``).
        seed: Seed of every twin run (one machine as built).
        verbose: Report log generation on stderr.
    """

    def __init__(
        self, size: Size, cache: str | Path | None = None, seed: int = 0, verbose: bool = True
    ) -> None:
        self.size = size
        self.seed = int(seed)
        self.verbose = verbose
        self.machine = "reference"
        self._logs: dict[tuple[str, float], Log] = {}
        self._est: dict[str, PayloadEstimator] = {}
        self._tmp: Path | None = None
        root = Path(cache) if cache is not None else default_cache_dir()
        self._cache = LogCache(root=root, verbose=verbose)
        self.log_source = f"loadtwin.studies.reproduce.data.LogCache ({root})"

    # --- logs --------------------------------------------------------------------------------
    def _duration(self, scenario: str) -> float | None:
        s = self.size
        return {
            "calibration": s.cal_duration_s,
            "tuerlinckx2025": s.test_duration_s,
            "yung2016": s.lift_duration_s,
        }.get(scenario)

    def log(self, scenario: str, payload: float) -> Log:
        """The twin log of ``scenario`` with ``payload`` [kg] (loaded from the start)."""
        key = (scenario, float(payload))
        if key in self._logs:
            return self._logs[key]
        dur = self._duration(scenario)
        lg = self._cache.get(
            Run.make(scenario, payload, seed=self.seed, duration=dur, machine=self.machine)
        )
        self._logs[key] = lg
        return lg

    def prefetch(self) -> list[str]:
        """Make sure every log of :func:`cases` exists; return the runs it had to simulate."""
        need: list[tuple[str, float]] = []
        for c in cases(self.size):
            for s, p, _ in c.calibration:
                if (s, p) not in need:
                    need.append((s, p))
            if c.test not in need:
                need.append(c.test)
        before = len(self._cache.generated)
        self._cache.prefetch(
            [
                Run.make(s, p, seed=self.seed, duration=self._duration(s), machine=self.machine)
                for s, p in need
            ]
        )
        for s, p in need:
            self.log(s, p)
        return [d for d, _ in self._cache.generated[before:]]

    # --- estimators --------------------------------------------------------------------------
    def case(self, name: str) -> Case:
        for c in cases(self.size):
            if c.name == name:
                return c
        raise KeyError(name)

    def estimator(self, name: str) -> PayloadEstimator:
        """The calibrated estimator of configuration ``name`` (memoized)."""
        if name not in self._est:
            c = self.case(name)
            est = make_estimator(c.method, self.machine, **c.settings)
            logs = []
            for s, p, ph in c.calibration:
                lg = self.log(s, p)
                logs.append(phase_slice(lg, ph) if ph else lg)
            est.calibrate(logs, [p for _, p, _ in c.calibration])
            self._est[name] = est
        return self._est[name]

    def test_log(self, name: str) -> Log:
        return self.log(*self.case(name).test)

    def calibration_file(self, name: str = "dynamic") -> Path:
        """The estimator of ``name`` written as a calibration file (as ``loadtwin calibrate``
        writes it); load it with :func:`loadtwin.estimation.load_calibration`."""
        if self._tmp is None:
            self._tmp = Path(tempfile.mkdtemp(prefix="loadtwin-bench-"))
        path = self._tmp / f"{name.replace('+', '_')}.json"
        if not path.exists():
            self.estimator(name).save(path)
        return path

    def load(self, name: str = "dynamic") -> PayloadEstimator:
        """A fresh estimator read from :meth:`calibration_file` (a streaming state of its own)."""
        return load_calibration(self.calibration_file(name), self.machine)

    def close(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
