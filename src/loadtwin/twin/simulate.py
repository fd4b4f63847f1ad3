"""The twin: a machine running a scenario, assembled into a log (the façade of its parts).

:class:`Twin` builds the as-built machine (:mod:`~loadtwin.twin.perturb`), its MuJoCo models
(:mod:`~loadtwin.twin.mjcf`), their indices (:mod:`~loadtwin.twin.layout`), the two hydraulic
circuits (:mod:`~loadtwin.twin.hydraulics`) and the sensor models (:mod:`~loadtwin.twin.sensors`),
and runs them in **blocks** of steps (100 ms of simulated time for the streaming
:meth:`Twin.samples`, 1 s for :meth:`Twin.run`, one step when ``run`` has an ``on_sample``
callback): the stepper (:mod:`~loadtwin.twin.stepper`) steps the physics and records the raw
simulated state, driven by the scenario controller (:mod:`~loadtwin.twin.controller`); then the
block's log rows are made from that record, vectorized (:mod:`~loadtwin.twin.truth`: sensor
models, truth channels, the companion ``mj_inverse``), after the divergence checks
(:mod:`~loadtwin.twin.divergence`). The rows do not depend on the block length (tested): the
same seed gives the same log for ``run()``, ``run(on_sample=...)`` and ``samples()``.

Divergence (NaN, |qvel| runaway, loop error > 5 mm, MuJoCo's bad-acceleration warning,
non-finite pressures) raises :class:`~loadtwin.errors.SimulationDivergedError` with the time and
the quantity of the first bad step; no log is written (logs are written only after a complete
run, atomically).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

import loadtwin
from loadtwin.io.logs import write_log
from loadtwin.io.schema import SCHEMA_VERSION
from loadtwin.machine import Machine, load_machine
from loadtwin.twin.controller import ScenarioController, jacobian_phi
from loadtwin.twin.divergence import DivergenceChecks
from loadtwin.twin.drive import Driver
from loadtwin.twin.effects import Effects
from loadtwin.twin.hydraulics import CylinderHydraulics
from loadtwin.twin.layout import COLUMNS, Layout
from loadtwin.twin.mjcf import InitialState, TwinModel, build_model, heap_inertia
from loadtwin.twin.perturb import perturb_with_deltas
from loadtwin.twin.scenario import Scenario, load_scenario
from loadtwin.twin.sensors import SensorSuite
from loadtwin.twin.stepper import Stepper
from loadtwin.twin.truth import Companion, TruthChannels

__all__ = ["COLUMNS", "SimResult", "Twin", "measure_rtf", "simulate"]

SETTLE_TIME = 0.3  # [s] levers neutral before t = 0 (pressures meet the load)
STREAM_BLOCK = 100
"""Steps per block of :meth:`Twin.samples` (100 ms at 1 ms: the latency a streaming consumer sees
between the simulation and a row; a payload change or arm lock made between samples takes effect
at the next block)."""
RUN_BLOCK = 1000
"""Steps per block of :meth:`Twin.run` without a callback."""


@dataclass
class SimResult:
    """A finished run: the log table and its metadata (JSON-serializable)."""

    df: pd.DataFrame
    metadata: dict[str, Any]
    path: Path | None = None

    def write(self, path: str | Path, csv: bool | None = None) -> Path:
        """Write the log (atomically; Parquet unless ``csv`` or a ``.csv`` suffix)."""
        self.path = write_log(self.df, path, self.metadata, csv=csv)
        return self.path


def _with_ballast(machine: Machine, sc: Scenario) -> Machine:
    if sc.rear_ballast <= 0.0:
        return machine
    d = machine.to_dict()
    d["ballast"] = [
        *d.get("ballast", []),
        {"name": "scenario-rear", "mass": sc.rear_ballast, "cog": list(sc.rear_ballast_cog)},
    ]
    return Machine.from_dict(d, source=f"{machine.source}+ballast({sc.rear_ballast:g} kg)")


class Twin:
    """The digital twin of one machine running one scenario.

    Args:
        machine: ``"reference"``, a machine file path or a `Machine` (the nominal drawing).
        scenario: A built-in name, a scenario file path or a `Scenario`.
        payload: Overrides the scenario's ``payload`` [kg].
        seed: Seed of the sensor noise and, unless ``build_seed`` is given, of the perturbation
            (same seeds ⇒ identical log).
        build_seed: Seed of the machine as built (the perturbation from the drawing); default
            ``seed``. Logs of one tractor share it, whatever their noise seed.
        ideal: The 3R model's assumptions (``Effects.ideal()``).
        perturb: Simulate the machine as built (within ``[twin.tolerances]``); off: the drawing.
        effects: Fine-grained switches (overrides ``ideal``; ``perturb=False`` still applies).
        dt: MuJoCo time step [s] (the log is sampled every step).
        payload_point: Payload COG (x, z) in the implement frame [m]; default the scenario's,
            else the machine's ``loader.implement.payload_point``.
        overrides: Top-level scenario fields to change (``{"slope_pitch": 0.1}``).

    Attributes:
        stream_block: Steps per block of :meth:`samples` (default :data:`STREAM_BLOCK`; 1 makes
            a :meth:`set_payload` or :meth:`lock_arm` between two samples act on the very next
            step, at the cost of speed).
        tm, model, data: The compiled models (:class:`~loadtwin.twin.mjcf.TwinModel`), the main
            model and its MjData.
        layout: Their indices (:class:`~loadtwin.twin.layout.Layout`).
        hyd_arm, hyd_imp: The arm and implement circuits.
        sensors: The sensor models.
        stepper, controller, truth, checks: The parts (module docstring).
        beta_true: The as-built angle of the 3R link 2 (pitch joint to arm pivot) [rad].
    """

    def __init__(
        self,
        machine: str | Path | Machine = "reference",
        scenario: str | Path | Scenario = "hold",
        *,
        payload: float | None = None,
        seed: int = 0,
        build_seed: int | None = None,
        ideal: bool = False,
        perturb: bool = True,
        effects: Effects | None = None,
        dt: float = 1e-3,
        payload_point: tuple[float, float] | None = None,
        overrides: dict[str, Any] | None = None,
    ) -> None:
        self.nominal = load_machine(machine)
        sc = load_scenario(scenario)
        ov = dict(overrides or {})
        if payload is not None:
            ov["payload"] = float(payload)
        if payload_point is not None:
            ov["payload_point"] = list(payload_point)
        self.scenario = sc.with_overrides(**ov) if ov else sc
        sc = self.scenario
        eff = effects if effects is not None else (Effects.ideal() if ideal else Effects())
        if not perturb:
            eff = eff.with_(perturbation=False)
        self.effects = eff
        self.seed = int(seed)
        self.build_seed = self.seed if build_seed is None else int(build_seed)
        self.dt = float(dt)
        self.machine_nominal = _with_ballast(self.nominal, sc)
        if eff.perturbation:
            self.machine, self.deltas = perturb_with_deltas(self.machine_nominal, self.build_seed)
        else:
            self.machine, self.deltas = self.machine_nominal, {}
        imp = self.machine.spec.loader.implement
        pp = tuple(sc.payload_point) if sc.payload_point is not None else tuple(imp.payload_point)
        self.payload_point = (float(pp[0]), float(pp[1]))
        payload_mass = sc.payload if sc.start_loaded else 0.0
        self.initial = InitialState(
            arm_phi=sc.initial_arm,
            theta4=sc.initial_implement,
            payload_mass=payload_mass,
            payload_point=self.payload_point,
            payload_inertia=heap_inertia(imp.width),
            slope_pitch=sc.slope_pitch,
            slope_roll=sc.slope_roll,
            front_wheels=sc.front_wheels,
            drive=sc.drives,
            rut=None if sc.rut is None else (sc.rut.wheel, sc.rut.start, sc.rut.depth),
        )
        self.tm: TwinModel = build_model(self.machine, eff, self.initial, self.dt)
        self.model = self.tm.model
        self.data = self.tm.new_data()
        self.layout = Layout.of(self.tm)
        hyd = self.machine.twin.hydraulics
        ld = self.machine.spec.loader
        td = self.machine.twin.damping
        self.hyd_arm, self.hyd_imp = (
            CylinderHydraulics(
                cyl,
                hyd,
                c_hc=c_hc,
                damping=eff.damping,
                friction=eff.friction,
                line_loss=eff.line_loss,
            )
            for cyl, c_hc in (
                (ld.arm_cylinder, td.arm_cylinder),
                (ld.implement_cylinder, td.implement_cylinder),
            )
        )
        self.sensors = SensorSuite(
            self.nominal,
            self.dt,
            self.seed,
            build_seed=self.build_seed,
            noise=eff.sensor_noise,
            timing=eff.sensor_timing,
        )
        # fixed geometry of the 3R link 2 in the as-built machine (from MuJoCo's model)
        s = self.machine.spec
        P = s.model.pitch_joint
        A = s.loader.arm_pivot
        self.beta_true = math.atan2(A[1] - P[1], A[0] - P[0])
        per = self.initial.payload_inertia if eff.payload_offset else (0.0, 0.0, 0.0)
        self.checks = DivergenceChecks(self.model, self.layout, self.hyd_arm, self.hyd_imp, self.dt)
        self.stepper = Stepper(
            self.model,
            self.data,
            self.layout,
            self.hyd_arm,
            self.hyd_imp,
            self.checks,
            self.dt,
            per,
            payload_mass,
            tyres=self.tm.tyres,
        )
        self.companion = Companion(self.tm.companion, self.layout, per)
        self.truth = TruthChannels(
            self.layout,
            self.sensors,
            self.companion,
            self.tm,
            self.checks,
            self.dt,
            self.beta_true,
        )
        self.driver = (
            Driver(self.tm, sc, float(self.tm.model.body_subtreemass[0]))
            if self.initial.drive
            else None
        )
        self.controller = ScenarioController(
            self, sc, self.nominal, self.hyd_arm, self.hyd_imp, hyd.max_flow, self.driver
        )
        if sc.rut is not None:  # the rut wheel leaves the ground by design
            self.stepper.watched = [w for w in self.stepper.watched if w[0] != sc.rut.wheel]
        self.stream_block = STREAM_BLOCK
        self._started = False

    # --- state the parts keep --------------------------------------------------------------
    @property
    def payload_mass(self) -> float:
        """The payload now [kg]."""
        return self.stepper.payload_mass

    @property
    def liftoff_time(self) -> float | None:
        """When the phase's ``until`` lift-off happened [s] (both rear tyres for the tip
        test's ``"rear_liftoff"``, the first tyre for ``"wheel_liftoff"``: which one is
        ``stepper.liftoff_wheel``), or None."""
        return self.stepper.liftoff_time

    @property
    def phase_log(self) -> list[dict[str, Any]]:
        """The phases run so far: name, start and end time [s]."""
        return self.controller.phase_log

    @property
    def max_loop_error(self) -> list[float]:
        """Largest loop error of the arm and implement cylinders so far [m]."""
        return self.checks.max_loop_error

    # --- actions -------------------------------------------------------------------------------
    def set_payload(self, mass: float, *, exact: bool = True) -> None:
        """Change the payload mass [kg] during a run (fill, dump, growth).

        The payload body's ``body_mass`` and ``body_inertia`` are edited in the main model
        (and, sample by sample as the log rows are made, in the companion); the derived
        ``body_subtreemass`` of its ancestors is updated (``exact``: by ``mj_setConst`` on a
        scratch MjData, which also refreshes the constraint solver's inverse weights;
        otherwise incrementally, for gradual growth).
        """
        self.stepper.set_payload(mass, exact=exact)

    def lock_arm(self, on: bool) -> None:
        """Hold the arm joint rigidly at its current angle (joint equality) or release it."""
        self.stepper.lock_arm(on)

    def start(self) -> None:
        """Set holding pressures, let the machine settle (levers neutral), start the sensors."""
        if self._started:
            return
        if self.payload_mass != self.companion.mass:
            self.companion.set_payload(self.payload_mass)
        # rod forces holding the initial pose: companion mj_inverse at rest / dl/dθ
        qpos = self.data.qpos
        t3, t4 = self.companion.at_rest(qpos)
        ja = jacobian_phi(self.machine, "arm")(float(qpos[self.layout.qpos_arm]))
        ji = jacobian_phi(self.machine, "implement")(float(qpos[self.layout.qpos_implement]))
        self.hyd_arm.set_holding(t3 / ja)
        self.hyd_imp.set_holding(t4 / ji)
        if self.tm.tyres is not None:
            # progressive tyres: the rest state is found by settling (loadtwin.twin.tyres)
            da = self.tm.dadr
            support = [da["chassis"] + k for k in range(6)] + [
                v for j, v in da.items() if j.startswith(("tyre_", "spin_", "axle_", "susp"))
            ]
            self.stepper.settle_tyres(
                round(self.machine.twin.tyres.settle_time / self.dt),
                self.tm.static["tyre_hold_qfrc"],
                support,
            )
        self.stepper.settle(round(SETTLE_TIME / self.dt))
        self.checks.reset()
        self.truth.batch()
        self._started = True

    # --- running ------------------------------------------------------------------------------
    def _blocks(self, duration: float | None, block: int) -> Iterator[np.ndarray]:
        """Run the scenario in blocks of ``block`` steps; yield each block's rows (n, columns)."""
        self.start()
        dur = self.scenario.duration if duration is None else float(duration)
        n_total = round(dur / self.dt)
        ctl, stepper, truth = self.controller, self.stepper, self.truth
        left = n_total
        while left > 0 and not ctl.stop:
            k0 = stepper.k_next
            done, fail = stepper.simulate(min(block, left), ctl)
            rows, exc = truth.rows(k0, done, fail, stepper.record, stepper.payload_events)
            if len(rows):
                yield rows
            if exc is not None:
                raise exc
            if done == 0:
                break
            left -= done
        ctl.finish(stepper.k * self.dt)

    def samples(self, duration: float | None = None) -> Iterator[list[float]]:
        """Run the scenario and yield each sample as a row in :data:`COLUMNS` order.

        ``duration`` [s] defaults to the scenario's. A later call continues where the previous
        one stopped (the demo can pull the run in pieces); after the last phase the levers are
        neutral and the machine holds. A run that met its phase's ``until`` stops for good.
        The rows are made in blocks of :attr:`stream_block` steps (100 ms): a row is at most one
        block behind the simulation.
        """
        for rows in self._blocks(duration, max(int(self.stream_block), 1)):
            yield from rows.tolist()

    def run(
        self,
        duration: float | None = None,
        *,
        on_sample: Callable[[dict[str, float]], Any] | None = None,
        realtime: bool = False,
        progress: bool = False,
    ) -> SimResult:
        """Run the whole scenario; return the log table and metadata.

        Args:
            duration: Override the scenario's total duration [s] (the last phase is held).
            on_sample: Called with each sample as ``{column: value}`` while the run goes on
                (the run then goes sample by sample, so that the callback may change the twin,
                e.g. :meth:`set_payload`, before the next step).
            realtime: Pace the loop at wall-clock speed.
            progress: tqdm progress bar on stderr.
        """
        dur = self.scenario.duration if duration is None else float(duration)
        n = round(dur / self.dt)
        blocks: list[np.ndarray] = []
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=n,
                unit="step",
                unit_scale=True,
                desc=f"simulate {self.scenario.name}",
                mininterval=0.5,
            )
        block = 1 if on_sample is not None else (10 if realtime else RUN_BLOCK)
        count = 0
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        for rows in self._blocks(dur, block):
            blocks.append(rows)
            if on_sample is not None:
                for row in rows.tolist():
                    on_sample(dict(zip(COLUMNS, row, strict=True)))
            count += len(rows)
            if realtime:
                lag = float(rows[-1, 0]) - (time.perf_counter() - wall0)
                if lag > 0:
                    time.sleep(lag)
            if bar is not None:
                bar.update(len(rows))
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        if bar is not None:
            bar.close()
        data = np.concatenate(blocks) if blocks else np.empty((0, len(COLUMNS)))
        df = pd.DataFrame(data, columns=list(COLUMNS))
        sim_time = count * self.dt
        meta = self.metadata()
        meta["wall_time_s"] = wall
        meta["rtf"] = sim_time / wall if wall > 0 else None
        meta["rtf_cpu"] = sim_time / cpu if cpu > 0 else None
        return SimResult(df=df, metadata=meta)

    def metadata(self) -> dict[str, Any]:
        """What the log carries about this run (JSON-serializable)."""
        st = self.tm.static
        mle = self.max_loop_error
        return {
            "loadtwin_schema": SCHEMA_VERSION,
            "loadtwin_version": loadtwin.__version__,
            "machine_name": self.nominal.name,
            "machine_hash": self.nominal.hash,
            "machine_source": self.nominal.source,
            "machine_simulated_nominal_hash": self.machine_nominal.hash,
            "machine_as_built_hash": self.machine.hash,
            "machine_twin": self.nominal.twin.model_dump(mode="json"),
            "perturbation": (
                {
                    "seed": self.build_seed,
                    "tolerances": self.machine_nominal.twin.tolerances.model_dump(),
                    "deltas": self.deltas,
                }
                if self.effects.perturbation
                else None
            ),
            "scenario": self.scenario.name,
            "scenario_content": self.scenario.to_dict(),
            "seed": self.seed,
            "build_seed": self.build_seed,
            "ideal": self.effects.is_ideal,
            "effects": self.effects.to_dict(),
            "dt": self.dt,
            "payload_point": list(self.payload_point),
            "max_loop_error_m": max(mle),
            "max_loop_error_arm_m": mle[0],
            "max_loop_error_implement_m": mle[1],
            "pressure_offsets_pa": self.sensors.pressure_offsets,
            "pressure_offsets_built_pa": self.sensors.pressure_offsets_built,
            "pressure_drift_pa": self.sensors.pressure_drift,
            "static_wheel_loads_n": {k: float(v) for k, v in st.get("wheel_loads", {}).items()},
            "total_mass_kg": float(st.get("mass", 0.0)),
            "phases": self.phase_log,
            "rear_liftoff_time": self.liftoff_time,
            "liftoff_wheel": self.stepper.liftoff_wheel or None,
            "payload_final_kg": self.payload_mass,
        }


