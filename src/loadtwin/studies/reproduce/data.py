"""Twin logs for the reproductions, generated once and cached on disk.

A log is named by a :class:`Run` (scenario, payload, seed, duration, scenario overrides, twin
effects). Its cache key hashes everything that decides the log's content:

* the nominal machine's hash (the twin perturbs it with the seed: machine + seed fix the machine
  as built) and its ``[twin]`` settings (outside the machine's hash, but they decide the log),
* the scenario *as resolved* (the built-in TOML with the overrides applied, so that an edited
  scenario file is a new key), the payload, the seed, the duration and the effects,
* the package version and a hash of the twin's own source files (``loadtwin/twin/*.py``), so that
  a changed twin never serves stale logs although the version number did not move.

Files are Parquet, ``<scenario>_<payload>kg_s<seed>_<key>.parquet`` in the cache folder
(``--cache``, else ``$LOADTWIN_CACHE``, else ``~/.cache/loadtwin/reproduce``), written atomically
by :func:`loadtwin.io.write_log`. Only the columns the reproductions read are kept (sensors and
the few ``true_*`` channels used for truth and figures): half the disk of a full log.

Missing logs can be generated in parallel (:meth:`LogCache.prefetch`, ``jobs`` processes, one
simulation each); the twin is single-threaded.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import loadtwin.twin as tw
from loadtwin import __version__
from loadtwin.io.logs import Log, read_log, write_log
from loadtwin.io.schema import REQUIRED_COLUMNS
from loadtwin.machine import Machine, load_machine
from loadtwin.twin import Effects, load_scenario, simulate
from loadtwin.twin.variants import AS_WRITTEN, Losses, twin_machine

KEEP_TRUTH = (
    "true_payload_mass",
    "true_theta2",
    "true_theta3",
    "true_theta4",
    "true_pitch",
    "true_tau_arm",
    "true_tau_imp",
    "true_f_arm",
    "true_f_imp",
)
"""Ground-truth channels kept in the cached logs."""


def default_cache_dir() -> Path:
    """``$LOADTWIN_CACHE`` or ``~/.cache/loadtwin/reproduce``."""
    env = os.environ.get("LOADTWIN_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "loadtwin" / "reproduce"


_TWIN_HASH: str | None = None


def twin_code_hash() -> str:
    """SHA-256 (16 hex) over the twin package's Python sources and built-in scenarios."""
    global _TWIN_HASH
    if _TWIN_HASH is None:
        root = Path(tw.__file__).parent
        h = hashlib.sha256()
        for p in sorted([*root.glob("*.py"), *root.glob("scenarios/*.toml")]):
            h.update(p.name.encode())
            h.update(p.read_bytes())
        _TWIN_HASH = h.hexdigest()[:16]
    return _TWIN_HASH