def simulate(
    scenario: str | Path | Scenario,
    machine: str | Path | Machine = "reference",
    *,
    payload: float | None = None,
    seed: int = 0,
    build_seed: int | None = None,
    duration: float | None = None,
    ideal: bool = False,
    perturb: bool = True,
    effects: Effects | None = None,
    out: str | Path | None = None,
    csv: bool | None = None,
    realtime: bool = False,
    progress: bool = False,
    on_sample: Callable[[dict[str, float]], Any] | None = None,
    overrides: dict[str, Any] | None = None,
    payload_point: tuple[float, float] | None = None,
) -> SimResult:
    """Run a scenario on the twin and (optionally) write the log.

    Raises:
        SimulationDivergedError: the run diverged (no log is written).
        ScenarioFileError, MachineFileError: bad input files (naming the field).
    """
    tw = Twin(
        machine,
        scenario,
        payload=payload,
        seed=seed,
        build_seed=build_seed,
        ideal=ideal,
        perturb=perturb,
        effects=effects,
        overrides=overrides,
        payload_point=payload_point,
    )
    res = tw.run(duration, on_sample=on_sample, realtime=realtime, progress=progress)
    if out is not None:
        res.write(out, csv=csv)
    return res


def measure_rtf(
    duration_s: float = 10.0, scenario: str = "work-cycle", seed: int = 0, clock: str = "cpu"
) -> float:
    """Real-time factor of the realistic twin at a 1 ms step on one core.

    Simulated seconds per second of ``clock`` over ``duration_s`` of ``scenario`` (model build
    and the 0.3 s settling excluded). ``clock="cpu"`` (default) uses this process's CPU time,
    which on a shared machine measures what one core does regardless of the other load;
    ``"wall"`` uses wall-clock time.
    """
    tw = Twin("reference", scenario, seed=seed)
    tw.start()
    timer = time.process_time if clock == "cpu" else time.perf_counter
    w0 = timer()
    count = 0
    for _ in tw.samples(duration_s):
        count += 1
    wall = timer() - w0
    return count * tw.dt / wall if wall > 0 else math.inf