@dataclass(frozen=True)
class Run:
    """One twin run.

    Attributes:
        scenario: Built-in scenario name.
        payload: Payload [kg]; a positive payload starts loaded (``start_loaded``).
        seed: Seed (machine as built and sensor noise).
        duration: Simulated time [s] (None: the scenario's; longer holds the last phase).
        overrides: Scenario overrides as sorted (key, JSON text) pairs (see :meth:`make`).
        effects: Twin effects switched *off* (names of :class:`loadtwin.twin.Effects`).
        machine: Machine name or file.
        twin: Named twin (:func:`loadtwin.twin.variants.twin_machine`): ``fitted`` or
            ``stress``.
        losses: Factors on that twin's losses (:class:`loadtwin.twin.variants.Losses`; the
            default: as the twin has them).
    """

    scenario: str
    payload: float
    seed: int = 0
    duration: float | None = None
    overrides: tuple[tuple[str, str], ...] = ()
    effects_off: tuple[str, ...] = ()
    machine: str = "reference"
    twin: str = "fitted"
    losses: Losses = AS_WRITTEN

    @classmethod
    def make(
        cls,
        scenario: str,
        payload: float,
        *,
        seed: int = 0,
        duration: float | None = None,
        overrides: dict[str, Any] | None = None,
        effects_off: Iterable[str] = (),
        machine: str = "reference",
        twin: str = "fitted",
        losses: Losses = AS_WRITTEN,
    ) -> Run:
        ov = tuple(sorted((k, json.dumps(v, sort_keys=True)) for k, v in (overrides or {}).items()))
        return cls(
            scenario,
            float(payload),
            int(seed),
            duration,
            ov,
            tuple(sorted(set(effects_off))),
            machine,
            twin,
            losses,
        )

    def override_dict(self) -> dict[str, Any]:
        ov = {k: json.loads(v) for k, v in self.overrides}
        if self.payload > 0:
            ov.setdefault("start_loaded", True)
        return ov

    def resolved_scenario(self) -> Any:

        sc = load_scenario(self.scenario)
        ov = self.override_dict()
        return sc.with_overrides(**ov) if ov else sc

    def effects(self) -> Any:
        if not self.effects_off:
            return None

        return Effects().with_(**dict.fromkeys(self.effects_off, False))

    def twin_machine(self) -> Machine:
        """The machine as this run's twin simulates it (named twin, then the loss factors)."""
        return self.losses.apply(twin_machine(load_machine(self.machine), self.twin))

    def key(self) -> str:
        """The cache key (hex, 16 characters): see the module docstring."""
        machine = self.twin_machine()
        doc = {
            "machine_hash": machine.hash,
            "machine_twin": machine.twin.model_dump(mode="json"),
            "scenario": self.resolved_scenario().to_dict(),
            "payload": self.payload,
            "seed": self.seed,
            "duration": self.duration,
            "effects_off": list(self.effects_off),
            "loadtwin_version": __version__,
            "twin_code": twin_code_hash(),
        }
        text = json.dumps(doc, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def filename(self) -> str:
        return f"{self.scenario}_{self.payload:g}kg_s{self.seed}_{self.key()}.parquet"

    def describe(self) -> str:
        parts = [f"{self.scenario} {self.payload:g} kg seed {self.seed}"]
        if self.duration is not None:
            parts.append(f"{self.duration:g} s")
        if self.overrides:
            parts.append("overrides " + ",".join(k for k, _ in self.overrides))
        if self.effects_off:
            parts.append("without " + ",".join(self.effects_off))
        if self.twin != "fitted":
            parts.append(f"twin {self.twin}")
        if not self.losses.is_identity:
            lo = self.losses
            parts.append(f"losses ×{lo.damping:g}/{lo.friction:g}/{lo.line_loss:g}")
        return ", ".join(parts)


def _simulate_to(run: Run, path: Path) -> tuple[str, float]:
    """Simulate one run and write the trimmed log (runs in a worker process)."""

    t0 = time.perf_counter()
    res = simulate(
        run.resolved_scenario(),
        run.twin_machine(),
        payload=run.payload,
        seed=run.seed,
        duration=run.duration,
        effects=run.effects(),
    )
    cols = [*REQUIRED_COLUMNS, *[c for c in KEEP_TRUTH if c in res.df.columns]]
    meta = dict(res.metadata)
    meta["reproduce_run"] = asdict(run)
    meta["reproduce_key"] = run.key()
    write_log(res.df.loc[:, cols], path, meta)
    return str(path), time.perf_counter() - t0


@dataclass
class LogCache:
    """Cached twin logs (module docstring).

    Attributes:
        root: Cache folder.
        jobs: Worker processes for :meth:`prefetch`.
        verbose: Report generation on stderr.
    """

    root: Path = field(default_factory=default_cache_dir)
    jobs: int = 1
    verbose: bool = True
    generated: list[tuple[str, float]] = field(default_factory=list)
    _memo: dict[Run, Log] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.root = Path(self.root)

    def path(self, run: Run) -> Path:
        return self.root / run.filename()

    def missing(self, runs: Iterable[Run]) -> list[Run]:
        out: list[Run] = []
        for r in runs:
            if r not in out and r not in self._memo and not self.path(r).exists():
                out.append(r)
        return out

    def prefetch(self, runs: Sequence[Run]) -> None:
        """Generate every missing log (``jobs`` processes at a time)."""
        todo = self.missing(runs)
        if not todo:
            return
        self.root.mkdir(parents=True, exist_ok=True)
        if self.verbose:
            print(
                f"reproduce: simulating {len(todo)} twin log(s) into {self.root} "
                f"({self.jobs} process(es))",
                file=sys.stderr,
                flush=True,
            )
        if self.jobs <= 1 or len(todo) == 1:
            for r in todo:
                self._one(r)
            return
        with ProcessPoolExecutor(max_workers=min(self.jobs, len(todo))) as ex:
            futs = [(r, ex.submit(_simulate_to, r, self.path(r))) for r in todo]
            for r, f in futs:
                _, s = f.result()
                self._note(r, s)

    def _one(self, run: Run) -> None:
        _, s = _simulate_to(run, self.path(run))
        self._note(run, s)

    def _note(self, run: Run, seconds: float) -> None:
        self.generated.append((run.describe(), seconds))
        if self.verbose:
            print(f"  {run.describe()}: {seconds:.1f} s", file=sys.stderr, flush=True)

    def get(self, run: Run) -> Log:
        """The log of ``run`` (simulated and cached if missing)."""
        if run in self._memo:
            return self._memo[run]
        p = self.path(run)
        if not p.exists():
            self.root.mkdir(parents=True, exist_ok=True)
            self._one(run)
        lg = read_log(p)
        self._memo[run] = lg
        return lg
